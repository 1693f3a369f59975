"""Dial layout estimation: the frontal angles of a gauge type's start, mid and end
marks from one or more labelled skeletons.

Each skeleton is first brought to a frontal view of the dial plane by one of:

- ``frontal``: the photo is taken face-on; the image angles are the face angles;
- ``homography``: a given (3, 3) map to a frontal view (an ArUco marker on the
  dial plane, :func:`pipeline.aruco.marker_homography`);
- ``affine``: point symmetry, as the virtual-point method assumes.  S, M, E and
  their mirror images 2C − S, 2C − M, 2C − E lie on the ellipse that is the
  image of the tick arc; the ellipse through them is mapped back to a circle.
  Exact under an affine camera (telephoto), approximate under strong
  perspective — the same limit as virtual points.  Unlike mapping the virtual
  points to a square, this does *not* assume a 270° sweep, so it can measure it.

The in-plane rotation of the face is unknown from points alone, so every
estimate is turned to put the scale symmetric about twelve o'clock (start and
end mirror images, as on nearly every printed dial); ``mid`` keeps its measured
angle.  Several skeletons are combined by the median of each angle; the spread
(median absolute deviation, degrees) says how far to trust the result.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .errors import GeometryError
from .geometry import as_points, cw_delta_deg, dial_angle_deg, warp_points
from .schema import DialLayout, Direction


@dataclass(frozen=True)
class LayoutEstimate:
    layout: DialLayout
    spread_deg: tuple[float, float, float]
    """Median absolute deviation of start, mid and end angles over the skeletons."""
    n_used: int
    n_rejected: int
    per_skeleton_deg: tuple[tuple[float, float, float], ...]


def _affine_rectify(xy: np.ndarray) -> np.ndarray:
    """Map S, M, E, C (rows 0–3) so the ellipse through S, M, E and their point
    reflections becomes a circle about C.  Raises GeometryError if no ellipse fits."""
    d = xy[:3] - xy[3]
    # Conic a x² + b xy + c y² = 1 centred on C: three points fix it exactly.
    A = np.column_stack([d[:, 0] ** 2, d[:, 0] * d[:, 1], d[:, 1] ** 2])
    if abs(np.linalg.det(A)) < 1e-12 * np.abs(A).max() ** 3:
        raise GeometryError("start, mid and end do not fix an ellipse about the center")
    a, b, c = np.linalg.solve(A, np.ones(3))
    Q = np.array([[a, b / 2], [b / 2, c]])
    evals, evecs = np.linalg.eigh(Q)
    if np.any(evals <= 0):
        raise GeometryError("start, mid and end about the center fit a hyperbola, not an ellipse")
    # Symmetric square root: Q = M^T M with M = V sqrt(L) V^T, no reflection.
    M = evecs @ np.diag(np.sqrt(evals)) @ evecs.T
    return np.vstack([(M @ d.T).T, np.zeros((1, 2))])


def frontal_angles(
    skeleton_xy: np.ndarray,
    *,
    assume: Literal["frontal", "affine", "homography"] = "frontal",
    homography: np.ndarray | None = None,
) -> tuple[float, float, float]:
    """Start, mid, end face angles (degrees) of one (5, 2) or (4, 2) skeleton, turned so
    that the scale is symmetric about twelve o'clock.  Start/mid/end in (-180, 180]."""
    xy = as_points(skeleton_xy)[:4]
    if assume == "homography":
        if homography is None:
            raise ValueError("assume='homography' needs a homography")
        xy = warp_points(homography, xy)
    elif assume == "affine":
        xy = _affine_rectify(xy)
    if not np.all(np.isfinite(xy)):
        raise GeometryError("skeleton maps to infinity")
    s, m, e = dial_angle_deg(xy[:3], xy[3])
    d_mid, d_end = float(cw_delta_deg(s, m)), float(cw_delta_deg(s, e))
    if d_mid < d_end:  # clockwise
        bisector = s + d_end / 2.0
    else:
        bisector = s - (360.0 - d_end) / 2.0
    wrap = lambda a: float((a - bisector + 180.0) % 360.0 - 180.0)  # noqa: E731
    return wrap(s), wrap(m), wrap(e)


def _direction(angles: tuple[float, float, float]) -> Direction:
    s, m, e = angles
    return Direction.CLOCKWISE if cw_delta_deg(s, m) < cw_delta_deg(s, e) else Direction.COUNTER_CLOCKWISE


def estimate_layout(
    skeletons: list[np.ndarray],
    *,
    assume: Literal["frontal", "affine", "homography"] = "frontal",
    homographies: list[np.ndarray] | None = None,
) -> LayoutEstimate:
    """Robust layout from several skeletons (each (5, 2) or (4, 2) pixels).

    Skeletons whose direction disagrees with the majority, or whose geometry is
    degenerate, are rejected and counted.  Raises GeometryError when none is left.

    >>> from pipeline.geometry import dial_point
    >>> xy = np.vstack([dial_point([-135, 0, 135], 100, np.zeros(2)), np.zeros((1, 2))])
    >>> estimate_layout([xy]).layout.end_deg
    135.0
    """
    per: list[tuple[float, float, float]] = []
    rejected = 0
    for i, xy in enumerate(skeletons):
        H = homographies[i] if homographies is not None else None
        try:
            per.append(frontal_angles(xy, assume=assume, homography=H))
        except (GeometryError, ValueError):
            rejected += 1
    if not per:
        raise GeometryError(f"no usable skeleton among {len(skeletons)}")
    dirs = [_direction(a) for a in per]
    majority = max(set(dirs), key=dirs.count)
    kept = [a for a, d in zip(per, dirs, strict=True) if d == majority]
    rejected += len(per) - len(kept)
    arr = np.array(kept)
    med = np.median(arr, axis=0)
    mad = np.median(np.abs(arr - med), axis=0)
    layout = DialLayout(
        start_deg=round(float(med[0]), 4), mid_deg=round(float(med[1]), 4), end_deg=round(float(med[2]), 4)
    )
    return LayoutEstimate(
        layout=layout,
        spread_deg=(float(mad[0]), float(mad[1]), float(mad[2])),
        n_used=len(kept),
        n_rejected=rejected,
        per_skeleton_deg=tuple(kept),
    )
