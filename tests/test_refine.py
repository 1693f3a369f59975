"""Dial refinement: marks, centre and needle found on the dial from a rough seed."""

import numpy as np
import pytest

from datasets.synthetic import DialStyle, face_to_image_homography, place_face, random_style, render_face
from pipeline.geometry import circular_distance_deg, dial_angle_deg, warp_points
from pipeline.reader import read_skeleton
from pipeline.refine import dial_view, refine_skeleton
from pipeline.schema import DialLayout, GaugeSpec, Skeleton


def _spec(sweep: float) -> GaugeSpec:
    return GaugeSpec(name="t", unit="bar", min_value=0, max_value=10, layout=DialLayout.symmetric(sweep))


def _photo(spec, style, position, *, pitch=0.0, yaw=0.0, roll=12.0, radius_px=150):
    """A rendered dial under a known camera on a plain background: image, true
    keypoints, the detector-like box (the housing's extent) and the tick radius."""
    face = render_face(layout=spec.layout, position=position, spec=spec, size_px=512, style=style)
    H = face_to_image_homography(
        face,
        image_wh=(800, 600),
        radius_px=radius_px,
        focal_px=1400,
        pitch_deg=pitch,
        yaw_deg=yaw,
        roll_deg=roll,
    )
    bg = np.full((600, 800, 3), (90, 110, 100), np.uint8)
    img, kp = place_face(face, H, bg)
    ys, xs = np.nonzero(warp_alpha(face, H) > 0.5)
    box = np.array([xs.min(), ys.min(), xs.max(), ys.max()], float)
    return img, kp, box


def warp_alpha(face, H):
    import cv2

    return cv2.warpPerspective(face.alpha, H, (800, 600))


def _seed(kp: np.ndarray) -> np.ndarray:
    """A centre off by about the bundled model's median centre error (8 % of the radius)."""
    r = np.linalg.norm(kp[0] - kp[3])
    return kp[3] + np.array([0.06, -0.05]) * r


@pytest.mark.parametrize(
    ("sweep", "position", "pitch", "yaw"),
    [(270, 0.2, 0, 0), (270, 0.65, 30, -20), (240, 0.9, -25, 35), (200, 0.3, -8, 0)],
)
def test_the_marks_and_needle_are_found_on_a_known_dial(sweep, position, pitch, yaw):
    spec = _spec(sweep)
    img, kp, box = _photo(spec, DialStyle(), position, pitch=pitch, yaw=yaw)
    ref = refine_skeleton(img, box, _seed(kp), spec)
    assert ref.status == "refined", ref.detail
    r = np.linalg.norm(kp[0] - kp[3])
    err = np.linalg.norm(ref.skeleton_xy - kp, axis=1) / r
    assert err[3] < 0.03  # centre
    assert err[0] < 0.05 and err[2] < 0.05  # start, end
    tip_dir = circular_distance_deg(
        dial_angle_deg(ref.skeleton_xy[4:], ref.skeleton_xy[3])[0], dial_angle_deg(kp[4:], kp[3])[0]
    )
    assert tip_dir < 2.0
    reading = read_skeleton(Skeleton.from_xy(ref.skeleton_xy), spec, image=img, image_wh=(800, 600))
    assert reading.ok, reading.message
    assert reading.value == pytest.approx(position * 10, abs=0.1)  # 1 % of full scale


def test_random_styles_read_right_or_not_at_all():
    """Over styles the renderer varies (faces, ticks, needles, bezels), a dial the
    refinement accepts reads within 2 % of full scale.  The floor on how many it
    accepts (a third; 5 of these 12 when written) only catches a collapse."""
    refined = 0
    for seed in range(12):
        rng = np.random.default_rng([7, seed])
        style = random_style(rng, "train" if seed % 2 else "heldout")
        spec = _spec(float(rng.choice([180, 240, 270])))
        pos = float(rng.uniform(0.05, 0.95))
        img, kp, box = _photo(
            spec, style, pos, pitch=float(rng.uniform(-30, 30)), yaw=float(rng.uniform(-30, 30))
        )
        ref = refine_skeleton(img, box, _seed(kp), spec)
        if ref.status != "refined":
            continue
        refined += 1
        reading = read_skeleton(Skeleton.from_xy(ref.skeleton_xy), spec, image=img, image_wh=(800, 600))
        if reading.ok:
            assert reading.value == pytest.approx(pos * 10, abs=0.2), (seed, ref)
    assert refined >= 4


