"""The bundled default model loads and finds the gauges in the committed sample images.

The bounds are loose on purpose (a sane skeleton, not a tuned score): every
synthetic sample gauge is found (box IoU ≥ 0.5) with its centre keypoint within
15 % of the dial radius, and on the two real photos the needle centre is found
within a third of the needle length.  static/models/MODEL_CARD.md has the
measured accuracy.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks.model import box_iou
from pipeline.config import DEFAULT_MODEL
from pipeline.detector import PoseModel
from pipeline.images import load_image

SAMPLES = Path(__file__).resolve().parents[1] / "static" / "samples"
TRUTH = json.loads((SAMPLES / "truth.json").read_text())


@pytest.fixture(scope="module")
def model():
    return PoseModel(DEFAULT_MODEL)


def test_metadata(model):
    assert model.names == {0: "gauge"}
    assert model.input_hw[0] == model.input_hw[1]


@pytest.mark.parametrize("item", [t for t in TRUTH if "gauges" in t], ids=lambda t: t["image"])
def test_finds_synthetic_sample_gauges(model, item):
    img = load_image(SAMPLES / item["image"])
    dets = model.predict_two_pass(img)
    for g in item["gauges"]:
        box = np.array(g["box_xyxy"])
        kp = np.array(g["keypoints"])
        radius = float(np.mean(np.linalg.norm(kp[:3] - kp[3], axis=1)))
        best = max(dets, key=lambda d: box_iou(d.box_xyxy, box), default=None)
        assert best is not None and box_iou(best.box_xyxy, box) >= 0.5, "gauge not found"
        assert np.linalg.norm(best.keypoints_xy[3] - kp[3]) < 0.15 * radius


@pytest.mark.parametrize("item", [t for t in TRUTH if "needles" in t], ids=lambda t: t["image"])
def test_finds_the_needle_centre_in_real_photos(model, item):
    img = load_image(SAMPLES / item["image"])
    dets = model.predict_two_pass(img)
    for needle in item["needles"]:
        c, t = np.array(needle["center"]), np.array(needle["tip"])
        length = float(np.linalg.norm(t - c))
        assert dets, "no gauge found"
        d = min(dets, key=lambda d: float(np.linalg.norm(d.keypoints_xy[3] - c)))
        assert np.linalg.norm(d.keypoints_xy[3] - c) < length / 3


def test_a_preview_model_flags_every_reading_for_review(model):
    """The bundled model is marked preview in its metadata (its card says why): every
    reading it gives carries the preview_model flag, and the review queue takes it."""
    from datasets.review import FlagSettings, flag_reading
    from pipeline.inference import read_image
    from pipeline.report import reading_to_json
    from pipeline.schema import DialLayout, GaugeSpec

    assert model.status == "preview"
    spec = GaugeSpec(min_value=0, max_value=16, layout=DialLayout.symmetric(270))
    results = [r for item in TRUTH for r in read_image(load_image(SAMPLES / item["image"]), model, [spec])]
    assert results
    for res in results:
        assert "preview_model" in res.reading.flags
        js = reading_to_json(res.reading)
        if js["status"] == "ok":
            assert "preview_model" in flag_reading(js, previous_normalized=None, settings=FlagSettings())


def test_the_demo_photos_read_through_the_dial_refinement(model):
    """The demo gauge type has a registered layout, so its photos are read from the
    skeleton found on the dial.  They are close-ups under strong perspective whose
    bezel is not concentric with the marks in the image; the view from the marks'
    own lines and ends fixes that.  Most must read, each within 1 % of full scale
    of the value the demo records; what does not must say why; none may fall back
    to the model's own skeleton."""
    from labeler.demo import DEMO_DIR
    from pipeline.inference import read_image
    from pipeline.schema import GaugeSpec, Reason

    manifest = json.loads((DEMO_DIR / "demo.json").read_text())
    spec = GaugeSpec.model_validate(manifest["gauge_type"])
    n = n_ok = 0
    for item in manifest["images"]:
        for res in read_image(load_image(DEMO_DIR / item["file"]), model, [spec]):
            n += 1
            r = res.reading
            if r.ok:
                n_ok += 1
                assert "dial_refined" in r.flags
                assert abs(r.value - item["true_value"]) / 16 < 0.01, (item["file"], r.value)
            elif r.reason == Reason.DIAL_NOT_FOUND:
                assert r.flags[0].startswith("refine_") and r.message.startswith("dial refinement:")
            else:
                assert "dial_refined" in r.flags and r.message  # found, then refused by the reader
    assert n >= len(manifest["images"])
    assert n_ok >= 5


def test_the_real_photo_of_a_known_dial_reads_through_the_refinement(model):
    """real-1.jpg is a 0–300 psi dial with a 270° scale whose needle rests on the 0
    mark (read by eye).  Registered as such, it is read off the dial: value within
    2 % of full scale of 0, and the needle direction within 3° of the source's own
    needle label (truth.json, from its needle polygon)."""
    from pipeline.geometry import circular_distance_deg, dial_angle_deg
    from pipeline.inference import read_image
    from pipeline.schema import DialLayout, GaugeSpec

    spec = GaugeSpec(name="psi", unit="psi", min_value=0, max_value=300, layout=DialLayout.symmetric(270))
    (res,) = read_image(load_image(SAMPLES / "real-1.jpg"), model, [spec])
    r = res.reading
    assert r.ok and "dial_refined" in r.flags, r.message
    assert r.value <= 0.02 * 300
    label = next(t for t in TRUTH if t["image"] == "real-1.jpg")["needles"][0]
    want = dial_angle_deg(np.array([label["tip"]]), np.array(label["center"]))[0]
    xy = r.skeleton.xy()
    got = dial_angle_deg(xy[4:], xy[3])[0]
    assert circular_distance_deg(got, want) < 3.0


def test_with_a_marker_both_readings_share_the_skeleton_read(model):
    """``read_image`` with ``ReadConfig(aruco=True)``: the marker reading is taken from the same skeleton
    as the keypoint reading (the dial refinement's), not the model's own points, so
    the two agree where the dial is clear."""
    from datasets.synthetic import add_marker_beside, face_to_image_homography, place_face, render_face
    from pipeline.inference import ReadConfig, read_image
    from pipeline.schema import DialLayout, GaugeSpec

    spec = GaugeSpec(min_value=0, max_value=10, layout=DialLayout.symmetric(270))
    face = add_marker_beside(
        render_face(layout=spec.layout, position=0.42, spec=spec, size_px=400), marker_id=23
    )
    H = face_to_image_homography(
        face,
        image_wh=(1000, 700),
        radius_px=130,
        focal_px=1000,
        pitch_deg=25,
        yaw_deg=-20,
        roll_deg=10,
        offset_px=(-120, 0),
    )
    img, _ = place_face(face, H, np.full((700, 1000, 3), 60, np.uint8))
    (res,) = read_image(img, model, [spec], ReadConfig(aruco=True))
    assert "dial_refined" in res.reading.flags
    assert res.aruco is not None and res.aruco.marker is not None
    assert res.aruco.reading.skeleton is not None
    assert np.allclose(res.aruco.reading.skeleton.xy(), res.reading.skeleton.xy())
    assert res.reading.ok and res.aruco.reading.ok, res.aruco.reading.message
    assert res.reading.normalized == pytest.approx(0.42, abs=0.01)
    assert res.aruco.normalized_difference < 0.01
