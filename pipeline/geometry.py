"""Plane geometry: homographies, point mapping and dial angles.  numpy only.

Convention for degenerate input: functions that build a transform raise
:class:`~pipeline.errors.GeometryError` (collinear or coincident points, points at
infinity); functions that only map points return ``inf`` for a point mapped to the
line at infinity (``|w| < 1e-12``), which callers check with ``np.isfinite``.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import GeometryError

_W_EPS = 1e-12


def as_points(points: np.ndarray | list, *, name: str = "points") -> np.ndarray:
    """Return ``points`` as a float64 (N, 2) array, or raise ValueError naming the shape."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == 2:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2), got {arr.shape}")
    return arr


def warp_points(H: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map (N, 2) points through the (3, 3) homography ``H``.

    A point sent to infinity comes back as ``inf``.

    >>> warp_points(np.eye(3), np.array([[1.0, 2.0]])).tolist()
    [[1.0, 2.0]]
    """
    pts = as_points(points)
    H = np.asarray(H, dtype=np.float64)
    w = pts @ H[2, :2] + H[2, 2]
    ok = np.abs(w) > _W_EPS
    out = np.full_like(pts, np.inf)
    out[ok] = (pts[ok] @ H[:2, :2].T + H[:2, 2]) / w[ok, None]
    return out


def _normalize(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # From Hartley and Zisserman, 4.4.4: centroid at 0, mean distance sqrt(2).
    mean = points.mean(axis=0)
    centred = points - mean
    dist = float(np.sqrt((centred * centred).sum(axis=1)).mean())
    if not math.isfinite(dist) or dist < 1e-12:
        raise GeometryError("points coincide: cannot normalize for the DLT")
    s = math.sqrt(2.0) / dist
    T = np.array([[s, 0.0, -s * mean[0]], [0.0, s, -s * mean[1]], [0.0, 0.0, 1.0]])
    return T, centred * s


def triangle_area_ratio(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """Twice the triangle area over the squared longest side: 0 for collinear points,
    ≈0.87 for an equilateral triangle.  Scale-free collinearity measure."""
    ax, ay, bx, by, cx, cy = float(a[0]), float(a[1]), float(b[0]), float(b[1]), float(c[0]), float(c[1])
    cross = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    longest = max(
        (bx - ax) ** 2 + (by - ay) ** 2, (cx - bx) ** 2 + (cy - by) ** 2, (ax - cx) ** 2 + (ay - cy) ** 2
    )
    if longest <= 0.0:
        return 0.0
    return abs(cross) / longest


def collinear_triple(points: np.ndarray, *, min_area_ratio: float = 1e-3) -> tuple[int, int, int] | None:
    """The first three of four points (4, 2) that are (nearly) collinear, by
    :func:`triangle_area_ratio` below ``min_area_ratio``; None if there is none."""
    for i, j, k in ((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)):
        if triangle_area_ratio(points[i], points[j], points[k]) < min_area_ratio:
            return i, j, k
    return None


def find_homography_dlt(src: np.ndarray, dst: np.ndarray, *, min_area_ratio: float = 1e-3) -> np.ndarray:
    """Homography ``H`` (3, 3) with ``dst ~ H @ src`` from N ≥ 4 correspondences (N, 2).

    Normalized DLT (Hartley and Zisserman, Algorithm 4.2).  With exactly four
    points the result is exact.  Raises :class:`GeometryError` when any three of
    four points are (nearly) collinear in either set, measured by
    :func:`triangle_area_ratio` below ``min_area_ratio``, or when the system is
    rank deficient.

    >>> sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    >>> np.allclose(find_homography_dlt(sq, sq * 2 + 3), [[2, 0, 3], [0, 2, 3], [0, 0, 1]])
    True
    """
    src = as_points(src, name="src")
    dst = as_points(dst, name="dst")
    if len(src) != len(dst) or len(src) < 4:
        raise ValueError(f"need N >= 4 matching points, got {len(src)} and {len(dst)}")
    if not (np.all(np.isfinite(src)) and np.all(np.isfinite(dst))):
        raise GeometryError("non-finite point in homography input")
    if len(src) == 4:
        for pts, label in ((src, "source"), (dst, "target")):
            triple = collinear_triple(pts, min_area_ratio=min_area_ratio)
            if triple is not None:
                raise GeometryError(f"{label} points {', '.join(map(str, triple))} are collinear")
    T_src, s = _normalize(src)
    T_dst, d = _normalize(dst)
    x, y, u, v = s[:, 0:1], s[:, 1:2], d[:, 0:1], d[:, 1:2]
    zero, one = np.zeros_like(x), np.ones_like(x)
    A = np.empty((2 * len(s), 9))
    A[0::2] = np.hstack([-x, -y, -one, zero, zero, zero, u * x, u * y, u])
    A[1::2] = np.hstack([zero, zero, zero, -x, -y, -one, v * x, v * y, v])
    _, sv, vt = np.linalg.svd(A)
    if sv[-2] < 1e-10 * sv[0]:
        raise GeometryError("homography system is rank deficient")
    Hn = vt[-1].reshape(3, 3)
    H = np.linalg.inv(T_dst) @ Hn @ T_src
    if abs(H[2, 2]) > 1e-15:
        H = H / H[2, 2]
    else:
        H = H / np.linalg.norm(H)
    return H


def jacobian_det(H: np.ndarray, point: np.ndarray) -> float:
    """Determinant of the Jacobian of ``H`` at ``point`` (2,): its sign tells whether the
    map keeps (> 0) or mirrors (< 0) orientation there; inf near the horizon."""
    x, y = float(point[0]), float(point[1])
    w = H[2, 0] * x + H[2, 1] * y + H[2, 2]
    if abs(w) < _W_EPS:
        return float("inf")
    # For a homography, det J = det(H) / w^3.
    return float(np.linalg.det(H) / w**3)


def dial_angle_deg(points: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Dial angle (degrees in [0, 360), 0 up, clockwise in the image) of each point
    (N, 2) about ``center`` (2,).

    >>> dial_angle_deg(np.array([[0.0, -1.0], [1.0, 0.0]]), np.zeros(2)).tolist()
    [0.0, 90.0]
    """
    d = as_points(points) - np.asarray(center, dtype=np.float64)
    return np.degrees(np.arctan2(d[:, 0], -d[:, 1])) % 360.0


def dial_point(angle_deg: np.ndarray | float, radius: np.ndarray | float, center: np.ndarray) -> np.ndarray:
    """Points (N, 2) at dial angles ``angle_deg`` and ``radius`` about ``center`` (2,)."""
    a = np.radians(np.atleast_1d(np.asarray(angle_deg, dtype=np.float64)))
    r = np.broadcast_to(np.asarray(radius, dtype=np.float64), a.shape)
    c = np.asarray(center, dtype=np.float64)
    return np.stack([c[0] + r * np.sin(a), c[1] - r * np.cos(a)], axis=1)


def cw_delta_deg(from_deg: np.ndarray | float, to_deg: np.ndarray | float) -> np.ndarray:
    """Clockwise angle (degrees in [0, 360)) from ``from_deg`` to ``to_deg``."""
    return (np.asarray(to_deg, dtype=np.float64) - np.asarray(from_deg, dtype=np.float64)) % 360.0


def signed_delta_deg(from_deg: np.ndarray | float, to_deg: np.ndarray | float) -> np.ndarray:
    """Signed shortest turn (degrees in [-180, 180)) from ``from_deg`` to ``to_deg``."""
    d = np.asarray(to_deg, dtype=np.float64) - np.asarray(from_deg, dtype=np.float64)
    return (d + 180.0) % 360.0 - 180.0


def circular_distance_deg(a_deg: np.ndarray | float, b_deg: np.ndarray | float) -> np.ndarray:
    """Shortest angle (degrees in [0, 180]) between two directions."""
    d = cw_delta_deg(a_deg, b_deg)
    return np.minimum(d, 360.0 - d)
