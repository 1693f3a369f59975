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
angle.  Several skeletons are combined by the median of each angle.

How far to trust it (``LayoutEstimate.uncertainty_deg``) is not the spread alone:
one photo has no spread, yet one oblique photo under real perspective can be
20–40° off (a 270° dial 30° from face-on, camera 3–7 dial radii away: 17–41° of
sweep error in the affine estimate).  Each skeleton's uncertainty combines the
labeller's click noise, propagated through the estimate, with the bias the
point-symmetry assumption has at that view's tilt (read off the fitted ellipse)
for a camera :data:`NEAR_CAMERA_RADII` dial radii away; the estimate's is the
larger of the median of those and the spread between skeletons.  Above
:data:`MAX_TRUSTED_UNCERTAINTY_DEG` the estimate asks for another photo.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .camera import look_at_homography
from .errors import GeometryError
from .geometry import (
    as_points,
    circular_distance_deg,
    cw_delta_deg,
    dial_angle_deg,
    dial_point,
    signed_delta_deg,
    warp_points,
)
from .schema import DialLayout, Direction

CLICK_NOISE_PX = 1.5
"""Standard deviation of a person's click on a mark (pixels; at least 1 % of the radius)."""
NEAR_CAMERA_RADII = 3.0
"""The closest camera the perspective bias is bounded for, in dial radii (a wide lens close up)."""
MAX_TRUSTED_UNCERTAINTY_DEG = 2.0
"""Above this a layout estimate asks for another photo instead of offering itself
(2° is about 0.7 % FS on a 270° dial)."""
_NOISE_DRAWS = 48


@dataclass(frozen=True)
class LayoutEstimate:
    layout: DialLayout
    spread_deg: tuple[float, float, float]
    """Median absolute deviation of start, mid and end angles over the skeletons."""
    n_used: int
    """Skeletons used; the estimate is the median over the best-conditioned of them."""
    n_rejected: int
    per_skeleton_deg: tuple[tuple[float, float, float], ...]
    uncertainty_deg: float = 0.0
    """How far the start, mid and end angles may be off (degrees, one standard
    deviation; see the module docstring).  Never 0 for labelled photos."""
    per_skeleton_uncertainty_deg: tuple[float, ...] = ()
    tilt_deg: tuple[float, ...] = ()
    """Each used skeleton's view tilt as the fitted ellipse gives it (0: face-on)."""

    @property
    def needs_another_view(self) -> bool:
        return self.uncertainty_deg > MAX_TRUSTED_UNCERTAINTY_DEG


HOUSING_MARGIN = 0.3
"""Default housing margin of a derived box: the tick arc's half-extents grown by this
share.  Measured against the synthetic renderer's gauge boxes (160 scenes, 271 fully
visible gauges): box IoU median 0.94 (p10 0.82) at 0.3, against 0.70 (p10 0.52) for
the keypoints' bounds grown by 0.35 of their side; the worst corner 2.8 px off in
the median (p90 17.8) against 16.9 (p90 42.9); ``gauge bench boxes``.  Real housings
differ: exports take a ``--box-margin``."""


