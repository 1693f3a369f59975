"""Rectification: homographies from the source image to a frontal dial frame.

The **rectified frame** is a square image of :data:`FRAME_SIZE_PX` pixels with the
centre at :data:`FRAME_CENTER_PX` and the tick arc (start, mid and end marks) at
radius :data:`FRAME_RADIUS_PX`, twelve o'clock up.

Methods (see ``../shared/notes/geometry.md`` for their measured limits):

- ``virtual_points`` (seed paper, §3.3.2): virtual points S' = 2C − S and
  E' = 2C − E; the quad {S, E, S', E'} goes to the frontal points at the start
  and end angles and their opposites.  The paper maps it to a square, i.e. it
  assumes start and end are 90° apart about the centre: a 270° sweep, or (our
  reading of the same square, picked when the mid mark lies on the short arc) a
  90° panel meter.  Point symmetry holds only for an affine camera.
- ``virtual_points_sweep``: the same with the registered start and end angles,
  so a 240° or 90° dial is not stretched into a square.
- ``layout``: the registered dial layout is known, so the four *real* points S, M,
  E, C go to their exact frontal positions: an exact homography under full
  perspective, no symmetry assumption.
  A layout with start, centre and end (nearly) on a line (a sweep about 180°)
  leaves the perspective across that line open: with a view of the dial plane
  from elsewhere (the dial refinement's), :func:`homography_layout_collinear`.
- ``raw``: no rectification; a similarity puts the centre in the middle of the
  frame and the mean mark radius at the frame radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .errors import GeometryError
from .geometry import (
    as_points,
    dial_angle_deg,
    dial_point,
    find_homography_dlt,
    jacobian_det,
    warp_points,
)
from .schema import DialLayout, Direction

FRAME_SIZE_PX = 512
FRAME_RADIUS_PX = 200.0
FRAME_CENTER_PX = np.array([FRAME_SIZE_PX / 2.0, FRAME_SIZE_PX / 2.0])

PAPER_HALF_SWEEP_DEG = 135.0
"""The paper's square target puts start and end 135° either side of twelve o'clock."""


def virtual_points(start: np.ndarray, end: np.ndarray, center: np.ndarray) -> np.ndarray:
    """S' = 2C − S and E' = 2C − E (paper, eq. 3), as a (2, 2) array [S', E']."""
    c = np.asarray(center, dtype=np.float64)
    return np.stack([2.0 * c - np.asarray(start, float), 2.0 * c - np.asarray(end, float)])


def vp_quad(start: np.ndarray, end: np.ndarray, center: np.ndarray) -> np.ndarray:
    """The virtual-point quad (4, 2) in the order S, E, S', E'."""
    s_v, e_v = virtual_points(start, end, center)
    return np.stack([np.asarray(start, float), np.asarray(end, float), s_v, e_v])


def vp_side_ratio(start: np.ndarray, end: np.ndarray, center: np.ndarray) -> float:
    """|S − E| / |E − S'| of the virtual-point parallelogram; 0 or ``inf`` when
    degenerate (S = E, or S, C, E collinear)."""
    sx, sy, ex, ey = float(start[0]), float(start[1]), float(end[0]), float(end[1])
    cx, cy = float(center[0]), float(center[1])
    a = math.hypot(ex - sx, ey - sy)  # |E - S|
    b = math.hypot(2.0 * cx - sx - ex, 2.0 * cy - sy - ey)  # |S' - E|, S' = 2C - S
    return float("inf") if b <= 1e-9 else a / b


def vp_aspect_ratio(start: np.ndarray, end: np.ndarray, center: np.ndarray) -> float:
    """Aspect ratio (≥ 1) of the virtual-point parallelogram: longer over shorter side
    (paper §3.3.1).  ``inf`` when degenerate."""
    r = vp_side_ratio(start, end, center)
    return float("inf") if r <= 1e-9 or not np.isfinite(r) else max(r, 1.0 / r)


def vp_stretch(
    start: np.ndarray, end: np.ndarray, center: np.ndarray, *, start_deg: float, end_deg: float
) -> float:
    """How much the virtual-point homography must stretch the quad (≥ 1): the image
    quad's side ratio against the frontal target's, in either direction.  For the
    paper's square target this is the paper's aspect ratio."""
    img = vp_side_ratio(start, end, center)
    s_rad, e_rad = math.radians(start_deg), math.radians(end_deg)
    s, e = (math.sin(s_rad), -math.cos(s_rad)), (math.sin(e_rad), -math.cos(e_rad))  # dial_point, radius 1
    target = vp_side_ratio(s, e, (0.0, 0.0))
    if not (np.isfinite(img) and np.isfinite(target)) or img <= 1e-9 or target <= 1e-9:
        return float("inf")
    r = img / target
    return max(r, 1.0 / r)


def frame_points(angles_deg: np.ndarray | list[float]) -> np.ndarray:
    """Points (N, 2) on the frame's tick arc at the given dial angles."""
    return dial_point(np.asarray(angles_deg, float), FRAME_RADIUS_PX, FRAME_CENTER_PX)


