import numpy as np
import pytest
from conftest import face_skeleton, view_homography

from pipeline.errors import GeometryError
from pipeline.geometry import warp_points
from pipeline.layout import estimate_layout, frontal_angles
from pipeline.schema import DialLayout, Direction


def _views(layout, n, rng, **kw):
    out = []
    for _ in range(n):
        H = view_homography(roll=float(rng.uniform(-180, 180)), **kw)
        out.append(warp_points(H, face_skeleton(layout, float(rng.uniform(0, 1)))))
    return out


@pytest.mark.parametrize("sweep", [90.0, 240.0, 270.0, 300.0])
def test_frontal_estimate_recovers_layout(sweep):
    lay = DialLayout.symmetric(sweep)
    est = estimate_layout(_views(lay, 5, np.random.default_rng(0)))
    assert est.layout.start_deg == pytest.approx(-sweep / 2, abs=1e-6)
    assert est.layout.end_deg == pytest.approx(sweep / 2, abs=1e-6)
    assert est.layout.mid_deg == pytest.approx(0, abs=1e-6)
    assert max(est.spread_deg) < 1e-6 and est.n_used == 5


def test_affine_estimate_measures_sweep_from_oblique_telephoto_views():
    lay = DialLayout.symmetric(240)
    rng = np.random.default_rng(1)
    views = []
    for _ in range(7):
        views += _views(
            lay, 1, rng, pitch=float(rng.uniform(-45, 45)), yaw=float(rng.uniform(-45, 45)), focal=1e7
        )
    est = estimate_layout(views, assume="affine")
    assert est.layout.sweep_deg == pytest.approx(240, abs=1e-3)


def test_homography_estimate_with_marker_like_map():
    lay = DialLayout(start_deg=-130, mid_deg=5, end_deg=130)
    H = view_homography(pitch=50, yaw=10, focal=600)
    xy = warp_points(H, face_skeleton(lay, 0.2))
    s, m, e = frontal_angles(xy, assume="homography", homography=np.linalg.inv(H))
    assert (s, m, e) == pytest.approx((-130, 5, 130), abs=1e-6)


def test_outliers_are_rejected_by_median_and_direction():
    lay = DialLayout.symmetric(270)
    views = _views(lay, 6, np.random.default_rng(2))
    bad = views[0].copy()
    bad[[0, 2]] = bad[[2, 0]]  # start and end swapped: runs counter-clockwise
    est = estimate_layout([*views, bad])
    assert est.n_rejected == 1 and est.layout.direction == Direction.CLOCKWISE
    assert est.layout.sweep_deg == pytest.approx(270, abs=1e-6)


def test_no_usable_skeleton_raises():
    line = np.array([[0, 0], [1, 0], [2, 0], [1, 0], [1, 1]], float)
    with pytest.raises(GeometryError, match="no usable skeleton"):
        estimate_layout([line], assume="affine")


def test_one_oblique_photo_says_it_cannot_fix_the_layout():
    """Issue 18: one oblique photo of a 270° dial gave "294.0° ± 0.0°".  Its estimate is
    off by degrees under perspective, and the uncertainty must say so (never ± 0 from
    one view) and ask for another photo."""
    lay = DialLayout.symmetric(270)
    xy = warp_points(view_homography(pitch=18, yaw=24, roll=20, focal=600), face_skeleton(lay, 0.3))
    est = estimate_layout([xy], assume="affine")
    err = max(abs(est.layout.start_deg + 135), abs(est.layout.end_deg - 135), abs(est.layout.mid_deg))
    assert err > 3.0  # the estimate really is off
    assert est.uncertainty_deg >= err and est.needs_another_view


def test_a_face_on_photo_is_trusted_with_a_nonzero_uncertainty():
    lay = DialLayout.symmetric(270)
    xy = warp_points(view_homography(roll=20, focal=600), face_skeleton(lay, 0.3))
    est = estimate_layout([xy], assume="affine")
    assert est.layout.sweep_deg == pytest.approx(270, abs=1e-3)
    assert 0.1 < est.uncertainty_deg < 2.0 and not est.needs_another_view
    # More face-on photos shrink the click-noise part.
    views = [warp_points(view_homography(roll=r, focal=600), face_skeleton(lay, 0.3)) for r in (0, 40, 80)]
    assert estimate_layout(views, assume="affine").uncertainty_deg < est.uncertainty_deg
