import sqlite3

import pytest

from datasets.review import FlagSettings, flag_reading
from datasets.store import SCHEMA_VERSION, Workspace

OK = {"status": "ok", "confidence": 0.9, "quality": 0.8, "normalized": 0.5}


@pytest.mark.parametrize(
    "reading, previous, expected",
    [
        (OK, None, []),
        ({"status": "unavailable", "reason": "no_gauge"}, None, ["unavailable"]),
        ({**OK, "confidence": 0.2}, None, ["low_confidence"]),
        ({**OK, "quality": 0.1}, None, ["low_quality"]),
        ({**OK, "aruco": {"normalized_difference": 0.03}}, None, ["aruco_disagrees"]),
        ({**OK, "aruco": {"normalized_difference": 0.01}}, None, []),
        (OK, 0.1, ["jump"]),
        ({**OK, "confidence": 0.1, "quality": 0.1}, 0.9, ["low_confidence", "low_quality", "jump"]),
    ],
)
def test_flag_rules(reading, previous, expected):
    assert flag_reading(reading, previous_normalized=previous, settings=FlagSettings()) == expected


def test_thresholds_come_from_the_workspace_and_migrations_upgrade_old_files(tmp_path):
    with Workspace(tmp_path / "ws") as ws:
        ws.set_setting("flags", {"max_jump": 0.5})
        assert FlagSettings.from_workspace(ws).max_jump == 0.5
    # A version-1 database (before review flags) is upgraded in place.
    conn = sqlite3.connect(tmp_path / "old.sqlite")
    from datasets.migrations import MIGRATIONS, split_sql

    for stmt in split_sql(MIGRATIONS[0]):
        conn.execute(stmt)
    conn.execute("PRAGMA user_version = 1")
    conn.commit()
    conn.close()
    (tmp_path / "old").mkdir()
    (tmp_path / "old.sqlite").rename(tmp_path / "old" / "workspace.sqlite")
    with Workspace(tmp_path / "old") as ws:
        assert ws.schema_version() == SCHEMA_VERSION == 7
        cols = [r[1] for r in ws.conn.execute("PRAGMA table_info(readings)")]
        assert "flags_json" in cols and "gauge_type_id" in cols


# -- queue, decisions, history ------------------------------------------------------------------

import json  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from datasets.export import export_workspace  # noqa: E402
from datasets.history import FIELDS, history, to_csv, to_json, trend_plot  # noqa: E402
from datasets.patrol import read_workspace  # noqa: E402
from datasets.review import ReviewError, decide, item, reading_items, reread, review_queue  # noqa: E402
from labeler.demo import DEMO_DIR, open_demo_workspace  # noqa: E402
from pipeline.detector import PoseModel  # noqa: E402

TINY = Path(__file__).resolve().parent / "fixtures" / "detector" / "tiny-pose.onnx"


def _patrolled(tmp_path):
    """The demo workspace, plus a photo of a bare wall (no gauge, so one reading is
    unavailable), read by the tiny test model."""
    import cv2

    root = open_demo_workspace(tmp_path)
    ws = Workspace(root)
    wall = tmp_path / "wall.jpg"
    cv2.imwrite(str(wall), np.full((480, 640, 3), 128, np.uint8))
    assert ws.import_images([wall]).added
    read_workspace(ws, PoseModel(TINY, threads=1), model_path=TINY)
    return ws


def test_queue_filters_sorts_and_empties_as_decisions_land(tmp_path):
    with _patrolled(tmp_path) as ws:
        queue = review_queue(ws)
        assert queue and all(it.flags for it in queue)
        n = len(queue)
        # The wall photo's reading has no gauge, so no type.
        assert {it.gauge_type for it in queue} == {"Boiler pressure", None}
        assert review_queue(ws, flag="aruco_disagrees") == []
        unavailable = review_queue(ws, flag="unavailable")
        assert unavailable and all(it.status == "unavailable" for it in unavailable)
        assert all(it.status == "unavailable" or it.flags for it in queue)
        assert [it.reading_id for it in review_queue(ws, sort="newest")] == sorted(
            (it.reading_id for it in queue), reverse=True
        )
        with pytest.raises(ReviewError, match="sort"):
            review_queue(ws, sort="sideways")
        decide(ws, queue[0].reading_id, "reject", author="ana")
        decide(ws, queue[1].reading_id, "manual", value=4.5, author="ana")
        assert len(review_queue(ws)) == n - 2
        assert len(reading_items(ws)) >= n  # decided readings stay, with their decision
        rejected, manual = item(ws, queue[0].reading_id), item(ws, queue[1].reading_id)
        assert (rejected.final_status, rejected.final_value, rejected.source) == (
            "rejected",
            None,
            "rejected",
        )
        assert (manual.final_status, manual.final_value, manual.source) == ("ok", 4.5, "manual")
        assert manual.decision.author == "ana" and manual.decision.created_at


