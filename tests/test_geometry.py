import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from pipeline.errors import GeometryError
from pipeline.geometry import (
    circular_distance_deg,
    collinear_triple,
    cw_delta_deg,
    dial_angle_deg,
    dial_point,
    find_homography_dlt,
    jacobian_det,
    triangle_area_ratio,
    warp_points,
)

SQUARE = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)


def test_identity_homography():
    H = find_homography_dlt(SQUARE * 100, SQUARE * 100)
    assert np.allclose(H, np.eye(3), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-0.3, 0.3), min_size=8, max_size=8))
def test_dlt_recovers_random_homography(perturb):
    H_true = np.eye(3) + np.array(perturb + [0.0]).reshape(3, 3) * np.array(
        [[1, 1, 100], [1, 1, 100], [0.001, 0.001, 0]]
    )
    src = np.array([[10, 20], [300, 40], [280, 260], [30, 240], [150, 150]], float)
    dst = warp_points(H_true, src)
    assume(np.all(np.isfinite(dst)))
    try:
        H = find_homography_dlt(src[:4], dst[:4])
    except GeometryError:
        # Refused only where the map squeezes three of the four target points onto a line.
        assert collinear_triple(dst[:4]) is not None
    else:
        assert np.allclose(warp_points(H, src), dst, atol=1e-6)


def test_collinear_points_raise():
    pts = np.array([[0, 0], [1, 1], [2, 2], [0, 5]], float)
    with pytest.raises(GeometryError, match="collinear"):
        find_homography_dlt(pts, SQUARE)
    with pytest.raises(GeometryError):
        find_homography_dlt(np.zeros((4, 2)), SQUARE)
    with pytest.raises(GeometryError, match="non-finite"):
        find_homography_dlt(np.array([[np.nan, 0], [1, 0], [1, 1], [0, 1]]), SQUARE)
    with pytest.raises(ValueError, match="N >= 4"):
        find_homography_dlt(SQUARE[:3], SQUARE[:3])


def test_warp_points_round_trip_and_infinity():
    H = np.array([[1.2, 0.1, 5], [-0.05, 0.9, 3], [1e-4, 2e-4, 1]])
    pts = np.random.default_rng(0).uniform(0, 500, (20, 2))
    back = warp_points(np.linalg.inv(H), warp_points(H, pts))
    assert np.allclose(back, pts, atol=1e-9)
    H_horizon = np.array([[1, 0, 0], [0, 1, 0], [1, 0, -1.0]])
    assert np.isinf(warp_points(H_horizon, np.array([[1.0, 5.0]]))).all()


def test_angles():
    c = np.array([10.0, 10.0])
    pts = dial_point([0, 90, 180, 270], 5, c)
    assert np.allclose(pts, [[10, 5], [15, 10], [10, 15], [5, 10]])
    assert np.allclose(dial_angle_deg(pts, c), [0, 90, 180, 270])
    assert cw_delta_deg(350, 10) == pytest.approx(20)
    assert circular_distance_deg(350, 10) == pytest.approx(20)
    assert circular_distance_deg(10, 350) == pytest.approx(20)


def test_orientation_and_collinearity_measures():
    mirror = np.diag([-1.0, 1.0, 1.0])
    assert jacobian_det(mirror, np.zeros(2)) < 0 < jacobian_det(np.eye(3), np.zeros(2))
    assert triangle_area_ratio(np.zeros(2), np.array([1.0, 0]), np.array([2.0, 0])) == 0.0
