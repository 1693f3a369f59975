"""The bundled crop keypoint model: its ONNX decoding against PyTorch's own output on
the same weights (tests/fixtures/crop, made by build_crop_fixture.py), its metadata,
and the second stage in `gauge read`."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.config import DEFAULT_CROP_MODEL, DEFAULT_MODEL
from pipeline.detector import CropKeypointModel, PoseModel
from pipeline.schema import KEYPOINT_NAMES

FIXTURE = Path(__file__).parent / "fixtures" / "crop"


@pytest.fixture(scope="module")
def crop_model():
    return CropKeypointModel(DEFAULT_CROP_MODEL)


def test_onnx_decoding_matches_pytorch_on_the_same_weights(crop_model):
    ref = json.loads((FIXTURE / "torch_outputs.json").read_text())
    crops = np.stack([cv2.imread(str(FIXTURE / name), cv2.IMREAD_COLOR) for name in ref["crops"]])
    xy, spread, vis, mask = crop_model.infer_with_mask(crops)
    assert np.abs(xy - np.array(ref["keypoints_xy"])).max() <= 0.01
    assert np.abs(spread - np.array(ref["spread_px"])).max() <= 0.01
    assert np.abs(vis - np.array(ref["visibility"])).max() <= 1e-4
    assert crop_model.has_mask and np.abs(mask - np.array(ref["needle_mask"])).max() <= 1e-4
    at_peak = CropKeypointModel(DEFAULT_CROP_MODEL, marks_at_peak=True).infer(crops)[0]
    assert np.abs(at_peak - np.array(ref["keypoints_xy_at_peak"])).max() <= 0.01


def test_metadata_names_the_crop_and_the_keypoints(crop_model):
    meta = crop_model.metadata
    assert meta["gauge_reader_kind"] == "crop_keypoints" and meta["normalisation"] == "RGB, /255"
    assert crop_model.input_size == int(meta["input_size"]) and crop_model.margin == float(
        meta["crop_margin"]
    )
    assert json.loads(meta["keypoint_names"]) == list(KEYPOINT_NAMES)
    assert 192 <= crop_model.input_size <= 256


def test_the_second_stage_replaces_the_keypoints_and_keeps_the_detectors(crop_model):
    img = cv2.imread(str(Path(__file__).parents[1] / "static" / "samples" / "synthetic-0.jpg"))
    dets = PoseModel(DEFAULT_MODEL).predict(img)
    assert dets
    refined = crop_model.refine_detections(img, dets)
    for d, r in zip(dets, refined, strict=True):
        np.testing.assert_array_equal(r.detector_keypoints_xy, d.keypoints_xy)
        np.testing.assert_array_equal(r.box_xyxy, d.box_xyxy)
        assert r.keypoints_xy.shape == (5, 2) and np.all(np.isfinite(r.keypoints_xy))
        assert r.keypoints_spread_px.shape == (5,) and np.all(r.keypoints_spread_px > 0)
        assert "detector_keypoints" in r.to_json()
    # A box too small to crop keeps the detector's keypoints.
    tiny = [type(dets[0])(**{**dets[0].__dict__, "box_xyxy": np.array([5.0, 5.0, 6.0, 6.0])})]
    (kept,) = crop_model.refine_detections(img, tiny)
    assert kept.detector_keypoints_xy is None and np.array_equal(kept.keypoints_xy, dets[0].keypoints_xy)


def test_gauge_read_uses_the_bundled_second_stage_by_default():
    from conftest import run_gauge

    args = ("read", "static/samples/synthetic-0.jpg", "--min", "0", "--max", "10", "--json")
    with_crop = [json.loads(x) for x in run_gauge(*args).stdout.splitlines()]
    without = [json.loads(x) for x in run_gauge(*args, "--no-crop-model").stdout.splitlines()]
    assert with_crop and all("detector_keypoints" in r for r in with_crop)
    assert without and not any("detector_keypoints" in r for r in without)
    assert with_crop[0]["detector_keypoints"] == without[0]["model_keypoints"]


def test_the_needle_mask_turns_only_the_tip_and_keeps_its_distance():
    img = cv2.imread(str(Path(__file__).parents[1] / "static" / "samples" / "real-1.jpg"))
    box = np.array([[64.0, 41.0, 358.0, 328.0]])
    turned = CropKeypointModel(DEFAULT_CROP_MODEL).predict(img, box)[0].keypoints_xy
    kept = CropKeypointModel(DEFAULT_CROP_MODEL, needle_from_mask=False).predict(img, box)[0].keypoints_xy
    np.testing.assert_allclose(turned[:4], kept[:4], atol=1e-9)
    c = turned[3]
    assert np.linalg.norm(turned[4] - c) == pytest.approx(np.linalg.norm(kept[4] - c), rel=1e-9)
    a, b = turned[4] - c, kept[4] - c
    turn = abs(np.degrees(np.arctan2(a[0] * b[1] - a[1] * b[0], a @ b)))
    assert turn <= 20.0  # within the cone about the keypoints' needle (pipeline.crop.NEEDLE_CONE_DEG)


def _ring_heatmaps(centre, radius, arcs_deg, h=48, stride=4):
    """Heatmaps (5, h, h) whose marks' mass lies on a ring about ``centre`` (crop px):
    ``arcs_deg`` gives, per mark, [(from, to, weight), ...]; centre and tip one cell."""
    xs = np.arange(h) * stride + (stride - 1) / 2
    gx, gy = np.meshgrid(xs, xs)
    r = np.hypot(gx - centre[0], gy - centre[1])
    ang = np.degrees(np.arctan2(gy - centre[1], gx - centre[0])) % 360
    hm = np.zeros((5, h, h))
    for k, arcs in enumerate(arcs_deg):
        for lo, hi, wgt in arcs:
            on = (np.abs(r - radius) <= stride) & (ang >= lo) & (ang <= hi)
            hm[k] += wgt * on / on.sum()
    hm[3, h // 2, h // 2] = hm[4, h // 2, 0] = 1.0
    mean = np.stack([(hm.sum(1) * xs).sum(-1), (hm.sum(2) * xs).sum(-1)], axis=-1)
    return hm, mean


def test_marks_sit_on_the_scale_arc_where_their_heatmaps_spread_along_it():
    from pipeline.crop import marks_from_heatmaps

    c = np.array([97.5, 97.5])
    # start: two modes (its own at 135 deg, 0.6; end's place at 45 deg, 0.4); mid spread
    # over the upper half of the arc; end one mode at 45 deg (image y down).
    hm, mean = _ring_heatmaps(c, 70.0, [[(130, 140, 0.6), (40, 50, 0.4)], [(190, 350, 1.0)], [(40, 50, 1.0)]])
    xy = marks_from_heatmaps(hm, mean, 4)
    radii = np.linalg.norm(xy[:3] - xy[3], axis=1)
    assert np.linalg.norm(mean[:3] - c, axis=1).min() < 0.75 * 70  # the means fall inside the circle
    np.testing.assert_allclose(radii, 70.0, atol=4.0)
    angles = np.degrees(np.arctan2(xy[:3, 1] - c[1], xy[:3, 0] - c[0])) % 360
    np.testing.assert_allclose(angles, [135.0, 270.0, 45.0], atol=4.0)
    np.testing.assert_array_equal(xy[3:], mean[3:])  # centre and tip untouched


def test_marks_at_peak_move_only_the_marks():
    img = cv2.imread(str(Path(__file__).parents[1] / "static" / "samples" / "real-1.jpg"))
    box = np.array([[64.0, 41.0, 358.0, 328.0]])
    mean = CropKeypointModel(DEFAULT_CROP_MODEL)
    peak = CropKeypointModel(DEFAULT_CROP_MODEL, marks_at_peak=True)
    assert mean.has_heatmaps and not mean.marks_at_peak and peak.marks_at_peak
    a, b = peak.predict(img, box)[0].keypoints_xy, mean.predict(img, box)[0].keypoints_xy
    np.testing.assert_allclose(a[3:], b[3:], atol=1e-9)
    assert np.abs(a[:3] - b[:3]).max() > 0.5