def test_bad_decisions_are_refused_and_nothing_is_stored(tmp_path):
    with _patrolled(tmp_path) as ws:
        rid = review_queue(ws)[0].reading_id
        for kwargs, match in (
            ({"action": "approve"}, "action"),
            ({"action": "manual"}, "finite"),
            ({"action": "manual", "value": float("nan")}, "finite"),
            ({"action": "correct"}, "keypoints"),
            ({"action": "correct", "keypoints": np.full((5, 3), np.nan)}, "finite"),
        ):
            with pytest.raises(ReviewError, match=match):
                decide(ws, rid, **kwargs)
        with pytest.raises(ReviewError, match="no reading"):
            decide(ws, 10_000, "accept")
        assert ws.conn.execute("SELECT COUNT(*) FROM review_decisions").fetchone()[0] == 0


def test_a_correction_is_read_again_and_becomes_a_training_label(tmp_path):
    manifest = json.loads((DEMO_DIR / "demo.json").read_text())
    truth = {m["file"]: m for m in manifest["images"]}
    with _patrolled(tmp_path) as ws:
        files = {im.id: im.original_path for im in ws.images()}
        # The demo labelled boiler-0; drop that label so only the review's correction is there.
        it = next(q for q in reading_items(ws) if Path(files[q.image_id]).name == "boiler-0.jpg")
        ws.conn.execute("DELETE FROM gauge_instances WHERE image_id = ?", (it.image_id,))
        kp = np.array(truth["boiler-0.jpg"]["keypoints"], float)
        expected = reread(ws, it, kp)
        assert expected.ok and abs(expected.value - truth["boiler-0.jpg"]["true_value"]) < 0.02 * 16
        d = decide(ws, it.reading_id, "correct", keypoints=kp, author="ben")
        assert d.value == pytest.approx(expected.value)
        done = item(ws, it.reading_id)
        assert done.final_value == pytest.approx(expected.value) and done.source == "corrected"
        np.testing.assert_allclose(done.keypoints, kp)
        inst = ws.instances(it.image_id)
        assert len(inst) == 1 and inst[0].source == "review" and inst[0].author == "ben"
        np.testing.assert_allclose(inst[0].keypoints, kp)
        # A second correction updates that label instead of adding another.
        decide(ws, it.reading_id, "correct", keypoints=kp + [1, 0, 0], author="ben")
        assert len(ws.instances(it.image_id)) == 1
        counts = export_workspace(ws, tmp_path / "export", split=(1.0, 0.0, 0.0))
        assert counts["train"] == len({i.image_id for i in ws.instances()})
        im = ws.image(it.image_id)
        line = (tmp_path / "export" / "labels" / "train" / f"{im.sha256[:16]}.txt").read_text().split()
        assert float(line[5]) * im.width == pytest.approx(kp[0, 0] + 1, abs=1e-3)


def test_history_rows_csv_json_and_plot(tmp_path):
    with _patrolled(tmp_path) as ws:
        queue = [it for it in reading_items(ws) if it.gauge_type == "Boiler pressure"]
        decide(ws, queue[0].reading_id, "manual", value=3.0, author="ana")
        decide(ws, queue[1].reading_id, "reject", author="ana")
        type_id = next(iter(ws.gauge_types()))
        rows = history(ws, gauge_type_id=type_id)
        assert len(rows) == sum(1 for it in reading_items(ws) if it.gauge_type == "Boiler pressure")
        assert all(set(r) == set(FIELDS) for r in rows)
        by_id = {r["reading_id"]: r for r in rows}
        assert (
            by_id[queue[0].reading_id]["value"] == 3.0 and by_id[queue[0].reading_id]["decided_by"] == "ana"
        )
        assert by_id[queue[1].reading_id]["status"] == "rejected"
        csv_text = to_csv(rows)
        assert csv_text.splitlines()[0].split(",") == list(FIELDS)
        assert len(csv_text.splitlines()) == len(rows) + 1
        assert json.loads(to_json(rows)) == rows
        img = trend_plot(rows, title="Boiler pressure", value_range=(0, 16))
        blank = trend_plot([], title="Boiler pressure")
        assert img.shape == blank.shape and not np.array_equal(img, blank)
        # The manual value's green square is drawn.
        assert np.any(np.all(img == (44, 160, 44), axis=2))
        assert history(ws, gauge_type_id=type_id + 99) == []


