"""ArUco reference (the paper's control condition), with OpenCV's aruco module.

A printed marker on the same plane as the dial (beside it on the panel) gives an
independent homography: its four corners go to a frontal square, the same
keypoints are mapped through it and read.  The normalized difference between the
keypoint-rectified and the marker-rectified reading is the disagreement the
review queue flags (the paper uses 0.02).

The marker's pose (roll, pitch, yaw) comes from ``solvePnP`` with the given
camera intrinsics, or :func:`pipeline.camera.default_intrinsics` when there is no
calibration.  Angles follow :func:`pipeline.camera.rotation_matrix`:
R = Rz(roll) Ry(yaw) Rx(pitch), marker face X right, Y down.
"""

from __future__ import annotations

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict

from .camera import default_intrinsics
from .config import ARUCO_DICTIONARY, MARKER_SIDE_MM
from .geometry import find_homography_dlt
from .reader import DEFAULT_PARAMS, ValidityParams, read_skeleton
from .schema import GaugeSpec, Method, Reading, Reason, Skeleton, unavailable

MARKER_FRAME_SIDE_PX = 100.0


class Marker(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    id: int
    corners: tuple[tuple[float, float], ...]
    """Four corners in pixels: top-left, top-right, bottom-right, bottom-left of the marker."""

    def corners_array(self) -> np.ndarray:
        return np.array(self.corners, dtype=np.float64)

    def center(self) -> np.ndarray:
        return self.corners_array().mean(axis=0)


class ArucoResult(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    marker: Marker | None
    rpy_deg: tuple[float, float, float] | None = None
    """(roll, pitch, yaw) of the marker plane in degrees."""
    reading: Reading
    normalized_difference: float | None = None
    """|keypoint-rectified − marker-rectified| normalized reading, when both are ok."""

    def to_json(self) -> dict:
        return {
            "marker_id": None if self.marker is None else self.marker.id,
            "corners": None if self.marker is None else [list(c) for c in self.marker.corners],
            "rpy_deg": None if self.rpy_deg is None else list(self.rpy_deg),
            "status": self.reading.status.value,
            "reason": None if self.reading.reason is None else self.reading.reason.value,
            "value": self.reading.value,
            "normalized": self.reading.normalized,
            "normalized_difference": self.normalized_difference,
        }


def get_dictionary(name: str = ARUCO_DICTIONARY) -> cv2.aruco.Dictionary:
    """OpenCV's predefined dictionary ``name`` (e.g. ``DICT_4X4_50``); ValueError if unknown."""
    code = getattr(cv2.aruco, name, None)
    if not name.startswith("DICT_") or not isinstance(code, int):
        known = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
        raise ValueError(f"unknown ArUco dictionary {name!r}; one of {', '.join(known)}")
    return cv2.aruco.getPredefinedDictionary(code)


MIN_MARKER_SIDE_PX = 8.0
MAX_MARKER_SIDE_RATIO = 4.0


def _plausible(corners: np.ndarray) -> bool:
    # DICT_ARUCO_ORIGINAL decodes slivers of dial print as markers; a real marker seen
    # at up to ~75° tilt keeps its sides within a factor of 4 of each other.
    sides = np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1)
    return bool(sides.min() >= MIN_MARKER_SIDE_PX and sides.max() <= MAX_MARKER_SIDE_RATIO * sides.min())


def detect_markers(image: np.ndarray, *, dictionary: str = ARUCO_DICTIONARY) -> list[Marker]:
    """All markers of ``dictionary`` in a BGR or grayscale image, sorted by id.
    Detections with a side under 8 px or sides more than 4× apart are dropped."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(get_dictionary(dictionary), params)
    corners, ids, _ = detector.detectMarkers(gray)
    if ids is None:
        return []
    markers = [
        Marker(id=int(i), corners=tuple((float(x), float(y)) for x, y in c.reshape(4, 2)))
        for c, i in zip(corners, ids.ravel(), strict=True)
        if _plausible(c.reshape(4, 2).astype(np.float64))
    ]
    return sorted(markers, key=lambda m: m.id)


def nearest_marker(markers: list[Marker], point: np.ndarray) -> Marker | None:
    """The marker whose centre is nearest ``point`` (2,), or None."""
    if not markers:
        return None
    p = np.asarray(point, dtype=np.float64)
    return min(markers, key=lambda m: float(np.linalg.norm(m.center() - p)))


def marker_homography(marker: Marker, *, side_px: float = MARKER_FRAME_SIDE_PX) -> np.ndarray:
    """(3, 3) homography from image pixels to a frontal view of the marker plane, in
    which the marker is an upright square of ``side_px`` with its top-left at (0, 0)."""
    dst = np.array([[0, 0], [side_px, 0], [side_px, side_px], [0, side_px]], dtype=np.float64)
    return find_homography_dlt(marker.corners_array(), dst)


def rpy_from_rotation(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in degrees of R = Rz(roll) Ry(yaw) Rx(pitch)."""
    pitch = np.degrees(np.arctan2(R[2, 1], R[2, 2]))
    yaw = np.degrees(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
    roll = np.degrees(np.arctan2(R[1, 0], R[0, 0]))
    return float(roll), float(pitch), float(yaw)


def marker_pose(
    marker: Marker,
    *,
    side_mm: float = MARKER_SIDE_MM,
    K: np.ndarray | None = None,
    image_wh: tuple[int, int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (3, 3) and translation (3,) in mm of the marker in the camera frame.
    ``K`` defaults to :func:`default_intrinsics` of ``image_wh``."""
    if K is None:
        if image_wh is None:
            raise ValueError("marker_pose needs K or image_wh")
        K = default_intrinsics(image_wh)
    h = side_mm / 2.0
    # SOLVEPNP_IPPE_SQUARE wants this corner order with y up: TL, TR, BR, BL.
    obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], dtype=np.float64)
    ok, rvec, tvec = cv2.solvePnP(
        obj, marker.corners_array(), np.asarray(K, np.float64), None, flags=cv2.SOLVEPNP_IPPE_SQUARE
    )
    if not ok:
        raise ValueError("solvePnP failed for the marker corners")
    R_cv, _ = cv2.Rodrigues(rvec)
    # Our face frame has y down (and so z into the face): flip y and z of the object frame.
    return R_cv @ np.diag([1.0, -1.0, -1.0]), tvec.ravel()


def read_with_marker(
    image: np.ndarray | None,
    skeleton: Skeleton,
    spec: GaugeSpec,
    *,
    markers: list[Marker] | None = None,
    keypoint_reading: Reading | None = None,
    gauge_center: np.ndarray | None = None,
    dictionary: str = ARUCO_DICTIONARY,
    side_mm: float = MARKER_SIDE_MM,
    K: np.ndarray | None = None,
    image_wh: tuple[int, int] | None = None,
    params: ValidityParams = DEFAULT_PARAMS,
    marker_id: int | None = None,
) -> ArucoResult:
    """Read the gauge through the marker nearest its centre (or the one with
    ``marker_id``).  ``markers`` skips detection; ``image`` enables it and needle
    refinement.  No marker gives an ``unavailable`` reading with reason ``no_marker``."""
    if image is not None:
        image_wh = image_wh or (image.shape[1], image.shape[0])
        if markers is None:
            markers = detect_markers(image, dictionary=dictionary)
    markers = markers or []
    if marker_id is not None:
        markers = [m for m in markers if m.id == marker_id]
    centre = gauge_center if gauge_center is not None else skeleton.xy()[3]
    marker = nearest_marker(markers, centre)
    if marker is None:
        return ArucoResult(
            marker=None,
            reading=unavailable(
                Reason.NO_MARKER,
                "no ArUco marker found",
                requested_method=Method.ARUCO,
                unit=spec.unit,
                skeleton=skeleton,
            ),
        )
    rpy = None
    if K is not None or image_wh is not None:
        R, _ = marker_pose(marker, side_mm=side_mm, K=K, image_wh=image_wh)
        rpy = rpy_from_rotation(R)
    reading = read_skeleton(
        skeleton,
        spec,
        image_wh=image_wh,
        method=Method.ARUCO,
        params=params,
        image=image,
        reference_homography=marker_homography(marker),
    )
    diff = None
    if keypoint_reading is not None and keypoint_reading.ok and reading.ok:
        assert keypoint_reading.normalized is not None and reading.normalized is not None
        diff = abs(keypoint_reading.normalized - reading.normalized)
    return ArucoResult(marker=marker, rpy_deg=rpy, reading=reading, normalized_difference=diff)