@pytest.mark.parametrize(
    ("sweep", "pitch", "yaw"),
    [
        (90, 8, 5),
        (90, 20, 10),
        (180, -20, 0),
    ],
)
def test_a_narrow_scale_under_strong_perspective_is_refused_or_right(sweep, pitch, yaw):
    """A big, close dial seen at an angle, whose ticks go only part of the way
    round: no second full ring fixes the perspective, the affine view is off by a
    degree or more, which a narrow scale feels most; the refinement must then
    refuse rather than guess."""
    spec = _spec(sweep)
    img, kp, box = _photo(spec, DialStyle(), 0.4, pitch=pitch, yaw=yaw)
    ref = refine_skeleton(img, box, _seed(kp), spec)
    if ref.status == "refined":
        reading = read_skeleton(Skeleton.from_xy(ref.skeleton_xy), spec, image=img, image_wh=(800, 600))
        assert not reading.ok or reading.value == pytest.approx(4.0, abs=0.1)
    else:
        assert ref.status == "no_scale_arc" and "span" in ref.detail


def test_what_cannot_be_found_says_why():
    spec = _spec(270)
    img, kp, box = _photo(spec, DialStyle(), 0.5)
    assert refine_skeleton(img, box, kp[3], GaugeSpec()).status == "no_layout"
    blank = np.full_like(img, 128)
    assert refine_skeleton(blank, box, kp[3], spec).status == "no_dial_edge"
    # The wrong registered sweep: a 270° dial read as a 120° one does not fit.
    wrong = refine_skeleton(img, box, kp[3], _spec(120))
    assert wrong.status in ("no_scale_arc", "refined")
    if wrong.status == "refined":  # only if it found the true 120° somewhere: never here
        pytest.fail(f"a 270° dial refined as 120°: {wrong}")
    tiny = np.array([box[0], box[1], box[0] + 15, box[1] + 15])
    assert refine_skeleton(img, tiny, kp[3], spec).status == "too_small"
    # Grayscale input works the same.
    gray = img.mean(axis=2).astype(np.uint8)
    assert refine_skeleton(gray, box, _seed(kp), spec).status == "refined"
    # A centre off the image, or not a number: said, not raised.
    assert refine_skeleton(img, box, np.array([-5000.0, -5000.0]), spec).status == "no_dial_edge"
    assert refine_skeleton(img, box, np.array([np.nan, 10.0]), spec).status == "no_dial_edge"
    assert refine_skeleton(img, np.full(4, np.inf), kp[3], spec).status == "no_dial_edge"


def test_the_refined_skeleton_maps_to_the_true_face():
    """The skeleton lies on the tick arc: mapped to the face it has tick radius ~1."""
    spec = _spec(270)
    face = render_face(layout=spec.layout, position=0.3, spec=spec, size_px=512, style=DialStyle())
    H = face_to_image_homography(face, image_wh=(800, 600), radius_px=150, focal_px=1400, pitch_deg=35)
    img, kp = place_face(face, H, np.full((600, 800, 3), 100, np.uint8))
    ys, xs = np.nonzero(warp_alpha(face, H) > 0.5)
    ref = refine_skeleton(img, np.array([xs.min(), ys.min(), xs.max(), ys.max()], float), _seed(kp), spec)
    assert ref.status == "refined"
    f = warp_points(np.linalg.inv(H), ref.skeleton_xy)
    c = face.keypoints[3]
    radii = np.linalg.norm(f[:3] - c, axis=1) / np.linalg.norm(face.keypoints[0] - c)
    assert np.all(np.abs(radii - 1) < 0.06)