def ellipse_about_centre(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ellipse through S, M, E (rows 0–2) and their point reflections about C (row
    3): the points about C (3, 2), and the eigenvalues (ascending) and eigenvectors of
    its quadratic form.  Raises GeometryError if no ellipse fits."""
    d = xy[:3] - xy[3]
    # Conic a x² + b xy + c y² = 1 centred on C: three points fix it exactly.
    A = np.column_stack([d[:, 0] ** 2, d[:, 0] * d[:, 1], d[:, 1] ** 2])
    if abs(np.linalg.det(A)) < 1e-12 * np.abs(A).max() ** 3:
        raise GeometryError("start, mid and end do not fix an ellipse about the center")
    try:
        a, b, c = np.linalg.solve(A, np.ones(3))
    except np.linalg.LinAlgError as e:  # exactly singular (e.g. a point on the centre)
        raise GeometryError("start, mid and end do not fix an ellipse about the center") from e
    evals, evecs = np.linalg.eigh(np.array([[a, b / 2], [b / 2, c]]))
    if np.any(evals <= 0):
        raise GeometryError("start, mid and end about the center fit a hyperbola, not an ellipse")
    return d, evals, evecs


def derive_box(
    keypoints: np.ndarray, image_wh: tuple[int, int], *, housing: float = HOUSING_MARGIN
) -> np.ndarray:
    """A gauge box (xyxy) from labelled keypoints (5, 3: x, y, visibility), clipped to the
    ``image_wh`` image.  With start, mid, end and centre labelled: the bounds of the
    tick arc's ellipse (through the three marks and their point reflections about the
    centre, as the virtual points do), grown by ``housing`` of its half-extents.
    Otherwise, or where no ellipse fits: :func:`points_box`."""
    kp = np.asarray(keypoints, float)
    w, h = image_wh
    if np.all(kp[:4, 2] > 0):
        try:
            _, evals, evecs = ellipse_about_centre(kp[:4, :2])
        except GeometryError:
            pass
        else:
            # Half-extents of {x : x^T Q x = 1} are sqrt of Q^-1's diagonal.
            half = np.sqrt(np.diag(evecs @ np.diag(1.0 / evals) @ evecs.T)) * (1.0 + housing)
            c = kp[3, :2]
            return np.clip(np.concatenate([c - half, c + half]), 0, [w, h, w, h])
    return points_box(kp, image_wh)


def points_box(keypoints: np.ndarray, image_wh: tuple[int, int]) -> np.ndarray:
    """The labelled points' bounds grown by 0.35 of their larger side, clipped to the
    image (the whole image when none is labelled)."""
    kp = np.asarray(keypoints, float)
    w, h = image_wh
    pts = kp[kp[:, 2] > 0, :2]
    if len(pts) == 0:
        return np.array([0.0, 0.0, float(w), float(h)])
    lo, hi = pts.min(0), pts.max(0)
    pad = 0.35 * max(float(np.max(hi - lo)), 8.0)
    return np.clip(np.array([lo[0] - pad, lo[1] - pad, hi[0] + pad, hi[1] + pad]), 0, [w, h, w, h])


def _affine_rectify(xy: np.ndarray) -> np.ndarray:
    """Map S, M, E, C (rows 0–3) so the ellipse through S, M, E and their point
    reflections becomes a circle about C.  Raises GeometryError if no ellipse fits."""
    d, evals, evecs = ellipse_about_centre(xy)
    # Symmetric square root: Q = M^T M with M = V sqrt(L) V^T, no reflection.
    M = evecs @ np.diag(np.sqrt(evals)) @ evecs.T
    return np.vstack([(M @ d.T).T, np.zeros((1, 2))])


def _view_tilt_deg(xy: np.ndarray) -> float:
    """Tilt of the dial plane from the axis ratio of that ellipse (0 for a circle);
    affine reading of a (4, 2) skeleton."""
    _, evals, _ = ellipse_about_centre(xy)
    return float(np.degrees(np.arccos(np.clip(np.sqrt(evals[0] / evals[1]), 0.0, 1.0))))


def _angle_error_deg(a: tuple[float, float, float], b: tuple[float, float, float]) -> float:
    return float(np.max(circular_distance_deg(np.asarray(a), np.asarray(b))))


def perspective_bias_deg(angles: tuple[float, float, float], tilt_deg: float) -> float:
    """Largest start / mid / end error of the affine estimate of a dial with these face
    angles seen ``tilt_deg`` from face-on by a camera :data:`NEAR_CAMERA_RADII` radii
    away, over twelve directions of the tilt (degrees)."""
    if tilt_deg < 0.5:
        return 0.0
    face = np.vstack([dial_point(list(angles), 1.0, np.zeros(2)), np.zeros((1, 2))])
    worst = 0.0
    for az in np.radians(np.arange(0.0, 360.0, 30.0)):
        H = look_at_homography(
            image_wh=(2000, 2000),
            focal_px=1000.0,
            distance=NEAR_CAMERA_RADII,
            pitch_deg=tilt_deg * float(np.cos(az)),
            yaw_deg=tilt_deg * float(np.sin(az)),
        )
        try:
            worst = max(
                worst, _angle_error_deg(frontal_angles(warp_points(H, face), assume="affine"), angles)
            )
        except GeometryError:
            return 180.0
    return worst


def _click_noise_deg(xy: np.ndarray, assume: str, homography: np.ndarray | None) -> float:
    """Standard deviation of the angles under the labeller's click noise (degrees)."""
    radius = float(np.linalg.norm(xy[:3] - xy[3], axis=1).mean())
    sigma = max(CLICK_NOISE_PX, 0.01 * radius)
    rng = np.random.default_rng(0)  # the same figure for the same clicks
    base = frontal_angles(xy, assume=assume, homography=homography)
    errs = []
    for _ in range(_NOISE_DRAWS):
        try:
            a = frontal_angles(xy + rng.normal(0.0, sigma, xy.shape), assume=assume, homography=homography)
        except GeometryError:
            continue
        errs.append(circular_distance_deg(np.asarray(a), np.asarray(base)))
    if len(errs) < _NOISE_DRAWS // 2:
        return 180.0  # the estimate falls apart under click noise: no trust at all
    return float(np.sqrt(np.mean(np.square(errs), axis=0)).max())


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
    wrap = lambda a: float(signed_delta_deg(bisector, a))  # noqa: E731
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
    unc: list[float] = []
    tilts: list[float] = []
    rejected = 0
    for i, xy in enumerate(skeletons):
        H = homographies[i] if homographies is not None else None
        try:
            angles = frontal_angles(xy, assume=assume, homography=H)
            pts = as_points(xy)[:4]
            tilt = _view_tilt_deg(pts) if assume == "affine" else 0.0
            bias = perspective_bias_deg(angles, tilt) if assume == "affine" else 0.0
            noise = _click_noise_deg(pts, assume, H)
        except (GeometryError, ValueError, np.linalg.LinAlgError):
            rejected += 1
            continue
        per.append(angles)
        unc.append((noise, bias))
        tilts.append(tilt)
    if not per:
        raise GeometryError(f"no usable skeleton among {len(skeletons)}")
    dirs = [_direction(a) for a in per]
    majority = max(set(dirs), key=dirs.count)
    keep = [d == majority for d in dirs]
    kept = [a for a, k in zip(per, keep, strict=True) if k]
    unc = [u for u, k in zip(unc, keep, strict=True) if k]
    tilts = [t for t, k in zip(tilts, keep, strict=True) if k]
    rejected += len(per) - len(kept)
    # The best-conditioned views decide (an oblique view's bias is not averaged in
    # with a face-on one's); click noise shrinks with the number of views, the
    # perspective bias (a fixed camera repeats it) does not.
    total = [float(np.hypot(n, b)) for n, b in unc]
    best = [i for i, u in enumerate(total) if u <= 2.0 * min(total) + 0.5]
    arr = np.array([kept[i] for i in best])
    med = np.median(arr, axis=0)
    mad = np.median(np.abs(arr - med), axis=0)
    # 1.4826 MAD estimates a standard deviation; from fewer than three views it
    # says nothing, and the views' own uncertainty stands alone.
    spread = 1.4826 * float(mad.max()) if len(best) >= 3 else 0.0
    noise = float(np.median([unc[i][0] for i in best])) / np.sqrt(len(best))
    bias = float(np.median([unc[i][1] for i in best]))
    layout = DialLayout(
        start_deg=round(float(med[0]), 4), mid_deg=round(float(med[1]), 4), end_deg=round(float(med[2]), 4)
    )
    return LayoutEstimate(
        layout=layout,
        spread_deg=(float(mad[0]), float(mad[1]), float(mad[2])),
        n_used=len(kept),
        n_rejected=rejected,
        per_skeleton_deg=tuple(kept),
        uncertainty_deg=max(spread, float(np.hypot(noise, bias))),
        per_skeleton_uncertainty_deg=tuple(total),
        tilt_deg=tuple(tilts),
    )
