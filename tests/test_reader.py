import math

import numpy as np
import pytest
from conftest import IMAGE_WH, face_skeleton, view_homography, view_skeleton
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from pipeline.geometry import dial_point, warp_points
from pipeline.reader import ValidityParams, read_skeleton
from pipeline.schema import (
    DialLayout,
    GaugeSpec,
    Keypoint,
    Method,
    Reason,
    Skeleton,
    Status,
    Tick,
    Visibility,
)


def spec270(**kw):
    return GaugeSpec(min_value=0, max_value=10, unit="bar", layout=DialLayout.symmetric(270), **kw)


@pytest.mark.parametrize("method", ["auto", "layout", "virtual_points", "virtual_points_sweep", "raw"])
def test_frontal_known_answer(method, layout270):
    sk = view_skeleton(layout270, 0.3)
    r = read_skeleton(sk, spec270(), image_wh=IMAGE_WH, method=method)
    assert r.status == Status.OK, r.message
    assert r.value == pytest.approx(3.0, abs=1e-9)
    assert r.normalized == pytest.approx(0.3, abs=1e-10)
    assert r.unit == "bar"
    assert r.method == (Method.LAYOUT if method == "auto" else Method(method))


def test_frontal_layout_homography_is_similarity_to_frame(layout270):
    sk = view_skeleton(layout270, 0.5)
    r = read_skeleton(sk, spec270(), method="layout")
    H = r.homography_array()
    assert abs(H[2, 0]) < 1e-12 and abs(H[2, 1]) < 1e-12
    rect = r.rectified_skeleton.xy()
    assert np.allclose(np.linalg.norm(rect[:3] - rect[3], axis=1), 200.0)


def test_auto_falls_back_to_virtual_points_without_layout(layout270):
    sk = view_skeleton(layout270, 0.7, pitch=20)
    r = read_skeleton(sk, GaugeSpec(min_value=0, max_value=10), image_wh=IMAGE_WH)
    assert r.ok and r.method == Method.VIRTUAL_POINTS


