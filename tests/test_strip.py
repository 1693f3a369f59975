"""The needle strip (the third stage, pipeline/strip.py): its geometry, the bundled
model's export against PyTorch's own output on the same weights
(tests/fixtures/strip, made by build_strip_fixture.py), and that it moves a needle
handed over off its place back towards it."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.config import DEFAULT_CROP_MODEL, DEFAULT_NEEDLE_MODEL
from pipeline.crop import crop_to_image_xy, image_to_crop_xy
from pipeline.detector import CropKeypointModel, _session
from pipeline.errors import ModelFileError
from pipeline.strip import NeedleStripModel, strip_affine

FIXTURE = Path(__file__).parent / "fixtures" / "strip"


@pytest.fixture(scope="module")
def strip():
    return NeedleStripModel(DEFAULT_NEEDLE_MODEL, _session(DEFAULT_NEEDLE_MODEL, None))


def test_the_strip_lies_along_the_needle_whatever_its_direction():
    size, extent = (48, 84), (0.35, 1.35, 0.5)
    for deg in (0.0, 37.0, 135.0, -100.0):
        a = np.radians(deg)
        c = np.array([200.0, 150.0])
        t = c + 60.0 * np.array([np.cos(a), np.sin(a)])
        A = strip_affine(c, t, size_hw=size, extent=extent)
        pts = image_to_crop_xy(A, np.stack([c, t]))
        s = 84 / (1.7 * 60.0)
        np.testing.assert_allclose(pts, [[0.35 * 60 * s, 30 * s], [1.35 * 60 * s, 30 * s]], atol=1e-9)
        side = c + 10.0 * np.array([-np.sin(a), np.cos(a)])  # the needle's left hand, y down
        assert image_to_crop_xy(A, side)[0, 1] > pts[0, 1]
        np.testing.assert_allclose(crop_to_image_xy(A, pts), np.stack([c, t]), atol=1e-9)


def test_the_export_matches_pytorch_on_the_same_weights(strip):
    ref = json.loads((FIXTURE / "torch_outputs.json").read_text())
    strips = np.stack([cv2.imread(str(FIXTURE / n), cv2.IMREAD_COLOR) for n in ref["strips"]])
    from pipeline.crop import crops_to_input

    (pts,) = strip.session.run(None, {strip.input_name: crops_to_input(strips)})
    assert np.abs(pts - np.array(ref["points_xy"])).max() <= 0.01


def test_metadata_and_a_file_of_another_kind(strip):
    assert (
        strip.metadata["gauge_reader_kind"] == "needle_strip"
        and strip.metadata["normalisation"] == "RGB, /255"
    )
    assert strip.size_hw == tuple(json.loads(strip.metadata["strip_size_hw"]))
    with pytest.raises(ModelFileError, match="not a needle strip model"):
        NeedleStripModel(DEFAULT_CROP_MODEL, _session(DEFAULT_CROP_MODEL, None))
    with pytest.raises(ModelFileError, match="not a crop keypoint model"):
        CropKeypointModel(DEFAULT_NEEDLE_MODEL)


def test_a_needle_handed_over_off_its_place_moves_back_towards_it(strip):
    from datasets.scene import SceneParams, render_scene

    before, after = [], []
    for seed in range(3):
        scene = render_scene(np.random.default_rng(90_000 + seed), SceneParams())
        for g in scene.gauges:
            c, t = g.keypoints[3], g.keypoints[4]
            length = float(np.linalg.norm(t - c))
            if length < 20 or not np.all(g.visibility[3:] > 0):
                continue
            u = (t - c) / length
            n = np.array([-u[1], u[0]])
            c0, t0 = c + 0.08 * length * n, t - 0.08 * length * u + 0.05 * length * n  # off by 8-9 %
            (c1,), (t1,) = strip.refine(scene.image, c0[None], t0[None])
            before.append((np.linalg.norm(c0 - c) + np.linalg.norm(t0 - t)) / length)
            after.append((np.linalg.norm(c1 - c) + np.linalg.norm(t1 - t)) / length)
    assert len(before) >= 3
    assert np.median(after) < 0.5 * np.median(before)


def test_a_needle_too_short_or_not_finite_keeps_its_points(strip):
    img = np.full((100, 100, 3), 200, np.uint8)
    c = np.array([[50.0, 50.0], [50.0, 50.0], [np.nan, 1.0]])
    t = np.array([[51.0, 50.0], [80.0, 50.0], [60.0, 60.0]])
    c1, t1 = strip.refine(img, c, t)
    np.testing.assert_array_equal(c1[[0, 2]], c[[0, 2]])
    np.testing.assert_array_equal(t1[[0, 2]], t[[0, 2]])
    assert np.all(np.isfinite(c1[1])) and np.all(np.isfinite(t1[1]))


def test_the_crop_model_places_every_perturbed_needle_and_gates_on_its_own():
    img = cv2.imread(str(Path(__file__).parents[1] / "static" / "samples" / "real-1.jpg"))
    box = np.array([64.0, 41.0, 358.0, 328.0])
    from pipeline.detector import PERTURBATIONS, Detection

    det = Detection(box, 0.9, 0, "gauge", np.zeros((5, 2)), np.ones(5))
    with_strip = CropKeypointModel(DEFAULT_CROP_MODEL)
    without = CropKeypointModel(DEFAULT_CROP_MODEL, needle_strip=None)
    assert with_strip.needle_strip is not None and without.needle_strip is None
    (a,), (b,) = with_strip.refine_detections(img, [det]), without.refine_detections(img, [det])
    # The gate's perturbed keypoints are the crop model's own (its consistency, measured);
    # the reading's are the median of the strip's placements of each perturbed needle.
    np.testing.assert_allclose(a.keypoints_perturbed_xy, b.keypoints_perturbed_xy, atol=1e-9)
    np.testing.assert_allclose(a.keypoints_xy[:3], b.keypoints_xy[:3], atol=1e-9)
    assert np.abs(a.keypoints_xy[3:] - b.keypoints_xy[3:]).max() > 0.1
    affines = [with_strip.affine(box, r, k, sh) for r, k, sh in PERTURBATIONS]
    ck = with_strip.read_crops(img, affines, group=len(affines))
    first = np.stack([c.keypoints_xy for c in ck])
    centres, tips = with_strip.needle_strip.refine(img, first[:, 3], first[:, 4])
    np.testing.assert_allclose(a.keypoints_xy[3], np.median(centres, axis=0), atol=1e-6)
    np.testing.assert_allclose(a.keypoints_xy[4], np.median(tips, axis=0), atol=1e-6)
