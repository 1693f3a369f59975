import cv2
import numpy as np
import pytest

from datasets.synthetic import DialStyle, face_to_image_homography, place_face, render_face
from pipeline.geometry import dial_point
from pipeline.needle import refine_needle_angle
from pipeline.reader import read_skeleton
from pipeline.rectify import FRAME_CENTER_PX, homography_layout, warp_to_frame
from pipeline.schema import DialLayout, GaugeSpec, Reason, Skeleton

LAYOUT = DialLayout.symmetric(270)
SPEC = GaugeSpec(min_value=0, max_value=100, layout=LAYOUT)


def _scene(position, *, pitch=35.0, yaw=20.0, style=None, size=(800, 600)):
    face = render_face(layout=LAYOUT, position=position, spec=SPEC, size_px=512, style=style)
    H = face_to_image_homography(
        face, image_wh=size, radius_px=180, focal_px=900, pitch_deg=pitch, yaw_deg=yaw
    )
    img, kpts = place_face(face, H, np.full((size[1], size[0], 3), 100, np.uint8))
    return img, kpts


@pytest.mark.parametrize("position", [0.03, 0.37, 0.5, 0.81])
def test_refinement_corrects_a_noisy_tip(position):
    img, kpts = _scene(position)
    noisy = kpts.copy()
    # The tip keypoint 3 px off sideways: about 1° at this radius.
    d = noisy[4] - noisy[3]
    noisy[4] += np.array([-d[1], d[0]]) / np.linalg.norm(d) * 3.0
    plain = read_skeleton(Skeleton.from_xy(noisy), SPEC, method="layout")
    refined = read_skeleton(Skeleton.from_xy(noisy), SPEC, method="layout", image=img)
    assert refined.needle_source == "refined", refined.flags
    err_plain = abs(plain.normalized - position)
    err_refined = abs(refined.normalized - position)
    assert err_refined < 0.002  # 0.2 % of full scale
    assert err_refined < err_plain / 2


def test_refinement_falls_back_on_blank_frame():
    frame = np.full((512, 512, 3), 128, np.uint8)
    tip = dial_point(30, 150, FRAME_CENTER_PX)[0]
    res = refine_needle_angle(frame, center_px=FRAME_CENTER_PX, tip_px=tip)
    assert res.status == "low_contrast" and res.angle_deg is None


def test_refinement_reports_two_needles_as_ambiguous():
    frame = np.full((512, 512, 3), 230, np.uint8)
    c = FRAME_CENTER_PX
    for a in (28.0, 33.0):
        p = dial_point(a, 170, c)[0]
        cv2.line(frame, (256, 256), (int(round(p[0])), int(round(p[1]))), (20, 20, 20), 3, cv2.LINE_AA)
    res = refine_needle_angle(frame, center_px=c, tip_px=dial_point(30.5, 170, c)[0])
    assert res.status == "ambiguous"


def test_refinement_ignores_counterweight_tail():
    style = DialStyle(tail_frac=0.6, needle_width_frac=0.05)
    img, kpts = _scene(0.6, style=style)
    rect = homography_layout(kpts, LAYOUT)
    frame = warp_to_frame(img, rect.H)
    from pipeline.geometry import warp_points

    fk = warp_points(rect.H, kpts)
    res = refine_needle_angle(frame, center_px=fk[3], tip_px=fk[4])
    true = -135 + 270 * 0.6
    assert res.status == "refined"
    assert abs((res.angle_deg - true + 180) % 360 - 180) < 0.2


def test_a_tip_on_the_counterweight_is_caught():
    style = DialStyle(tail_frac=0.4, tail_disc=True, needle_width_frac=0.04)
    img, kpts = _scene(0.35, style=style, pitch=20, yaw=10)
    swapped = kpts.copy()
    # The model put the tip on the counterweight's end, 0.4 R behind the centre.
    swapped[4] = kpts[3] + (kpts[3] - kpts[4]) * (0.4 / 0.9)
    r = read_skeleton(Skeleton.from_xy(swapped), SPEC, method="layout", image=img)
    assert r.reason == Reason.TIP_ON_TAIL, (r.reason, r.flags)
    good = read_skeleton(Skeleton.from_xy(kpts), SPEC, method="layout", image=img)
    assert good.ok and good.needle_source == "refined"


def test_no_needle_in_the_image_means_no_number():
    img, kpts = _scene(0.5)
    blank = np.full_like(img, 128)
    r = read_skeleton(Skeleton.from_xy(kpts), SPEC, method="layout", image=blank)
    assert r.reason == Reason.NEEDLE_NOT_CONFIRMED and "low contrast" in r.message
    from pipeline.reader import ValidityParams

    lenient = read_skeleton(
        Skeleton.from_xy(kpts),
        SPEC,
        method="layout",
        image=blank,
        params=ValidityParams(require_needle_confirmation=False),
    )
    assert lenient.ok and lenient.needle_source == "keypoint"
    assert read_skeleton(Skeleton.from_xy(kpts), SPEC, method="layout").ok  # no image: keypoints only