@dataclass(frozen=True)
class Rectification:
    H: np.ndarray
    """(3, 3) homography, source pixels -> rectified frame pixels."""
    orientation_preserved: bool
    """False when the map mirrors the image at the centre: the skeleton's handedness
    contradicts the assumed direction or layout."""


def _finish(H: np.ndarray, center: np.ndarray) -> Rectification:
    return Rectification(H=H, orientation_preserved=jacobian_det(H, center) > 0)


def homography_virtual_points(
    start: np.ndarray,
    end: np.ndarray,
    center: np.ndarray,
    *,
    start_deg: float,
    end_deg: float,
) -> Rectification:
    """Virtual-point homography mapping S, E, S', E' to the frame points at
    ``start_deg``, ``end_deg`` and their opposites.  Raises GeometryError when S, C,
    E are collinear (a 180° sweep: S' = E)."""
    src = vp_quad(start, end, center)
    dst = frame_points([start_deg, end_deg, start_deg + 180.0, end_deg + 180.0])
    return _finish(find_homography_dlt(src, dst), np.asarray(center, float))


def paper_vp_angles(direction: Direction, *, narrow: bool = False) -> tuple[float, float]:
    """Start and end dial angles of the paper's square target: start and end on
    adjacent corners, 270° apart along the scale (or 90° when ``narrow``, for panel
    meters whose scale spans less than half the dial)."""
    h = 45.0 if narrow else PAPER_HALF_SWEEP_DEG
    return (-h, h) if direction == Direction.CLOCKWISE else (h, -h)


def scale_spans_less_than_half(skeleton_xy: np.ndarray) -> bool:
    """True when, seen from the centre in the image, the arc from start through mid
    to end is under 180°.  A plane view keeps the side of the start–end chord the
    mid lies on, so this holds on the frontal face too."""
    xy = as_points(skeleton_xy)
    s, m, e = dial_angle_deg(xy[:3], xy[3])
    d_mid, d_end = (m - s) % 360.0, (e - s) % 360.0
    arc = d_end if d_mid < d_end else 360.0 - d_end
    return bool(arc < 180.0)


def homography_layout(skeleton_xy: np.ndarray, layout: DialLayout) -> Rectification:
    """Exact homography from the real start, mid, end and centre (rows 0–3 of the
    (5, 2) ``skeleton_xy``) to their frontal positions under ``layout``.  Raises
    GeometryError when three of the four are collinear (e.g. a 180° sweep)."""
    xy = as_points(skeleton_xy)
    src = xy[:4]
    dst = np.vstack(
        [frame_points([layout.start_deg, layout.mid_deg, layout.end_deg]), FRAME_CENTER_PX[None, :]]
    )
    return _finish(find_homography_dlt(src, dst), xy[3])


NEAR_COLLINEAR = 0.15
"""A layout whose centre lies within this fraction of the radius of the start-end
chord (sweeps within 17° of 180°) is rectified by :func:`homography_layout_collinear`:
with keypoints 1 % of the radius off, the exact four-point map is off by
0.8 / 2.2 % of full scale (median / p90) at 195° and 4.6 / 13.6 % at 182°, the fit
0.6 / 1.2 and 0.6 / 1.4 % (views tilted up to 40°).  From 200° on the exact map
(exact for exact points) is kept: 0.6 / 1.8 against the fit's 0.6 / 1.3 there,
0.4 / 1.0 against 0.5 / 1.3 at 240°."""


def layout_near_collinear(layout: DialLayout) -> bool:
    """Start, centre and end (nearly) on a line: see :data:`NEAR_COLLINEAR`."""
    return abs(np.cos(np.radians(layout.sweep_deg) / 2.0)) < NEAR_COLLINEAR


