import json
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import gauge_main, serves_the_demo

ROOT = Path(__file__).resolve().parents[1]
FIX = ROOT / "tests" / "fixtures" / "detector"
SAMPLES = ROOT / "static" / "samples" / "skeletons.jsonl"
CONTRACT = {"image", "status", "reason", "value", "normalized", "unit", "confidence", "method", "keypoints"}


gauge = gauge_main


def json_lines(out):
    return [json.loads(line) for line in out.splitlines() if line.strip()]


def test_read_keypoints_sample_file():
    rc, out, err = gauge(
        "read", "--keypoints", SAMPLES, "--min", 0, "--max", 10, "--unit", "bar", "--sweep", 270, "--json"
    )
    assert rc == 0, err
    rows = {r["id"]: r for r in json_lines(out)}
    for r in rows.values():
        assert set(r) >= CONTRACT
    assert rows["frontal-0.25"]["value"] == pytest.approx(2.5, abs=1e-4)
    assert rows["tilt40-0.62"]["value"] == pytest.approx(6.2, abs=1e-3)
    assert rows["tilt60-0.9"]["value"] == pytest.approx(9.0, abs=1e-3)
    assert rows["tilt60-0.9"]["method"] == "layout" and rows["tilt60-0.9"]["unit"] == "bar"
    assert rows["tip-on-center"]["reason"] == "tip_on_center"
    assert rows["mid-not-labelled"]["reason"] == "incomplete_skeleton"
    assert rows["mid-not-labelled"]["keypoints"]["mid"] == [None, None]


def test_read_keypoints_methods_differ_as_documented():
    _, out_vp, _ = gauge("read", "--keypoints", SAMPLES, "--method", "virtual_points", "--json")
    _, out_raw, _ = gauge("read", "--keypoints", SAMPLES, "--method", "raw", "--json")
    vp = {r["id"]: r for r in json_lines(out_vp)}
    raw = {r["id"]: r for r in json_lines(out_raw)}
    assert vp["tilt60-0.9"]["method"] == "virtual_points" and raw["tilt60-0.9"]["method"] == "raw"
    assert abs(raw["tilt60-0.9"]["normalized"] - 0.9) > abs(vp["tilt60-0.9"]["normalized"] - 0.9)


def test_bad_keypoint_lines_are_reported_and_the_rest_read(tmp_path):
    good = SAMPLES.read_text().splitlines()[0]
    f = tmp_path / "k.jsonl"
    f.write_text(
        "\n".join(
            [
                good,
                "{not json",
                '{"id": "x"}',
                '{"id": "nan", "keypoints": {"start": [NaN, 1]}}',
                "[1, 2]",
                good,
            ]
        )
        + "\n"
    )
    rc, out, _ = gauge("read", "--keypoints", f, "--json")
    rows = json_lines(out)
    assert rc == 1
    assert [r["status"] for r in rows] == [
        "ok",
        "unavailable",
        "unavailable",
        "unavailable",
        "unavailable",
        "ok",
    ]
    assert rows[1]["reason"] == "bad_input" and "k.jsonl:2" in rows[1]["message"]
    assert rows[2]["reason"] == "bad_input" and "keypoints" in rows[2]["message"] and rows[2]["id"] == "x"
    assert rows[3]["reason"] == "invalid_coordinates"