def test_two_concentric_rings_give_the_projected_centre():
    """Pole and polar survive projection: from the images of two concentric circles
    under a strong perspective, the frame's centre is the projected centre (where the
    ellipses' own centres are several % of the radius off)."""
    import cv2

    from pipeline.dial.frames import perspective_frame, to_image

    face = render_face(layout=DialLayout.symmetric(270), position=0.5, size_px=512, style=DialStyle())
    H = face_to_image_homography(
        face, image_wh=(800, 600), radius_px=150, focal_px=900, pitch_deg=35, yaw_deg=-25
    )
    c_face = face.keypoints[3]
    rings = []
    for r in (100.0, 190.0):  # face pixels
        a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
        pts = warp_points(H, np.column_stack([c_face[0] + r * np.cos(a), c_face[1] + r * np.sin(a)]))
        rings.append(cv2.fitEllipseDirect(pts.astype(np.float32)))
    true_c = warp_points(H, c_face[None])[0]
    radius = 150.0  # the tick arc in the image, about
    assert np.linalg.norm(np.array(rings[1][0]) - true_c) > 0.02 * radius  # the naive centre is off
    G = perspective_frame(rings[0], rings[1])
    assert G is not None
    assert np.linalg.norm(to_image(G, [0.0], [0.0])[0] - true_c) < 0.002 * radius
    # And the frame is frontal: the inner ring maps to a circle of radius 1.
    a = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    inner = warp_points(H, np.column_stack([c_face[0] + 100 * np.cos(a), c_face[1] + 100 * np.sin(a)]))
    f = warp_points(np.linalg.inv(G), inner)
    assert np.allclose(np.linalg.norm(f, axis=1), 1.0, atol=2e-3)


def test_the_tick_marks_lines_meet_at_the_projected_centre():
    """Marks are radial on the face and lines stay lines: unwrapped about a ring's
    ellipse centre (several % of the radius off under this perspective), the marks'
    lines still meet at the projected centre."""
    import cv2

    from pipeline.dial.frames import affine_frame, to_gray, unwrap
    from pipeline.dial.marks import tick_centre
    from pipeline.refine import RefineParams

    face = render_face(layout=DialLayout.symmetric(270), position=0.3, size_px=512, style=DialStyle())
    H = face_to_image_homography(
        face, image_wh=(800, 600), radius_px=150, focal_px=900, pitch_deg=35, yaw_deg=-25
    )
    img, kp = place_face(face, H, np.full((600, 800, 3), 90, np.uint8))
    c_face = face.keypoints[3]
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    rim = warp_points(H, np.column_stack([c_face[0] + 190 * np.cos(a), c_face[1] + 190 * np.sin(a)]))
    ring = cv2.fitEllipseDirect(rim.astype(np.float32))
    assert np.linalg.norm(np.array(ring[0]) - kp[3]) > 0.03 * 150  # the ring's centre is off
    gray = cv2.GaussianBlur(to_gray(img), (0, 0), 0.8)
    found = tick_centre(unwrap(gray, affine_frame(ring), 0.5 * max(ring[1]), RefineParams()), RefineParams())
    assert found is not None
    centre, n_lines, ends = found
    assert n_lines >= 20
    assert np.linalg.norm(centre - kp[3]) < 0.005 * 150
    # The marks' outer ends lie on the tick arc (face radius 1).
    f = warp_points(np.linalg.inv(H), ends)
    assert len(ends) >= 20
    assert np.allclose(np.linalg.norm(f - c_face, axis=1) / face.radius_px, 1.0, atol=0.02)


def _energy(mark_deg, width_deg=0.6):
    """An angular energy profile (0.5° steps) with a peak at each mark angle."""
    angles = np.arange(720) * 0.5
    e = np.full(720, 0.5)
    for m in mark_deg:
        d = np.abs(((angles - m) + 180.0) % 360.0 - 180.0)
        e += 20.0 * np.exp(-0.5 * (d / width_deg) ** 2)
    return angles, e


def test_the_end_marks_are_the_outermost_pair_that_spans_the_sweep():
    from pipeline.dial.face import end_pair
    from pipeline.dial.frames import circ_smooth
    from pipeline.refine import RefineParams

    p = RefineParams()
    angles, e = _energy(np.arange(0, 271, 13.5) + 100.3)  # 21 marks over 270°, from 100.3°
    (a0, a1), contrast = end_pair(e, circ_smooth(e, 4), angles, 270.0, p)
    assert a0 == pytest.approx(100.3, abs=0.1) and a1 == pytest.approx(370.3, abs=0.1)
    assert contrast > p.min_arc_contrast
    # Registered as 240°: no outermost pair spans it.
    assert isinstance(end_pair(e, circ_smooth(e, 4), angles, 240.0, p), str)