def homography_layout_collinear(
    skeleton_xy: np.ndarray, layout: DialLayout, view: np.ndarray | None = None
) -> tuple[Rectification, float]:
    """For a layout whose start, centre and end are on a line, or nearly (a sweep
    of about 180°).  There the four points fix a homography up to one parameter,
    or barely (the exact four-point map amplifies keypoint noise many times):
    the perspective across the start-end line.  This fit takes the perspective
    along the line from the points (the centre's place between the two marks)
    and none across it, in least squares over the four points: exact for points
    already in a view of the dial plane (up to a similarity; the reader maps
    them there first) and for views tilted about the line's normal; from above
    or below, an error that grows with the tilt and the closeness (1 % of full
    scale at 30°, 3 % close up).  Also returns the largest residual over the mean
    mark radius: the image points must lie as the layout has them (lines stay
    lines), else the skeleton fits no view of it.  ``view`` (3, 3): source pixels
    to a view of the dial plane (up to a similarity) to fit in; the homography
    returned maps the source.  Raises GeometryError when the points leave even
    this view undetermined or a point maps to infinity in ``view``."""
    xy = as_points(skeleton_xy)
    pre = np.eye(3) if view is None else np.asarray(view, dtype=np.float64)
    src = warp_points(pre, xy[:4])
    if not np.all(np.isfinite(src)):
        raise GeometryError("a keypoint maps to infinity in the given view")
    frontal = np.vstack(
        [frame_points([layout.start_deg, layout.mid_deg, layout.end_deg]), FRAME_CENTER_PX[None, :]]
    )
    u = frontal[2] - frontal[0]
    u /= np.linalg.norm(u)
    v = np.array([-u[1], u[0]])
    # Frontal line coordinates (s along start-end, t across, about the centre).
    L = np.array([[u[0], u[1], -u @ FRAME_CENTER_PX], [v[0], v[1], -v @ FRAME_CENTER_PX], [0.0, 0.0, 1.0]])
    st = (frontal - FRAME_CENTER_PX) @ np.column_stack([u, v]) / FRAME_RADIUS_PX
    L = np.diag([1 / FRAME_RADIUS_PX, 1 / FRAME_RADIUS_PX, 1.0]) @ L
    # image = (A [s t 1]) / (g s + 1): seven unknowns a b c d e f g, eight equations.
    rows, rhs = [], []
    for (s_, t_), (x, y) in zip(st, src, strict=True):
        rows.append([s_, t_, 1, 0, 0, 0, -x * s_])
        rows.append([0, 0, 0, s_, t_, 1, -y * s_])
        rhs += [x, y]
    M, r = np.array(rows), np.array(rhs)
    if np.linalg.matrix_rank(M) < 7:
        raise GeometryError("start, mid, end and centre leave the view undetermined")
    h = np.linalg.lstsq(M, r, rcond=None)[0]
    P = np.array([[h[0], h[1], h[2]], [h[3], h[4], h[5]], [h[6], 0.0, 1.0]])  # line coords -> image
    to_image = P @ L
    back = warp_points(to_image, frontal)
    scale = float(np.mean(np.linalg.norm(src[:3] - src[3], axis=1)))
    residual = float(np.max(np.linalg.norm(back - src, axis=1)) / max(scale, 1e-9))
    H = np.linalg.inv(to_image) @ pre
    return _finish(H / H[2, 2], xy[3]), residual


def homography_raw(skeleton_xy: np.ndarray) -> Rectification:
    """Similarity: centre to the frame centre, mean start/mid/end radius to the frame radius."""
    xy = as_points(skeleton_xy)
    c = xy[3]
    r = float(np.mean(np.linalg.norm(xy[:3] - c, axis=1)))
    s = FRAME_RADIUS_PX / r if r > 0 else 1.0
    H = np.array(
        [[s, 0.0, FRAME_CENTER_PX[0] - s * c[0]], [0.0, s, FRAME_CENTER_PX[1] - s * c[1]], [0, 0, 1.0]]
    )
    return Rectification(H=H, orientation_preserved=True)


def warp_to_frame(image: np.ndarray, H: np.ndarray, *, size_px: int = FRAME_SIZE_PX) -> np.ndarray:
    """Warp ``image`` (H, W[, C]) into the rectified frame (size_px, size_px[, C]).

    ``H`` maps source pixels to frame pixels of a :data:`FRAME_SIZE_PX` frame; other
    ``size_px`` values scale the frame uniformly.
    """
    S = np.diag([size_px / FRAME_SIZE_PX, size_px / FRAME_SIZE_PX, 1.0])
    return cv2.warpPerspective(
        image, S @ H, (size_px, size_px), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
    )


def unwarp_from_frame(frame: np.ndarray, H: np.ndarray, image_wh: tuple[int, int]) -> np.ndarray:
    """Inverse of :func:`warp_to_frame` (default frame size): frame pixels back to the source image."""
    return cv2.warpPerspective(
        frame, H, image_wh, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT
    )