def test_readings_and_point_commands(tmp_path):
    from conftest import run_gauge

    ws = _patrolled(tmp_path)
    ws.close()
    root = ws.root
    r = run_gauge("point", root, "boiler room east", "--type", "Boiler pressure", "--marker", 7)
    assert r.returncode == 0, r.stderr
    r = run_gauge("point", root, "again", "--marker", 7)
    assert r.returncode == 2 and "already exists" in r.stderr
    r = run_gauge("point", root, "x", "--type", "Steam")
    assert r.returncode == 2 and "no gauge type named 'Steam'" in r.stderr
    out = tmp_path / "out"
    out.mkdir()
    r = run_gauge(
        "readings",
        root,
        "--type",
        "Boiler pressure",
        "--csv",
        out / "r.csv",
        "--json",
        out / "r.json",
        "--plot",
        out / "r.png",
    )
    assert r.returncode == 0, r.stderr
    rows = json.loads((out / "r.json").read_text())
    assert rows and len((out / "r.csv").read_text().splitlines()) == len(rows) + 1
    import cv2

    assert cv2.imread(str(out / "r.png")).shape == (360, 900, 3)
    r = run_gauge("readings", root)
    assert r.returncode == 0 and r.stdout.splitlines()[0].startswith("reading_id,time,")
    r = run_gauge("readings", root, "--point", "nowhere")
    assert r.returncode == 2 and "no inspection point" in r.stderr


def test_preview_model_readings_are_flagged_even_when_ok():
    r = {**OK, "flags": ["preview_model"]}
    assert flag_reading(r, previous_normalized=None, settings=FlagSettings()) == ["preview_model"]


def test_the_queue_ranks_what_needs_a_person_first():
    from datasets.review import FLAG_PRIORITY, priority

    assert priority(["preview_model"]) > priority(["jump", "preview_model"]) > priority(["low_confidence"])
    assert priority(["low_confidence"]) > priority(["aruco_disagrees"]) > priority(["unavailable"])
    assert priority([]) == len(FLAG_PRIORITY)


def test_csv_cells_that_would_run_as_formulas_are_made_inert():
    """Issue 21.8: a gauge type or point named "=HYPERLINK(...)" is written as text."""
    import csv
    import io

    from datasets.history import FIELDS, csv_cell, to_csv

    row = dict.fromkeys(FIELDS, "")
    row.update(
        reading_id=1,
        value=-2.5,
        flags=["jump"],
        gauge_type='=HYPERLINK("http://e","x")',
        inspection_point="+1",
    )
    row["image"] = "@SUM(A1)"
    (out,) = list(csv.DictReader(io.StringIO(to_csv([row]))))
    assert (
        out["gauge_type"].startswith("'=")
        and out["inspection_point"] == "'+1"
        and out["image"] == "'@SUM(A1)"
    )
    assert out["value"] == "-2.5" and out["reading_id"] == "1"  # numbers stay numbers
    assert (
        csv_cell("-x") == "'-x"
        and csv_cell("\tx") == "'\tx"
        and csv_cell("ok") == "ok"
        and csv_cell(None) is None
    )


def test_a_reading_moves_to_another_gauge_type_and_is_read_with_its_scale(tmp_path):
    """Issue 18 §2: a reading read with the wrong type moves to another registered type;
    the engine reads its keypoints again with that scale, the reading and its gauge
    instance carry the new type, and the decision keeps both types."""
    manifest = json.loads((DEMO_DIR / "demo.json").read_text())
    truth = {m["file"]: m for m in manifest["images"]}
    with _patrolled(tmp_path) as ws:
        files = {im.id: im.original_path for im in ws.images()}
        it = next(q for q in reading_items(ws) if Path(files[q.image_id]).name == "boiler-0.jpg")
        old = ws.gauge_types()[it.gauge_type_id]
        # The same dial's layout, another scale: 0-160 psi instead of 0-16 bar.
        other = ws.add_gauge_type(
            old.model_copy(update={"id": None, "name": "psi dial", "unit": "psi", "max_value": 160.0})
        )
        kp = np.array(truth["boiler-0.jpg"]["keypoints"], float)
        with pytest.raises(ReviewError, match="already"):
            decide(ws, it.reading_id, "retype", gauge_type_id=it.gauge_type_id, keypoints=kp)
        with pytest.raises(ReviewError, match="no registered"):
            decide(ws, it.reading_id, "retype", gauge_type_id=9999, keypoints=kp)
        d = decide(ws, it.reading_id, "retype", gauge_type_id=other, keypoints=kp, author="ana")
        before = reread(ws, it, kp)
        assert d.value == pytest.approx(before.value * 10, rel=1e-6)
        assert (d.from_gauge_type_id, d.to_gauge_type_id) == (it.gauge_type_id, other)
        moved = item(ws, it.reading_id)
        assert moved.gauge_type_id == other and moved.gauge_type == "psi dial" and moved.source == "retyped"
        # People know the photo by its own name, not the stored content hash.
        assert moved.original_file == "boiler-0.jpg" != moved.image_file
        assert moved.final_value == pytest.approx(d.value) and moved.final_status == "ok"
        linked = ws.conn.execute(
            "SELECT instance_id FROM readings WHERE id = ?", (it.reading_id,)
        ).fetchone()[0]
        if linked is not None:
            assert next(i for i in ws.instances(it.image_id) if i.id == linked).gauge_type_id == other
        assert [h["gauge_type"] for h in history(ws) if h["reading_id"] == it.reading_id] == ["psi dial"]