def test_a_weak_peak_beside_an_end_mark_is_not_a_mark_beyond_it():
    """A filter's ringing or a numeral's stroke a few degrees beyond a strong end
    mark does not make it an inner mark; a mark as strong as the end does."""
    from pipeline.dial.face import end_pair
    from pipeline.dial.frames import circ_smooth
    from pipeline.refine import RefineParams

    p = RefineParams()
    marks = np.arange(0, 271, 13.5) + 100.3
    angles, e = _energy(marks)
    for ring in (marks[0] - 5.5, marks[-1] + 5.5):
        d = np.abs(((angles - ring) + 180.0) % 360.0 - 180.0)
        e = e + 3.0 * np.exp(-0.5 * (d / 0.6) ** 2)  # 15 % of a mark
    (a0, a1), _ = end_pair(e, circ_smooth(e, 4), angles, 270.0, p)
    assert a0 == pytest.approx(100.3, abs=0.1) and a1 == pytest.approx(370.3, abs=0.1)
    # A mark as strong 5.5° beyond the end (too far to span the sweep itself):
    # the pair is not the outermost one.
    angles, e = _energy(np.append(marks, marks[-1] + 5.5))
    assert isinstance(end_pair(e, circ_smooth(e, 4), angles, 270.0, p), str)


def test_the_end_marks_belong_to_the_scales_arc():
    """The pair's arc reaches past the centres of its end marks: without that, half
    of each end mark counts as the gap, and a wide start mark makes a box a mark's
    width off stand out more than the true pair (refused as not where the scale
    stands out)."""
    from dataclasses import replace

    from pipeline.dial.face import end_pair
    from pipeline.dial.frames import circ_smooth
    from pipeline.refine import RefineParams

    marks = np.arange(0, 301, 30.0) + 30.0  # 11 marks over 300°
    angles, e = _energy(marks)
    d = np.abs(((angles - marks[0]) + 180.0) % 360.0 - 180.0)
    e = e + 20.0 * np.exp(-0.5 * (d / 1.5) ** 2)  # a wide start mark
    p = RefineParams()
    (a0, a1), _ = end_pair(e, circ_smooth(e, 4), angles, 300.0, p)
    assert a0 == pytest.approx(30.0, abs=0.2) and a1 == pytest.approx(330.0, abs=0.2)
    found = end_pair(e, circ_smooth(e, 4), angles, 300.0, replace(p, end_pad_deg=0.0))
    assert isinstance(found, str) and "stands out" in found


def test_a_needle_just_beyond_an_end_may_hide_the_true_end():
    """The needle is masked out of the marks' energy, so a mark under it cannot be
    seen: a pair with the needle just beyond one of its ends is not known to be
    the outermost one."""
    from pipeline.dial.face import end_pair
    from pipeline.dial.frames import circ_smooth
    from pipeline.refine import RefineParams

    p = RefineParams()
    angles, e = _energy(np.arange(0, 271, 13.5) + 100.3)
    assert not isinstance(end_pair(e, circ_smooth(e, 4), angles, 270.0, p, needle_deg=200.0), str)
    for needle in (100.3 - 13.5, 10.3 + 13.5):  # one mark spacing beyond the start, the end
        assert isinstance(end_pair(e, circ_smooth(e, 4), angles, 270.0, p, needle_deg=needle), str)


