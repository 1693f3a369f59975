import numpy as np
import pytest

from datasets.synthetic import add_marker_beside, face_to_image_homography, place_face, render_face
from pipeline.aruco import (
    Marker,
    detect_markers,
    get_dictionary,
    marker_homography,
    marker_pose,
    nearest_marker,
    read_with_marker,
    rpy_from_rotation,
)
from pipeline.camera import rotation_matrix
from pipeline.reader import read_skeleton
from pipeline.schema import DialLayout, GaugeSpec, Reason, Skeleton

LAYOUT = DialLayout.symmetric(270)
SPEC = GaugeSpec(min_value=0, max_value=10, layout=LAYOUT)
WH = (1000, 700)


def _scene(position, *, pitch, yaw, roll=0.0, marker=True):
    face = render_face(layout=LAYOUT, position=position, spec=SPEC, size_px=400)
    if marker:
        face = add_marker_beside(face, marker_id=23, side_frac=0.45)
    H = face_to_image_homography(
        face,
        image_wh=WH,
        radius_px=130,
        focal_px=1000,
        pitch_deg=pitch,
        yaw_deg=yaw,
        roll_deg=roll,
        offset_px=(-120, 0),
    )
    img, kpts = place_face(face, H, np.full((WH[1], WH[0], 3), 60, np.uint8))
    return img, kpts, face, H


def test_detects_marker_and_corners():
    img, _, face, H = _scene(0.5, pitch=30, yaw=25)
    markers = detect_markers(img)
    assert [m.id for m in markers] == [23]
    from pipeline.geometry import warp_points

    expected = warp_points(H, face.marker_corners)
    assert np.abs(markers[0].corners_array() - expected).max() < 1.0


@pytest.mark.parametrize("pitch, yaw", [(0, 0), (35, 0), (20, 40), (-45, 25)])
def test_marker_reading_agrees_with_keypoints(pitch, yaw):
    img, kpts, _, _ = _scene(0.42, pitch=pitch, yaw=yaw, roll=10)
    sk = Skeleton.from_xy(kpts)
    kp = read_skeleton(sk, SPEC, image_wh=WH, image=img)
    res = read_with_marker(img, sk, SPEC, keypoint_reading=kp)
    assert res.marker is not None and res.marker.id == 23
    assert res.reading.ok, res.reading.message
    assert res.reading.normalized == pytest.approx(0.42, abs=0.01)
    assert res.normalized_difference is not None and res.normalized_difference < 0.01
    assert res.to_json()["marker_id"] == 23


def test_pose_from_marker_matches_camera():
    img, _, _, _ = _scene(0.5, pitch=30, yaw=-20, roll=15)
    marker = detect_markers(img)[0]
    K = np.array([[1000.0, 0, WH[0] / 2], [0, 1000.0, WH[1] / 2], [0, 0, 1]])
    R, _ = marker_pose(marker, side_mm=30, K=K)
    true = rotation_matrix(roll_deg=15, pitch_deg=30, yaw_deg=-20)
    angle = np.degrees(np.arccos(np.clip((np.trace(R.T @ true) - 1) / 2, -1, 1)))
    assert angle < 3.0
    assert rpy_from_rotation(true) == pytest.approx((15, 30, -20))


def test_no_marker_gives_reason():
    img, kpts, _, _ = _scene(0.5, pitch=10, yaw=0, marker=False)
    res = read_with_marker(img, Skeleton.from_xy(kpts), SPEC)
    assert res.marker is None and res.reading.reason == Reason.NO_MARKER


def test_nearest_marker_and_homography():
    a = Marker(id=1, corners=((0, 0), (10, 0), (10, 10), (0, 10)))
    b = Marker(id=2, corners=((100, 0), (110, 0), (110, 10), (100, 10)))
    assert nearest_marker([a, b], np.array([90.0, 5.0])).id == 2
    assert nearest_marker([], np.zeros(2)) is None
    H = marker_homography(a, side_px=10)
    assert np.allclose(H / H[2, 2], np.eye(3), atol=1e-9)


def test_unknown_dictionary():
    with pytest.raises(ValueError, match="unknown ArUco dictionary"):
        get_dictionary("DICT_NOPE")
