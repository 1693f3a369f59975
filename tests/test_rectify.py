import cv2
import numpy as np
import pytest
from conftest import face_skeleton, view_homography

from datasets.synthetic import face_to_image_homography, place_face, render_face
from pipeline.geometry import warp_points
from pipeline.rectify import (
    FRAME_CENTER_PX,
    FRAME_RADIUS_PX,
    FRAME_SIZE_PX,
    homography_layout,
    homography_virtual_points,
    paper_vp_angles,
    unwarp_from_frame,
    virtual_points,
    vp_aspect_ratio,
    vp_stretch,
    warp_to_frame,
)
from pipeline.schema import DialLayout, Direction, GaugeSpec


def test_virtual_points_are_point_reflections():
    s, e, c = np.array([0.0, 10.0]), np.array([10.0, 10.0]), np.array([5.0, 5.0])
    assert virtual_points(s, e, c).tolist() == [[10.0, 0.0], [0.0, 0.0]]


def test_paper_square_and_sweep_rectangle():
    lay = DialLayout.symmetric(270)
    xy = face_skeleton(lay, 0.5) * 100 + 300
    assert vp_aspect_ratio(xy[0], xy[2], xy[3]) == pytest.approx(1.0)
    lay240 = DialLayout.symmetric(240)
    xy240 = face_skeleton(lay240, 0.5) * 100 + 300
    assert vp_aspect_ratio(xy240[0], xy240[2], xy240[3]) == pytest.approx(np.tan(np.radians(60)))
    s, e = paper_vp_angles(Direction.CLOCKWISE)
    assert vp_stretch(xy240[0], xy240[2], xy240[3], start_deg=s, end_deg=e) > 1.5
    assert vp_stretch(xy240[0], xy240[2], xy240[3], start_deg=-120, end_deg=120) == pytest.approx(1.0)
    rect = homography_virtual_points(xy240[0], xy240[2], xy240[3], start_deg=-120, end_deg=120)
    frame = warp_points(rect.H, xy240)
    assert np.allclose(np.linalg.norm(frame[:3] - FRAME_CENTER_PX, axis=1), FRAME_RADIUS_PX)


def test_layout_homography_maps_marks_exactly():
    lay = DialLayout(start_deg=-140, mid_deg=10, end_deg=125)
    H = view_homography(pitch=40, yaw=-25, roll=30, focal=700)
    xy = warp_points(H, face_skeleton(lay, 0.3))
    rect = homography_layout(xy, lay)
    assert rect.orientation_preserved
    frame = warp_points(rect.H, xy)
    from pipeline.geometry import dial_angle_deg

    ang = dial_angle_deg(frame[:3], FRAME_CENTER_PX)
    assert np.allclose((ang - np.array([-140, 10, 125]) + 180) % 360 - 180, 0, atol=1e-9)


def test_warp_to_frame_and_back_round_trip():
    lay = DialLayout.symmetric(270)
    spec = GaugeSpec(min_value=0, max_value=10, layout=lay)
    face = render_face(layout=lay, position=0.4, spec=spec, size_px=400)
    H_face = face_to_image_homography(
        face, image_wh=(640, 480), radius_px=150, focal_px=800, pitch_deg=35, yaw_deg=20
    )
    img, kpts = place_face(face, H_face, np.full((480, 640, 3), 80, np.uint8))
    rect = homography_layout(kpts, lay)
    frame = warp_to_frame(img, rect.H)
    assert frame.shape == (FRAME_SIZE_PX, FRAME_SIZE_PX, 3)
    # The frontal frame is the face up to a similarity: compare with the face resampled.
    S = rect.H @ H_face
    face_in_frame = cv2.warpPerspective(face.image, S, (FRAME_SIZE_PX, FRAME_SIZE_PX))
    mask = np.zeros((FRAME_SIZE_PX, FRAME_SIZE_PX), np.uint8)
    cv2.circle(mask, (256, 256), 180, 255, -1)
    diff = np.abs(frame.astype(int) - face_in_frame.astype(int))[mask > 0]
    assert np.median(diff) < 3
    back = unwarp_from_frame(frame, rect.H, (640, 480))
    m2 = cv2.warpPerspective(mask, np.linalg.inv(rect.H), (640, 480)) > 0
    m2 = cv2.erode(m2.astype(np.uint8), np.ones((5, 5))) > 0
    assert np.median(np.abs(back.astype(int) - img.astype(int))[m2]) < 4