def test_images_with_model_and_bad_files(tmp_path):
    import cv2

    (tmp_path / "imgs").mkdir()
    for name in ("scene0.png", "scene1.png"):
        (tmp_path / "imgs" / name).write_bytes((FIX / "images" / name).read_bytes())
    data = (FIX / "images" / "scene3.png").read_bytes()
    (tmp_path / "imgs" / "cut.png").write_bytes(data[: len(data) // 2])
    (tmp_path / "imgs" / "text.jpg").write_text("not an image")
    cv2.imwrite(str(tmp_path / "imgs" / "blank.png"), np.full((200, 200, 3), 128, np.uint8))
    rc, out, err = gauge("read", tmp_path / "imgs", "--model", FIX / "tiny-pose.onnx", "--json", "--aruco")
    assert rc == 1, err
    rows = {Path(r["image"]).name: r for r in json_lines(out)}
    assert rows["cut.png"]["reason"] == "bad_image" and "truncated" in rows["cut.png"]["message"]
    assert rows["text.jpg"]["reason"] == "bad_image"
    assert rows["blank.png"]["reason"] == "no_gauge"
    for name in ("scene0.png", "scene1.png"):
        r = rows[name]
        assert set(r) >= CONTRACT and r["gauge_index"] == 0 and r["confidence"] is not None
        assert r["aruco"]["reason"] == "no_marker"
        assert set(r["keypoints"]) == {"start", "mid", "end", "center", "tip"}
        assert set(r["model_keypoints"]) == set(r["keypoints"])


def test_usage_errors_exit_2(tmp_path):
    rc, _, err = gauge("read", FIX / "images" / "scene0.png", "--model", tmp_path / "missing.onnx")
    assert rc == 2 and "model file not found" in err
    rc, _, err = gauge("read", "--keypoints", SAMPLES, "--min", 5, "--max", 1)
    assert rc == 2 and "min_value must be < max_value" in err
    rc, _, err = gauge("read")
    assert rc == 2 and "nothing to read" in err
    spec = tmp_path / "spec.json"
    spec.write_text('{"min_value": 0, "max_value": 1, "colour": "red"}')
    rc, _, err = gauge("read", "--keypoints", SAMPLES, "--spec", spec)
    assert rc == 2 and "colour" in err


def test_spec_file_and_human_output(tmp_path):
    spec = tmp_path / "spec.json"
    spec.write_text(
        json.dumps(
            {
                "id": "p1",
                "name": "boiler",
                "unit": "bar",
                "min_value": 0,
                "max_value": 10,
                "layout": {"start_deg": -135, "mid_deg": 0, "end_deg": 135},
            }
        )
    )
    rc, out, _ = gauge("read", "--keypoints", SAMPLES, "--spec", spec)
    assert rc == 0
    assert "frontal-0.25: 2.5 bar (layout)" in out
    assert "tip-on-center: reading unavailable: tip_on_center" in out


def test_pick_spec_by_marker_then_class():
    from pipeline.inference import pick_spec as _pick_spec
    from pipeline.schema import GaugeSpec

    a = GaugeSpec(name="boiler", max_value=10)
    b = GaugeSpec(name="pump", max_value=6, marker_id=12)
    assert _pick_spec([a, b], "pump") is b
    assert _pick_spec([a, b], "boiler", marker_id=12) is b
    assert _pick_spec([a, b], "unknown") is a


def test_gauge_app_starts_on_the_demo_and_binds_localhost(tmp_path):
    serves_the_demo([sys.executable, "-m", "labeler.cli", "app", "--port", "0"], cwd=ROOT, home=tmp_path)


def test_synth_writes_needles_at_rest_when_asked(tmp_path):
    rc, _, err = gauge(
        "synth", tmp_path / "ds", "--train", 3, "--val", 0, "--rest-prob", 1.0, "--size", "320x240"
    )
    assert rc == 0, err
    rows = json_lines((tmp_path / "ds" / "gt_train.jsonl").read_text())
    assert rows and {g["position"] for r in rows for g in r["gauges"]} <= {0.0, 1.0}
    rc, _, err = gauge("synth", tmp_path / "bad", "--train", 1, "--rest-prob", 2)
    assert rc != 0 and "--rest-prob" in err


def test_odd_spec_and_keypoints_files_are_messages_not_tracebacks(tmp_path):
    """Issue 21: an empty spec list, 100,000 levels of nested JSON, invalid UTF-8 in a
    keypoints file (the good lines after it still read), a missing workspace."""
    (tmp_path / "empty.json").write_text("[]")
    (tmp_path / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    for spec, why in (("empty.json", "empty list"), ("deep.json", "nested too deeply")):
        rc, _, err = gauge("read", "static/samples/real-0.jpg", "--spec", tmp_path / spec)
        assert rc == 2 and why in err and "Traceback" not in err
    good = '{"id": %d, "keypoints": {"start": [1, 2]}}\n'
    (tmp_path / "kp.jsonl").write_bytes(
        (good % 1).encode() + b"\xff\xfe not text\n" + ("{" * 100_000 + "\n").encode() + (good % 4).encode()
    )
    rc, out, err = gauge("read", "--keypoints", tmp_path / "kp.jsonl", "--min", "0", "--max", "1", "--json")
    assert rc == 1 and "Traceback" not in err
    rows = json_lines(out)
    assert [r["id"] for r in rows] == [1, None, None, 4]
    assert "not UTF-8" in rows[1]["message"] and rows[2]["reason"] == "bad_input"
    rc, _, err = gauge("export", tmp_path / "no-such-workspace", tmp_path / "out")
    assert rc == 2 and "no workspace" in err and "Traceback" not in err


def test_a_spec_per_image_reads_each_sample_with_its_own_scale(tmp_path):
    """Issue 18 §3: the README's first example reads every shipped sample with its own
    spec (static/samples/specs.json); an image the file does not name, with no
    default, reads as a position with flag no_scale and the hint says how to give one."""
    specs = json.loads((ROOT / "static/samples/specs.json").read_text())["images"]
    truth = {t["image"]: t for t in json.loads((ROOT / "static/samples/truth.json").read_text())}
    rc, out, _ = gauge(
        "read",
        "static/samples/synthetic-0.jpg",
        "static/samples/real-1.jpg",
        "--spec",
        "static/samples/specs.json",
        "--json",
    )
    assert rc == 0
    rows = {Path(r["image"]).name: r for r in json_lines(out) if r["gauge_index"] == 0}
    assert (
        rows["real-1.jpg"]["unit"] == "psi"
        and rows["synthetic-0.jpg"]["unit"] == specs["synthetic-0.jpg"]["unit"]
    )
    assert rows["synthetic-0.jpg"]["value"] == pytest.approx(
        truth["synthetic-0.jpg"]["gauges"][0]["value"], abs=0.05
    )
    assert not any("no_scale" in r["flags"] for r in rows.values())
    only_one = tmp_path / "one.json"
    only_one.write_text(json.dumps({"images": {"real-1.jpg": specs["real-1.jpg"]}}))
    rc, out, err = gauge("read", "static/samples/real-0.jpg", "static/samples/real-1.jpg", "--spec", only_one)
    assert rc == 0 and "real-1.jpg #0" in out and "psi" in out.split("real-1.jpg #0")[1].splitlines()[0]
    assert "no scale given" in err and "--min and --max" in err
    rc, out, _ = gauge("read", "static/samples/real-0.jpg", "--spec", only_one, "--json")
    assert "no_scale" in json_lines(out)[0]["flags"]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"images": {"real-0.jpg": {"min_value": 5, "max_value": 1}}}))
    rc, _, err = gauge("read", "static/samples/real-0.jpg", "--spec", bad)
    assert rc == 2 and "real-0.jpg" in err and "Traceback" not in err


def test_read_help_explains_every_option_and_shows_defaults():
    rc, out, _ = gauge("read", "--help")
    assert rc == 0
    for text in (
        "--direction",
        "--method",
        "--aruco-dict",
        "default: 0.25",
        "default: 30.0",
        "DICT_ARUCO_ORIGINAL",
    ):
        assert text in out
    import argparse

    from labeler.cli import build_parser

    read = next(a for a in build_parser()._subparsers._group_actions[0].choices.items() if a[0] == "read")[1]
    undocumented = [
        a.option_strings for a in read._actions if not isinstance(a, argparse._HelpAction) and not a.help
    ]
    assert not undocumented