@settings(max_examples=150, deadline=None)
@given(
    position=st.floats(0.0, 1.0),
    sweep=st.floats(200.0, 320.0),
    pitch=st.floats(-60, 60),
    yaw=st.floats(-60, 60),
    roll=st.floats(-180, 180),
    focal=st.sampled_from([600.0, 1600.0]),
    ccw=st.booleans(),
)
def test_layout_reading_is_invariant_under_plane_homographies(position, sweep, pitch, yaw, roll, focal, ccw):
    """With a registered layout the reading is exact for any camera view of the dial."""
    if math.hypot(pitch, yaw) > 60:
        return
    layout = DialLayout.symmetric(sweep, "counter-clockwise" if ccw else "clockwise")
    spec = GaugeSpec(min_value=-5, max_value=15, direction=layout.direction, layout=layout)
    sk = view_skeleton(layout, position, pitch=pitch, yaw=yaw, roll=roll, focal=focal, radius_px=150)
    r = read_skeleton(sk, spec, image_wh=IMAGE_WH, method="layout")
    assert r.status == Status.OK, (r.reason, r.message)
    assert r.normalized == pytest.approx(position, abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(position=st.floats(0.0, 1.0), pitch=st.floats(-50, 50), yaw=st.floats(-50, 50))
def test_virtual_points_exact_under_affine_camera(position, pitch, yaw):
    """Point symmetry holds for an affine (very long focal) camera: the paper's method is exact
    (within tilts whose aspect ratio 1 / cos(tilt) stays under the paper's 1.5)."""
    assume(math.hypot(pitch, yaw) <= 45)
    layout = DialLayout.symmetric(270)
    sk = view_skeleton(layout, position, pitch=pitch, yaw=yaw, focal=1e7, radius_px=150)
    r = read_skeleton(sk, spec270(), method="virtual_points")
    assert r.ok, r.message
    assert r.normalized == pytest.approx(position, abs=1e-5)


def test_virtual_points_biased_under_wide_perspective(layout270):
    """Under a wide lens at steep tilt point symmetry fails: VP errs, layout does not."""
    errs = {"virtual_points": [], "layout": []}
    for p in np.linspace(0.05, 0.95, 10):
        sk = view_skeleton(layout270, p, pitch=45, yaw=30, focal=600, radius_px=200)
        for m in errs:
            errs[m].append(abs(read_skeleton(sk, spec270(), method=m).normalized - p))
    assert max(errs["layout"]) < 1e-9
    assert np.mean(errs["virtual_points"]) > 1e-3


def test_vp_square_target_stretches_240_sweep_and_paper_falls_back_to_raw():
    layout = DialLayout.symmetric(240)
    sk = view_skeleton(layout, 0.4)
    paper = read_skeleton(sk, GaugeSpec(layout=layout), method="virtual_points")
    assert paper.method == Method.RAW and "aspect_ratio_fallback" in paper.flags
    sweep = read_skeleton(sk, GaugeSpec(layout=layout), method="virtual_points_sweep")
    assert sweep.method == Method.VIRTUAL_POINTS_SWEEP and sweep.normalized == pytest.approx(0.4, abs=1e-9)


def _skel(xy, **kw):
    return Skeleton.from_xy(np.asarray(xy, float), **kw)


GOOD = warp_points(view_homography(), face_skeleton(DialLayout.symmetric(270), 0.4))


@pytest.mark.parametrize(
    "mutate, reason",
    [
        (lambda xy: xy.__setitem__((4, 0), np.nan), Reason.INVALID_COORDINATES),
        (lambda xy: xy.__setitem__((1, 1), np.inf), Reason.INVALID_COORDINATES),
        (lambda xy: xy.__setitem__(4, xy[3]), Reason.TIP_ON_CENTER),
        (lambda xy: xy.__setitem__(0, xy[3] + 0.5), Reason.ZERO_RADIUS),
        (lambda xy: xy.__setitem__(2, [5000.0, 480.0]), Reason.POINT_OUTSIDE_IMAGE),
        (lambda xy: xy.__setitem__(4, xy[3] + 2 * (xy[4] - xy[3])), Reason.TIP_RADIUS),
        # With a layout the four points are mapped exactly, so the radius ratio is 1 in the
        # rectified frame by construction; the tip radius is what exposes the bad mid there.
        (
            lambda xy: xy.__setitem__(1, xy[3] + 0.2 * (xy[1] - xy[3])),
            {"auto": Reason.TIP_RADIUS, "virtual_points": Reason.RADIUS_RATIO, "raw": Reason.RADIUS_RATIO},
        ),
        # Start and end swapped: the model confused them; the number would be 1 - true.
        (lambda xy: xy.__setitem__([0, 2], xy[[2, 0]]), Reason.DIRECTION_MISMATCH),
        # Needle pinned far below the start mark.
        (lambda xy: xy.__setitem__(4, dial_point(180, 150, xy[3])[0]), Reason.OUT_OF_SCALE),
    ],
)
@pytest.mark.parametrize("method", ["auto", "virtual_points", "raw"])
def test_degenerate_inputs_give_reasons(mutate, reason, method):
    xy = GOOD.copy()
    mutate(xy)
    spec = GaugeSpec(min_value=0, max_value=10) if method != "auto" else spec270()
    r = read_skeleton(_skel(xy), spec, image_wh=IMAGE_WH, method=method)
    assert r.status == Status.UNAVAILABLE
    expected = reason[method] if isinstance(reason, dict) else reason
    assert r.reason == expected, r.message
    assert r.value is None and r.message


def test_collinear_start_center_end():
    c = np.array([640.0, 480.0])
    xy = np.vstack([c + [-100, 0], c + [0, -100], c + [100, 0], c, c + [0, -80]])
    for method in ("virtual_points", "auto"):
        r = read_skeleton(_skel(xy), GaugeSpec(), image_wh=IMAGE_WH, method=method)
        assert r.reason == Reason.DEGENERATE_GEOMETRY, r.message
    all_on_line = np.vstack([c + [-100, 0], c + [-50, 0], c + [100, 0], c, c + [80, 0]])
    r = read_skeleton(_skel(all_on_line), spec270(), image_wh=IMAGE_WH)
    assert r.reason == Reason.DEGENERATE_GEOMETRY


def test_a_180_degree_layout_reads_only_with_a_view_of_the_dial():
    """Start, centre and end of a 180° layout on a line fix the view but for the
    perspective across that line: with a view of the dial plane (the refinement
    gives one) it reads exactly; from the keypoints alone, no number (taking no
    perspective across would be about 1 % of full scale off at 30°, 3 % close up)."""
    layout = DialLayout.symmetric(180)
    spec = GaugeSpec(layout=layout, min_value=0, max_value=10)
    tilted = dict(pitch=30, yaw=15, roll=25, focal=800)
    H = np.linalg.inv(view_homography(**tilted))  # image -> the dial plane
    for position in (0.1, 0.35, 0.8):
        sk = view_skeleton(layout, position, **tilted)
        r = read_skeleton(sk, spec)
        assert r.reason == Reason.DEGENERATE_LAYOUT and "view of the dial" in r.message
        # The view up to a similarity (as a refinement's frame is) is enough.
        S = np.array([[0.0, -3.0, 5.0], [3.0, 0.0, -2.0], [0.0, 0.0, 1.0]])
        r = read_skeleton(sk, spec, reference_homography=S @ H)
        assert r.ok and "collinear_layout_view" in r.flags
        assert r.value == pytest.approx(10 * position, abs=1e-6)
    # Points that do not lie as the layout has them fit no view of it.
    xy = view_skeleton(layout, 0.5).xy()
    xy[3] += [0.0, 12.0]  # the centre 7 % of the radius off the start-end line
    r = read_skeleton(Skeleton.from_xy(xy), spec, reference_homography=np.linalg.inv(view_homography()))
    assert r.reason == Reason.DEGENERATE_LAYOUT and "fit no view" in r.message


def test_a_nearly_180_degree_layout_is_not_thrown_by_keypoint_noise():
    """At 186° start, centre and end are nearly on a line: the exact four-point map
    turns keypoints 1 % of the radius off into readings several % off (p90 5.9 %
    of full scale at 185°, measured); with a view of the dial, the fit that
    takes the perspective from it is not thrown."""
    layout = DialLayout.symmetric(186)
    spec = GaugeSpec(layout=layout, min_value=0, max_value=100)
    rng = np.random.default_rng(3)
    errors = []
    for _ in range(60):
        position = rng.uniform(0.05, 0.95)
        view = dict(pitch=rng.uniform(-40, 40), yaw=rng.uniform(-40, 40), roll=rng.uniform(-180, 180))
        xy = view_skeleton(layout, position, **view).xy() + rng.normal(0, 1.8, (5, 2))
        plane = np.linalg.inv(view_homography(**view))
        assert read_skeleton(Skeleton.from_xy(xy), spec).reason == Reason.DEGENERATE_LAYOUT
        r = read_skeleton(Skeleton.from_xy(xy), spec, reference_homography=plane)
        if r.ok:
            errors.append(abs(r.value - 100 * position))
    assert len(errors) >= 50
    assert np.percentile(errors, 90) < 1.0


def test_layout_method_needs_layout():
    r = read_skeleton(view_skeleton(DialLayout.symmetric(270), 0.5), GaugeSpec(), method="layout")
    assert r.reason == Reason.LAYOUT_UNKNOWN


def test_incomplete_and_low_confidence():
    sk = Skeleton.from_xy(GOOD).model_copy(
        update={"mid": Keypoint(x=0, y=0, visibility=Visibility.NOT_LABELLED)}
    )
    assert read_skeleton(sk, spec270()).reason == Reason.INCOMPLETE_SKELETON
    low = Skeleton.from_xy(GOOD, confidence=[0.9, 0.9, 0.3, 0.9, 0.9])
    r = read_skeleton(low, spec270())
    assert r.reason == Reason.LOW_CONFIDENCE and "end 0.30" in r.message
    r = read_skeleton(Skeleton.from_xy(GOOD), spec270(), detection_confidence=0.1)
    assert r.reason == Reason.LOW_CONFIDENCE
    ok = read_skeleton(Skeleton.from_xy(GOOD, confidence=[0.9] * 5), spec270(), detection_confidence=0.8)
    assert ok.ok and ok.confidence == pytest.approx(0.8)


def test_end_stop_tolerance_clamps_and_flags(layout270):
    spec = spec270()
    over = face_skeleton(layout270, 1.0)
    over[4] = dial_point(135 + 270 * 0.02, 0.85, np.zeros(2))[0]
    r = read_skeleton(Skeleton.from_xy(warp_points(view_homography(), over)), spec)
    assert r.ok and r.value == pytest.approx(10.0) and "beyond_end" in r.flags
    assert r.position == pytest.approx(1.02)
    under = face_skeleton(layout270, 0.0)
    under[4] = dial_point(-135 - 270 * 0.01, 0.85, np.zeros(2))[0]
    r = read_skeleton(Skeleton.from_xy(warp_points(view_homography(), under)), spec)
    assert r.ok and r.value == pytest.approx(0.0) and "below_start" in r.flags


def test_non_linear_ticks_through_reader(layout270):
    spec = spec270(ticks=(Tick(position=0.5, value=1.0),))
    r = read_skeleton(view_skeleton(layout270, 0.75, pitch=30), spec)
    assert r.value == pytest.approx(5.5, abs=1e-6)
    assert r.normalized == pytest.approx(0.55, abs=1e-7)
    assert r.position == pytest.approx(0.75, abs=1e-7)


def test_radius_ratio_rectified_frame_keeps_oblique_views(layout270):
    """At steep tilt the image radius ratio can fall under 0.4 for a perfectly good view."""
    sk = view_skeleton(layout270, 0.5, pitch=78, focal=1600)
    xy = sk.xy()
    r_img = np.linalg.norm(xy[:3] - xy[3], axis=1)
    assert r_img.min() / r_img.max() < 0.4
    assert read_skeleton(sk, spec270()).ok
    paper = read_skeleton(sk, spec270(), params=ValidityParams(radius_ratio_frame="image"))
    assert paper.reason == Reason.RADIUS_RATIO


def test_virtual_point_boundary_constraint(layout270):
    # End mark 5 px from the right border: inside the image, but its mirror S' is too.
    sk = view_skeleton(layout270, 0.5, offset=(1275 - 640 - 180 * np.sqrt(0.5), 0))
    assert 0 < IMAGE_WH[0] - sk.end.x < 10
    r = read_skeleton(sk, GaugeSpec(), image_wh=IMAGE_WH, method="virtual_points")
    assert r.reason == Reason.VIRTUAL_POINT_OUTSIDE
    assert read_skeleton(sk, spec270(), image_wh=IMAGE_WH).ok  # the layout needs no virtual points


def test_never_raises_on_random_garbage():
    rng = np.random.default_rng(1)
    for _ in range(300):
        xy = rng.normal(600, 300, (5, 2))
        if rng.random() < 0.3:
            xy[rng.integers(0, 5)] = xy[rng.integers(0, 5)]
        for method in ("auto", "virtual_points", "raw"):
            r = read_skeleton(
                _skel(xy), spec270() if method == "auto" else GaugeSpec(), image_wh=IMAGE_WH, method=method
            )
            if r.ok:
                assert 0 <= r.normalized <= 1 and math.isfinite(r.value)
            else:
                assert r.reason is not None


def test_paper_square_reads_narrow_panel_meter():
    """A 90° scale also has start and end 90° apart: the same square, other arc."""
    layout = DialLayout.symmetric(90)
    for p in (0.1, 0.5, 0.9):
        r = read_skeleton(view_skeleton(layout, p), GaugeSpec(), method="virtual_points")
        assert r.ok and r.method == Method.VIRTUAL_POINTS
        assert r.normalized == pytest.approx(p, abs=1e-9)