def test_the_tick_band_is_inside_the_ring():
    """The marks are printed on the face: the busy scene or a bezel beyond the ring
    found, with more fine structure than the marks, is not the tick band."""
    from dataclasses import replace

    from pipeline.dial.marks import tick_band
    from pipeline.refine import RefineParams

    p = RefineParams()
    rho = np.linspace(0.2, 1.25, 60)
    hp = np.full((720, 60), 0.2, np.float32)
    marks = (np.arange(720) % 27) < 2  # a mark every 13.5°
    hp[np.ix_(marks, (rho > 0.72) & (rho < 0.82))] += 12.0
    outside = rho > 1.05
    hp[:, outside] += 25.0 * np.random.default_rng(0).random((720, int(outside.sum())), dtype=np.float32)
    band, outer = tick_band(hp, rho, p)
    assert 0.72 < rho[outer] < 0.85
    assert 0.72 < rho[(band.start + band.stop) // 2] < 0.82
    # Were the band allowed anywhere, the scene would be taken for it.
    _, anywhere = tick_band(hp, rho, replace(p, max_band_rho=2.0, max_arc_rho=2.0))
    assert rho[anywhere] > 1.05


def test_a_dial_whose_marks_are_a_few_pixels_apart_is_too_small():
    """Its box is big enough to look at, its tick arc (18 px) under the floor; at
    30 px the same dial is read."""
    spec = _spec(270)
    img, kp, box = _photo(spec, DialStyle(), 0.4, radius_px=18)
    ref = refine_skeleton(img, box, _seed(kp), spec)
    assert ref.status == "too_small" and "tick arc" in ref.detail, (ref.status, ref.detail)
    img, kp, box = _photo(spec, DialStyle(), 0.4, radius_px=30)
    assert refine_skeleton(img, box, _seed(kp), spec).status == "refined"


def test_a_needle_at_rest_on_an_end_mark_reads_that_end():
    """A gauge at zero has its needle on the start mark (and at full scale on the
    end mark), hiding it: the commonest reading of an idle line, read all the same."""
    for position, pitch, yaw in ((0.0, 0, 0), (1.0, 25, -15), (0.0, -20, 30)):
        spec = _spec(240)
        img, kp, box = _photo(spec, DialStyle(), position, pitch=pitch, yaw=yaw)
        ref = refine_skeleton(img, box, _seed(kp), spec)
        assert ref.status == "refined", ref.detail
        r = np.linalg.norm(kp[0] - kp[3])
        assert np.all(np.linalg.norm(ref.skeleton_xy[[0, 2]] - kp[[0, 2]], axis=1) < 0.05 * r)
        reading = read_skeleton(Skeleton.from_xy(ref.skeleton_xy), spec, image=img, image_wh=(800, 600))
        assert reading.ok, reading.message
        assert reading.value == pytest.approx(position * 10, abs=0.1)


def test_two_arcs_that_stand_out_alike_are_refused():
    """Marks at 0-90° and 180-270° only, registered as a 270° sweep: from 0° or from
    180° the arc holds the same marks, so which is the scale cannot be told."""
    from pipeline.dial.face import end_pair
    from pipeline.dial.frames import circ_smooth
    from pipeline.refine import RefineParams

    marks = np.concatenate([np.arange(0, 91, 10.0), np.arange(180, 271, 10.0)])
    angles, e = _energy(marks)
    found = end_pair(e, circ_smooth(e, 4), angles, 270.0, RefineParams())
    assert isinstance(found, str) and "two arcs" in found


def test_one_ring_and_its_projected_centre_give_the_frontal_view():
    """The centre's polar w.r.t. a ring's conic is the vanishing line: with the
    ring's ellipse and the true projected centre, the frame is frontal (every
    circle about the centre maps to a circle) under a strong perspective."""
    import cv2

    from pipeline.dial.frames import conic_of, frame_from_centre, to_image

    face = render_face(layout=DialLayout.symmetric(270), position=0.5, size_px=512, style=DialStyle())
    H = face_to_image_homography(
        face, image_wh=(800, 600), radius_px=150, focal_px=700, pitch_deg=40, yaw_deg=30
    )
    c_face = face.keypoints[3]
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    ring = cv2.fitEllipseDirect(
        warp_points(H, np.column_stack([c_face[0] + 190 * np.cos(a), c_face[1] + 190 * np.sin(a)])).astype(
            np.float32
        )
    )
    true_c = warp_points(H, c_face[None])[0]
    G = frame_from_centre(conic_of(ring), true_c)
    assert G is not None
    assert np.linalg.norm(to_image(G, [0.0], [0.0])[0] - true_c) < 1e-6 * 150
    inner = warp_points(H, np.column_stack([c_face[0] + 90 * np.cos(a), c_face[1] + 90 * np.sin(a)]))
    f = warp_points(np.linalg.inv(G), inner)
    r = np.linalg.norm(f, axis=1)
    assert np.allclose(r, 90 / 190, atol=2e-3)


def test_the_needle_alone_is_found_without_a_registered_scale():
    """find_needle (the refinement's view, needle and pivot, no scale) on a dial of
    known geometry: the needle's direction within 1°, the pivot within 3 % of the
    radius; and a blank image says why it found nothing."""
    from pipeline.refine import find_needle

    spec = _spec(270)
    img, kp, box = _photo(spec, DialStyle(), 0.3, pitch=20, yaw=-10)
    nf = find_needle(img, box, _seed(kp))
    assert nf.status == "refined", nf.detail
    r = np.linalg.norm(kp[0] - kp[3])
    u, v = nf.tip_xy - nf.centre_xy, kp[4] - kp[3]
    angle = np.degrees(np.arccos(u @ v / np.linalg.norm(u) / np.linalg.norm(v)))
    assert angle < 1.0
    assert np.linalg.norm(nf.centre_xy - kp[3]) < 0.03 * r
    blank = find_needle(np.full_like(img, 128), box, kp[3])
    assert blank.status == "no_dial_edge" and blank.centre_xy is None


def test_a_180_degree_dial_is_read_with_the_refinements_view():
    """Start, centre and end of a 180° scale lie on a line, which leaves the
    perspective across it open; the refinement's view of the dial fixes it (a
    close, oblique view: without it about 2 % of full scale off)."""
    from pipeline.detector import Detection
    from pipeline.inference import read_detection
    from pipeline.reader import DEFAULT_PARAMS

    spec = _spec(180)
    for position in (0.15, 0.6):
        img, kp, box = _photo(spec, DialStyle(), position, pitch=45, yaw=10)
        ref = refine_skeleton(img, box, _seed(kp), spec)
        assert ref.status == "refined" and ref.view is not None
        # The view maps the found tick arc to the unit circle about the origin.
        f = warp_points(ref.view, ref.skeleton_xy[:4])
        assert np.allclose(np.linalg.norm(f[:3], axis=1), 1.0, atol=0.03) and np.linalg.norm(f[3]) < 0.03
        det = Detection(box, 0.9, 0, "gauge", np.vstack([kp[:3], _seed(kp), kp[4]]), np.ones(5))
        reading = read_detection(img, det, spec, "auto", DEFAULT_PARAMS, True, None)
        assert reading.ok, reading.message
        assert "collinear_layout_view" in reading.flags
        assert reading.value == pytest.approx(10 * position, abs=0.06)


def test_a_labelled_180_degree_dial_reads_with_the_view_found_in_its_image():
    """Labelled keypoints of a 180° dial (the labeler, review) leave the perspective
    across the start-end line open; with the image and the dial refinement's view
    finder the reader finds the dial's view about them."""
    spec = _spec(180)
    for position in (0.2, 0.7):
        img, kp, _ = _photo(spec, DialStyle(), position, pitch=45, yaw=10)
        assert read_skeleton(Skeleton.from_xy(kp), spec, image_wh=(800, 600)).reason == "degenerate_layout"
        assert not read_skeleton(Skeleton.from_xy(kp), spec, image=img, image_wh=(800, 600)).ok
        sk = Skeleton.from_xy(kp)
        reading = read_skeleton(sk, spec, image=img, image_wh=(800, 600), find_view=dial_view)
        assert reading.ok, reading.message
        assert "collinear_layout_view" in reading.flags
        assert reading.value == pytest.approx(10 * position, abs=0.06)


def _capped_dial(cap_frac: float):
    """A 270° dial with a cap of ``cap_frac`` of its radius, seen at 30° / 20°
    (radius 150 px): its keypoints, the ellipse of its tick arc (whose centre the
    perspective moves off the pivot), and the blurred grey image the refinement
    looks at."""
    import cv2

    from pipeline.dial.frames import to_gray

    face = render_face(
        layout=DialLayout.symmetric(270), position=0.3, size_px=512, style=DialStyle(cap_frac=cap_frac)
    )
    H = face_to_image_homography(
        face, image_wh=(800, 600), radius_px=150, focal_px=1400, pitch_deg=30, yaw_deg=20
    )
    img, kp = place_face(face, H, np.full((600, 800, 3), 90, np.uint8))
    c_face, r = face.keypoints[3], face.radius_px
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    rim = warp_points(H, np.column_stack([c_face[0] + r * np.cos(a), c_face[1] + r * np.sin(a)]))
    ring = cv2.fitEllipseDirect(rim.astype(np.float32))
    return kp, ring, cv2.GaussianBlur(to_gray(img), (0, 0), 0.8)


def test_the_hub_gives_the_projected_centre():
    """A small disc about the pivot: its ellipse's centre is the image of the
    dial's centre to within its size squared, where a ring's is several % off."""
    import cv2

    from pipeline.dial.frames import affine_frame
    from pipeline.dial.hub import hub_centre
    from pipeline.refine import RefineParams

    kp, ring, gray = _capped_dial(0.08)
    assert np.linalg.norm(np.array(ring[0]) - kp[3]) > 0.04 * 150  # its centre is off
    hub = hub_centre(gray, affine_frame(ring), RefineParams(), [np.zeros(2)])
    assert hub is not None
    assert np.linalg.norm(hub - kp[3]) < 0.005 * 150
    # No hub (a blank face about the centre): none found.
    blank = gray.copy()
    cv2.circle(blank, tuple(int(v) for v in kp[3]), 90, float(np.median(gray)), -1)
    assert hub_centre(blank, affine_frame(ring), RefineParams(), [np.zeros(2)]) is None


def test_a_small_hub_off_the_rings_centre_is_found_about_the_models():
    """A cap smaller than the perspective's offset of the ring's centre: rays about
    the ring's centre do not see it round; about a centre a few pixels off the
    pivot's (the model's keypoint) they do, and its centre is the pivot's."""

    from pipeline.dial.frames import affine_frame
    from pipeline.dial.hub import hub_centre
    from pipeline.refine import RefineParams

    kp, ring, gray = _capped_dial(0.05)
    assert np.linalg.norm(np.array(ring[0]) - kp[3]) > 0.04 * 150  # near the cap's radius, 0.05 * 150
    G = affine_frame(ring)
    assert hub_centre(gray, G, RefineParams(), [np.zeros(2)]) is None
    q = np.linalg.solve(G, [kp[3][0] + 3.0, kp[3][1] - 2.0, 1.0])
    hub = hub_centre(gray, G, RefineParams(), [np.zeros(2), q[:2] / q[2]])
    assert hub is not None
    assert np.linalg.norm(hub - kp[3]) < 0.5


def test_the_likeliest_disc_near_the_models_centre_is_the_cap():
    """The edges' votes along their gradients meet at the cap's centre, from a
    centre 8 % of the radius off it (a model's keypoint far out), past the needle
    crossing it; rays about that place then find the cap."""

    from pipeline.dial.frames import affine_frame
    from pipeline.dial.hub import hub_centre, hub_vote
    from pipeline.refine import RefineParams

    kp, ring, gray = _capped_dial(0.05)
    G = affine_frame(ring)
    q = np.linalg.solve(G, [kp[3][0], kp[3][1], 1.0])
    pivot = q[:2] / q[2]
    far = pivot + np.array([0.06, -0.05])  # off by more than the cap's radius
    assert hub_centre(gray, G, RefineParams(), [far]) is None
    vote = hub_vote(gray, G, 0.5 * max(ring[1]), far, 0.15)
    assert np.linalg.norm(vote - pivot) < 0.02
    hub = hub_centre(gray, G, RefineParams(), [vote])
    assert hub is not None
    assert np.linalg.norm(hub - kp[3]) < 0.5


def test_the_fine_structure_is_the_distance_from_the_rings_running_median():
    """The sorting network gives exactly the median the definition names."""
    from pipeline.dial.frames import fine_structure

    rng = np.random.default_rng(3)
    P = (rng.random((720, 40)) * 255).astype(np.float32)
    P[:, 5] = 7.0  # ties
    k, stride = 17, 2
    wrapped = np.concatenate([P[-(k // 2) :], P, P[: k // 2]])
    coarse = np.array([np.median(wrapped[i : i + k : 2], axis=0) for i in range(0, len(P), stride)])
    face = np.empty_like(P)
    face[0::2] = coarse
    face[1::2] = 0.5 * (coarse + np.roll(coarse, -1, axis=0))  # halfway between its neighbours
    assert np.allclose(fine_structure(P, k, stride), np.abs(P - face), atol=1e-3)


def test_the_ransac_ellipse_passes_through_its_five_points():
    from pipeline.dial.frames import ellipse_radius
    from pipeline.dial.rings import ellipses_through

    rng = np.random.default_rng(4)
    samples, truth = [], []
    for _ in range(50):
        c, t = rng.uniform(50, 300, 2), rng.uniform(0, np.pi)
        a, b = rng.uniform(20, 100), rng.uniform(10, 100)
        phi = rng.uniform(0, 2 * np.pi, 5)
        u, v = a * np.cos(phi), b * np.sin(phi)
        samples.append(c + np.stack([u * np.cos(t) - v * np.sin(t), u * np.sin(t) + v * np.cos(t)], 1))
        truth.append((c, sorted((2 * a, 2 * b))))
    hyperbola = np.array([[1.0, 1.0], [2.0, 0.5], [4.0, 0.25], [-1.0, -1.0], [-2.0, -0.5]]) * 50 + 200
    ells = ellipses_through(np.array([*samples, hyperbola]))
    assert len(ells) == 50  # the hyperbola's five points have no ellipse through them
    for ell, pts, (c, axes) in zip(ells, samples, truth, strict=True):
        assert np.allclose(ellipse_radius(pts, ell), 1.0, atol=1e-6)
        assert np.allclose(ell[0], c, atol=1e-6) and np.allclose(sorted(ell[1]), axes, rtol=1e-6)


def test_a_line_a_grey_level_or_two_out_is_not_a_needle():
    """The needle's contrast is relative to the spread of its profile, which is
    nothing on a blank face: a speck must still stand out in grey levels."""
    from pipeline.dial.face import find_needle_in_band
    from pipeline.refine import RefineParams

    angles = np.arange(720) * 0.5
    line = np.zeros(720)
    line[100] = 2.0
    needle, fail = find_needle_in_band(line, angles, RefineParams())
    assert needle is None and fail is not None and fail.status == "no_needle"
    line[100] = 40.0
    needle, fail = find_needle_in_band(line, angles, RefineParams())
    assert fail is None and needle is not None and needle[0] == pytest.approx(50.0)


def _dotted_dial(spec: GaugeSpec):
    """Dots round a 270° scale with no cap (nothing about the pivot to find, no
    straight marks whose lines meet), seen closely at 40° / 30° (radius 150 px):
    its keypoints, the ellipse of the face's rim (whose centre the perspective
    moves off the pivot), and the blurred grey image the refinement looks at."""
    import cv2

    from pipeline.dial.frames import to_gray

    style = DialStyle(tick_style="dot", cap_frac=0.0, numbers=False, arc_line=False)
    face = render_face(layout=spec.layout, position=0.3, spec=spec, size_px=512, style=style)
    H = face_to_image_homography(
        face, image_wh=(800, 600), radius_px=150, focal_px=700, pitch_deg=40, yaw_deg=30
    )
    img, kp = place_face(face, H, np.full((600, 800, 3), 90, np.uint8))
    c_face, r = face.keypoints[3], 1.15 * face.radius_px
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    rim = warp_points(H, np.column_stack([c_face[0] + r * np.cos(a), c_face[1] + r * np.sin(a)]))
    return kp, cv2.fitEllipseDirect(rim.astype(np.float32)), cv2.GaussianBlur(to_gray(img), (0, 0), 0.8)


def test_evenly_spaced_marks_give_the_projected_centre():
    """A view whose centre is off spreads a linear scale's marks on one side and
    crowds them on the other: the view that spaces them evenly is centred on the
    pivot, where the ring's own centre is several % of the radius off."""
    from pipeline.dial.frames import affine_frame, to_image, unwrap
    from pipeline.dial.marks import regular_view
    from pipeline.refine import RefineParams

    kp, ring, gray = _dotted_dial(_spec(270))
    ring_r = 0.5 * max(ring[1])
    assert np.linalg.norm(np.array(ring[0]) - kp[3]) > 0.05 * 150
    G = regular_view(unwrap(gray, affine_frame(ring), ring_r, RefineParams()), RefineParams())
    assert G is not None
    assert np.linalg.norm(to_image(G, [0.0], [0.0])[0] - kp[3]) < 0.01 * 150


def test_marks_that_are_not_evenly_spaced_leave_the_view_alone():
    """A non-linear scale (marks crowded towards its start): no view spaces them
    evenly, and none is taken from them."""
    from pipeline.dial.frames import affine_frame, unwrap
    from pipeline.dial.marks import regular_view
    from pipeline.refine import RefineParams
    from pipeline.schema import Tick

    ticks = tuple(Tick(position=(k / 10) ** 0.5, value=k) for k in range(11))
    spec = _spec(270).model_copy(update={"ticks": ticks, "min_value": 0, "max_value": 10})
    _, ring, gray = _dotted_dial(spec)
    G = regular_view(unwrap(gray, affine_frame(ring), 0.5 * max(ring[1]), RefineParams()), RefineParams())
    assert G is None
