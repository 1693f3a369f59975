"""The crop model's self-consistency gate (pipeline.inference.consistency_gate): a
reading whose perturbed crops disagree, or mostly give no reading, is refused with
reason ``inconsistent``; a consistent one keeps its value and says its spread."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import IMAGE_WH, perturbed_detection, view_skeleton

from pipeline.detector import Detection
from pipeline.inference import consistency_gate, read_detection
from pipeline.reader import ValidityParams, read_skeleton
from pipeline.schema import DialLayout, GaugeSpec, Method, Reason, Status

SPEC = GaugeSpec(min_value=0, max_value=10, unit="bar")  # no layout: virtual points
# The spread threshold alone (the reliability gate: tests/test_trust.py).
NO_IMAGE_CHECKS = ValidityParams(
    refine_needle=False,
    require_needle_confirmation=False,
    max_spread_fs=1.5,
    max_spread_ungated_fs=None,
    trust_gate=False,
)


def _detection(perturbed: np.ndarray) -> Detection:
    return perturbed_detection(perturbed)


def _perturbed(tip_turns_deg=(0.0,) * 7, rng_seed=0) -> np.ndarray:
    """Seven copies of a frontal skeleton at 30 % of a 270° scale, each within 0.2 px
    of it, the tip of copy i turned by ``tip_turns_deg[i]`` about the centre."""
    xy = view_skeleton(DialLayout.symmetric(270), 0.3).xy()
    rng = np.random.default_rng(rng_seed)
    out = []
    for turn in tip_turns_deg:
        k = xy + rng.uniform(-0.2, 0.2, xy.shape)
        c, t = k[3], k[4] - k[3]
        a = np.radians(turn)
        k[4] = c + [t[0] * np.cos(a) - t[1] * np.sin(a), t[0] * np.sin(a) + t[1] * np.cos(a)]
        out.append(k)
    return np.stack(out)


def _read(det: Detection, params: ValidityParams = NO_IMAGE_CHECKS):
    return read_skeleton(det.skeleton(), SPEC, image_wh=IMAGE_WH, method=Method.AUTO, params=params)


def test_a_consistent_reading_keeps_its_value_and_says_its_spread():
    det = _detection(_perturbed())
    first = _read(det)
    assert first.ok
    r = consistency_gate(first, det, SPEC, image_wh=IMAGE_WH, params=NO_IMAGE_CHECKS)
    assert r.ok and r.value == first.value
    assert 0 <= r.spread_fs < 0.2


def test_perturbed_crops_that_disagree_refuse_the_reading():
    # Three of seven crops see the needle 10 degrees off: 3.7 % of the 270 degree sweep.
    det = _detection(_perturbed((0, 10, 0, -10, 0, 10, 0)))
    first = _read(det)
    assert first.ok
    r = consistency_gate(first, det, SPEC, image_wh=IMAGE_WH, params=NO_IMAGE_CHECKS)
    assert r.status == Status.UNAVAILABLE and r.reason == Reason.INCONSISTENT and r.value is None
    assert r.spread_fs == pytest.approx(10 / 270 * 100, abs=0.3)
    assert "spread" in r.message and r.skeleton is not None
    # The same readings pass a looser gate, and without a gate the spread is only measured.
    loose = NO_IMAGE_CHECKS.model_copy(update={"max_spread_fs": 5.0})
    assert consistency_gate(first, det, SPEC, image_wh=IMAGE_WH, params=loose).ok
    measured = consistency_gate(
        first, det, SPEC, image_wh=IMAGE_WH, params=NO_IMAGE_CHECKS.model_copy(update={"max_spread_fs": None})
    )
    assert measured.ok and measured.spread_fs == pytest.approx(r.spread_fs)


def test_most_perturbed_crops_without_a_reading_refuse_it():
    det = _detection(_perturbed())
    first = _read(det)
    broken = det.keypoints_perturbed_xy.copy()
    broken[:4, 4] = broken[:4, 3]  # four of seven put the tip on the centre
    det = _detection(broken)
    r = consistency_gate(first, det, SPEC, image_wh=IMAGE_WH, params=NO_IMAGE_CHECKS)
    assert r.reason == Reason.INCONSISTENT and "only 3 of 7" in r.message


def test_read_detection_gates_the_crop_models_reading():
    h, w = IMAGE_WH[1], IMAGE_WH[0]
    image = np.full((h, w, 3), 128, np.uint8)
    det = _detection(_perturbed((0, 12, 0, -12, 0, 12, 0)))
    r = read_detection(image, det, SPEC, Method.AUTO, NO_IMAGE_CHECKS, True, None)
    assert r.reason == Reason.INCONSISTENT
    # A detection with one crop (no perturbations) is not gated.
    plain = Detection(**{**det.__dict__, "keypoints_perturbed_xy": None})
    r = read_detection(image, plain, SPEC, Method.AUTO, NO_IMAGE_CHECKS, True, None)
    assert r.ok and r.spread_fs is None


def test_the_reason_is_documented():
    from pathlib import Path

    readme = (Path(__file__).parents[1] / "README.md").read_text()
    assert "| `inconsistent` |" in readme and "`spread_fs`" in readme


def test_a_registered_type_the_refinement_cannot_find_is_read_from_the_crop_keypoints():
    # A blank image: the dial refinement finds no dial; the crop model's keypoints
    # (virtual points at the registered sweep) read 30 % of the 0-10 scale.
    h, w = IMAGE_WH[1], IMAGE_WH[0]
    image = np.full((h, w, 3), 128, np.uint8)
    spec = SPEC.model_copy(update={"layout": DialLayout.symmetric(270)})
    det = _detection(_perturbed())
    r = read_detection(image, det, spec, Method.AUTO, NO_IMAGE_CHECKS, True, None)
    assert r.ok and r.value == pytest.approx(3.0, abs=0.05)
    assert r.method == Method.VIRTUAL_POINTS_SWEEP and r.spread_fs is not None
    assert "crop_keypoints" in r.flags and any(f.startswith("refine_") for f in r.flags)
    # Without the fallback, or asked for the layout's homography, it stays dial_not_found.
    off = read_detection(image, det, spec, Method.AUTO, NO_IMAGE_CHECKS, True, None, fallback=False)
    assert off.reason == Reason.DIAL_NOT_FOUND and "crop model" not in off.message
    layout = read_detection(image, det, spec, Method.LAYOUT, NO_IMAGE_CHECKS, True, None)
    assert layout.reason == Reason.DIAL_NOT_FOUND
    # Crops that disagree: refused, and the message says why both ways failed.
    shaky = _detection(_perturbed((0, 12, 0, -12, 0, 12, 0)))
    r = read_detection(image, shaky, spec, Method.AUTO, NO_IMAGE_CHECKS, True, None)
    assert r.reason == Reason.DIAL_NOT_FOUND and "inconsistent" in r.message and r.value is None
