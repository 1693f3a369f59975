"""Pinhole camera looking at a planar dial: the homography from dial-face
coordinates to image pixels.  Used by the ArUco pose, the benchmarks and the
synthetic renderer.

Face coordinates are (X, Y) on the dial plane, X right, Y down on the face, in
any length unit; the dial centre is the origin.
"""

from __future__ import annotations

import numpy as np


def rotation_matrix(*, roll_deg: float = 0.0, pitch_deg: float = 0.0, yaw_deg: float = 0.0) -> np.ndarray:
    """R = Rz(roll) @ Ry(yaw) @ Rx(pitch), (3, 3); pitch tilts about the image x axis."""
    r, p, y = np.radians([roll_deg, pitch_deg, yaw_deg])
    Rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    Ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    Rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def default_intrinsics(image_wh: tuple[int, int]) -> np.ndarray:
    """A documented guess when no calibration is given: focal length = the longer
    image side in pixels (≈ 53° horizontal field of view for a 4:3 image),
    principal point at the image centre.  (3, 3)."""
    w, h = image_wh
    f = float(max(w, h))
    return np.array([[f, 0.0, w / 2.0], [0.0, f, h / 2.0], [0.0, 0.0, 1.0]])


def plane_homography(
    K: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
) -> np.ndarray:
    """Homography (3, 3) from face coordinates (X, Y) to pixels for a plane with
    pose ``R`` (3, 3) and translation ``t`` (3,) in the camera frame: K [r1 r2 t]."""
    H = np.asarray(K, float) @ np.column_stack([R[:, 0], R[:, 1], np.asarray(t, float)])
    return H / H[2, 2]


def look_at_homography(
    *,
    image_wh: tuple[int, int],
    focal_px: float,
    distance: float,
    roll_deg: float = 0.0,
    pitch_deg: float = 0.0,
    yaw_deg: float = 0.0,
    offset_px: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """Dial centre at ``distance`` (face units) in front of the camera, rotated by
    roll / pitch / yaw, its image ``offset_px`` from the principal point."""
    w, h = image_wh
    K = np.array([[focal_px, 0, w / 2.0], [0, focal_px, h / 2.0], [0, 0, 1.0]])
    t = np.array([offset_px[0] * distance / focal_px, offset_px[1] * distance / focal_px, distance])
    return plane_homography(K, rotation_matrix(roll_deg=roll_deg, pitch_deg=pitch_deg, yaw_deg=yaw_deg), t)
