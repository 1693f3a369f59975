"""The needle mask of the crop model: its decoding (the tip turned to the mask's
direction about the centre) and its training targets (the needle outline's area
in each heatmap cell)."""

from __future__ import annotations

import numpy as np
import pytest

from datasets.crop_pool import NEEDLE_POINTS, needle_mask_target, needle_outline, needle_quad
from pipeline.crop import NEEDLE_MIN_MASS, needle_tip_from_mask

SIZE, STRIDE = 192, 4


def _mask_along(centre, angle_deg: float, length: float, width: float = 2.0) -> np.ndarray:
    """A needle mask on the stride-4 grid: the area of a bar from the centre out to ``length``."""
    a = np.radians(angle_deg)
    tip = np.asarray(centre, float) + length * np.array([np.cos(a), np.sin(a)])
    n = np.array([-np.sin(a), np.cos(a)]) * width / 2
    base = np.asarray(centre, float) + 0.1 * (tip - centre)
    return needle_mask_target(np.array([base + n, tip + n, tip - n, base - n]))


@pytest.mark.parametrize(
    "true_deg, keypoint_deg", [(30.0, 36.0), (-120.0, -112.0), (179.0, -175.0), (90.0, 90.0)]
)
def test_the_tip_turns_to_the_masks_direction_and_keeps_its_distance(true_deg, keypoint_deg):
    c = np.array([96.3, 95.1])
    mask = _mask_along(c, true_deg, 60.0)
    a = np.radians(keypoint_deg)
    tip = c + 52.0 * np.array([np.cos(a), np.sin(a)])
    turned = needle_tip_from_mask(mask, c, tip, STRIDE)
    d = turned - c
    assert np.linalg.norm(d) == pytest.approx(52.0)
    err = (np.degrees(np.arctan2(d[1], d[0])) - true_deg + 180) % 360 - 180
    assert abs(err) < 1.0


def test_a_mask_with_too_little_needle_or_another_needle_leaves_the_tip():
    c, tip = np.array([96.0, 96.0]), np.array([150.0, 96.0])
    assert needle_tip_from_mask(np.zeros((48, 48)), c, tip, STRIDE) is None
    # A second needle 90 degrees away lies outside the cone: not taken for this one.
    assert needle_tip_from_mask(_mask_along(c, 90.0, 60.0), c, tip, STRIDE) is None
    faint = _mask_along(c, 0.0, 60.0) * 0.02
    assert faint.sum() < NEEDLE_MIN_MASS and needle_tip_from_mask(faint, c, tip, STRIDE) is None
    # A tip on the centre or not finite has no direction to turn.
    assert needle_tip_from_mask(_mask_along(c, 0.0, 60.0), c, c + 1.0, STRIDE) is None
    assert needle_tip_from_mask(_mask_along(c, 0.0, 60.0), c, np.array([np.nan, 1.0]), STRIDE) is None


def test_the_mask_target_covers_the_outline_and_nothing_else():
    c, tip = np.array([60.0, 100.0]), np.array([150.0, 40.0])
    t = needle_mask_target(needle_quad(c, tip))
    assert t.shape == (SIZE // STRIDE, SIZE // STRIDE) and t.min() >= 0 and t.max() <= 1
    ys, xs = np.nonzero(t > 0.05)
    cells = np.stack([xs, ys], 1) * STRIDE + (STRIDE - 1) / 2
    u = (tip - c) / np.linalg.norm(tip - c)
    across = np.abs((cells - c) @ np.array([-u[1], u[0]]))
    along = (cells - c) @ u / np.linalg.norm(tip - c)
    assert across.max() < 1.5 * STRIDE and along.min() > 0.0 and along.max() < 1.05
    # The needle's cells hold about its area: a long thin needle still marks every cell it crosses.
    assert t.sum() * STRIDE**2 >= 0.8 * np.linalg.norm(tip - c) * 0.9


def test_outlines_are_padded_to_a_fixed_length_and_refused_when_too_long():
    poly = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 4.0], [1.0, 2.0]])
    out = needle_outline(poly)
    assert out.shape == (NEEDLE_POINTS, 2) and np.array_equal(out[:4], poly) and np.all(out[4:] == poly[-1])
    np.testing.assert_allclose(needle_mask_target(out), needle_mask_target(poly), atol=0.01)
    with pytest.raises(ValueError, match="needle outline"):
        needle_outline(np.zeros((NEEDLE_POINTS + 1, 2)))
