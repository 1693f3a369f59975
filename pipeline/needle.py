"""Needle refinement in the rectified frame (beyond the paper).

The keypoint model places the tip to within a pixel or two; on a dial of radius
R px one pixel is 1/R rad.  The needle itself is a line of many pixels: this
module measures its direction by a radial line search.  For each candidate angle
near the keypoint direction it averages the image along the ray from the centre
(inner 25–80 % of the tip radius, so neither the hub cap nor the tick marks nor
the counterweight tail dominate) and takes the centroid of the strongest
contrast peak.  The result is sub-degree.  When the search is not clear it says
so and the caller keeps the keypoint angle:

- ``low_contrast``: the peak is not well above the ray-to-ray noise;
- ``ambiguous``: a second, separate peak almost as strong (two needles, a
  shadow, a printed line);
- ``off_keypoint``: the peak lies at the edge of the search window;
- ``tip_on_tail``: the needle runs on past the centre further than the keypoint
  tip lies from it, so the "tip" is the counterweight end.  This one is a
  finding, not a fallback: the reader reports the gauge unavailable.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from .geometry import circular_distance_deg


@dataclass(frozen=True)
class NeedleParams:
    search_deg: float = 6.0
    """Half-width of the window searched around the keypoint direction."""
    context_deg: float = 15.0
    """Half-width of the window that sets the background level and noise."""
    step_deg: float = 0.1
    inner_frac: float = 0.25
    outer_frac: float = 0.8
    min_contrast: float = 6.0
    """Peak height over the robust noise of the context window."""
    max_second_peak: float = 0.6
    """A separate second peak above this fraction of the first is ambiguous."""
    max_radius_px: float = 130.0
    """How far out the tail check looks in the frame: 0.65 of the tick-arc radius,
    inside the ticks and most printed numbers, which would look like a needle."""


@dataclass(frozen=True)
class NeedleRefinement:
    status: Literal["refined", "low_contrast", "ambiguous", "off_keypoint", "tip_on_tail"]
    angle_deg: float | None
    contrast: float


Sampler = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""Maps frame coordinates (map_x, map_y), float32 arrays of one shape, to intensities."""


def frame_sampler(frame: np.ndarray) -> Sampler:
    """Sample a rectified frame image (H, W[, 3]) directly."""
    gray = (frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)).astype(np.float32)

    def sample(map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
        return cv2.remap(gray, map_x, map_y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)

    return sample


def source_sampler(image: np.ndarray, H: np.ndarray) -> Sampler:
    """Sample the *source* image at the frame points mapped back through ``H`` (source ->
    frame): the same values as warping the whole image first, at a fraction of the cost
    (only the few thousand points the search needs are touched)."""
    Hinv = np.linalg.inv(np.asarray(H, dtype=np.float64))

    def sample(map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
        shape = map_x.shape
        x, y = map_x.astype(np.float64).ravel(), map_y.astype(np.float64).ravel()
        w = Hinv[2, 0] * x + Hinv[2, 1] * y + Hinv[2, 2]
        w = np.where(np.abs(w) < 1e-12, 1e-12, w)
        sx = ((Hinv[0, 0] * x + Hinv[0, 1] * y + Hinv[0, 2]) / w).astype(np.float32).reshape(shape)
        sy = ((Hinv[1, 0] * x + Hinv[1, 1] * y + Hinv[1, 2]) / w).astype(np.float32).reshape(shape)
        vals = cv2.remap(image, sx, sy, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        vals = vals.astype(np.float32)
        if vals.ndim == 3:  # BGR -> gray with OpenCV's weights
            vals = vals[..., 0] * 0.114 + vals[..., 1] * 0.587 + vals[..., 2] * 0.299
        return vals

    return sample


def _ray_profile(
    sample: Sampler, center: np.ndarray, angles_deg: np.ndarray, radii: np.ndarray
) -> np.ndarray:
    a = np.radians(angles_deg)[:, None]
    map_x = (center[0] + radii[None, :] * np.sin(a)).astype(np.float32)
    map_y = (center[1] - radii[None, :] * np.cos(a)).astype(np.float32)
    return sample(map_x, map_y).mean(axis=1)


def refine_needle_angle(
    frame: np.ndarray,
    *,
    center_px: np.ndarray,
    tip_px: np.ndarray,
    params: NeedleParams | None = None,
) -> NeedleRefinement:
    """Refine the needle direction in a rectified image ``frame`` (H, W[, 3]) from the
    keypoint centre ``center_px`` (2,) and tip ``tip_px`` (2,), both in frame pixels."""
    return refine_needle_sampled(frame_sampler(frame), center_px=center_px, tip_px=tip_px, params=params)


def refine_needle_sampled(
    sample: Sampler,
    *,
    center_px: np.ndarray,
    tip_px: np.ndarray,
    params: NeedleParams | None = None,
) -> NeedleRefinement:
    """:func:`refine_needle_angle` on any :data:`Sampler` of the rectified frame."""
    p = params or NeedleParams()
    center = np.asarray(center_px, dtype=np.float64)
    d = np.asarray(tip_px, dtype=np.float64) - center
    r_tip = float(np.hypot(*d))
    if r_tip < 8.0:
        return NeedleRefinement("low_contrast", None, 0.0)
    kp_deg = float(np.degrees(np.arctan2(d[0], -d[1])))
    radii = np.linspace(p.inner_frac * r_tip, p.outer_frac * r_tip, int(np.clip(r_tip * 0.25, 8, 40)))
    offsets = np.arange(-p.context_deg, p.context_deg + 1e-9, p.step_deg)
    profile = _ray_profile(sample, center, kp_deg + offsets, radii)
    baseline = float(np.median(profile))
    noise = 1.4826 * float(np.median(np.abs(np.diff(profile)))) / np.sqrt(2.0) + 0.5
    inside = np.abs(offsets) <= p.search_deg
    best: tuple[float, np.ndarray] | None = None
    for polarity in (1.0, -1.0):
        score = polarity * (profile - baseline)
        peak = float(score[inside].max())
        if best is None or peak > best[0]:
            best = (peak, score)
    assert best is not None
    peak, score = best
    contrast = peak / noise
    if contrast < p.min_contrast:
        return NeedleRefinement("low_contrast", None, contrast)
    idx = int(np.flatnonzero(inside)[np.argmax(score[inside])])
    half = peak / 2.0
    lo = idx
    while lo > 0 and score[lo - 1] > half:
        lo -= 1
    hi = idx
    while hi < len(score) - 1 and score[hi + 1] > half:
        hi += 1
    if abs(offsets[lo]) > p.search_deg or abs(offsets[hi]) > p.search_deg:
        return NeedleRefinement("off_keypoint", None, contrast)
    # A separate peak: anything above max_second_peak * peak outside the main lobe
    # (widened by its own width) inside the search window.
    width = hi - lo + 1
    mask = inside.copy()
    mask[max(0, lo - width) : min(len(score), hi + width + 1)] = False
    if mask.any() and float(score[mask].max()) > p.max_second_peak * peak:
        return NeedleRefinement("ambiguous", None, contrast)
    w = score[lo : hi + 1] - half
    angle = kp_deg + float(np.sum(w * offsets[lo : hi + 1]) / np.sum(w))
    width_px = max(1.0, (hi - lo + 1) * p.step_deg * np.pi / 180.0 * float(radii.mean()))
    polarity = 1.0 if np.array_equal(score, profile - baseline) else -1.0
    line = _needle_line_angle(
        sample, center, angle, radii, width_px, r_tip=r_tip, polarity=polarity, baseline=baseline
    )
    if line is not None and circular_distance_deg(line, angle) < 2.0:
        angle = line
    if _opposite_side_is_longer(sample, center, angle, r_tip, width_px, polarity=polarity, p=p):
        return NeedleRefinement("tip_on_tail", None, contrast)
    return NeedleRefinement("refined", angle % 360.0, contrast)


def _needle_contrast(
    sample: Sampler, center: np.ndarray, angle_deg: float, radii: np.ndarray, width_px: float, polarity: float
) -> np.ndarray:
    """Per radius: needle-line intensity minus the mean of two flanking samples."""
    a = np.radians(angle_deg)
    u = np.array([np.sin(a), -np.cos(a)])
    n = np.array([np.cos(a), np.sin(a)])
    off = 2.0 * width_px + 3.0
    pts = center + radii[:, None] * u
    stack = np.stack([pts, pts + off * n, pts - off * n])  # (3, R, 2)
    vals = sample(stack[..., 0].astype(np.float32), stack[..., 1].astype(np.float32))
    return polarity * (vals[0] - (vals[1] + vals[2]) / 2.0)


def _opposite_side_is_longer(
    sample: Sampler,
    center: np.ndarray,
    angle_deg: float,
    r_tip: float,
    width_px: float,
    *,
    polarity: float,
    p: NeedleParams,
) -> bool:
    """True when the needle continues on the opposite side beyond the tip radius: the
    keypoint "tip" is then the counterweight end (the tip is the needle's longer end)."""
    r_far = min(1.7 * r_tip, p.max_radius_px)
    if r_far < 1.25 * r_tip:
        return False
    here = _needle_contrast(sample, center, angle_deg, np.linspace(0.3, 0.8, 10) * r_tip, width_px, polarity)
    level = float(np.median(here))
    if level <= 0:
        return False
    beyond = _needle_contrast(
        sample, center, angle_deg + 180.0, np.linspace(1.1 * r_tip, r_far, 12), width_px, polarity
    )
    return bool(np.mean(beyond > 0.5 * level) >= 0.7)


def _needle_line_angle(
    sample: Sampler,
    center: np.ndarray,
    angle_deg: float,
    radii: np.ndarray,
    width_px: float,
    *,
    r_tip: float,
    polarity: float,
    baseline: float,
) -> float | None:
    """Angle, seen from ``center``, of the needle's centre line where it reaches the
    tip radius ``r_tip``.  The line is fitted through cross-sections of the needle at
    each radius, so the result is what an exact tip keypoint would give: a ray
    average over inner radii would instead multiply any centre error by r_tip / r."""
    a = np.radians(angle_deg)
    u = np.array([np.sin(a), -np.cos(a)])  # along the ray
    n = np.array([np.cos(a), np.sin(a)])  # perpendicular (towards larger angles)
    half_w = max(4.0, 1.5 * width_px + 2.0)
    lateral = np.linspace(-half_w, half_w, int(4 * half_w) + 1)
    pts = center[None, None, :] + radii[:, None, None] * u + lateral[None, :, None] * n
    samples = sample(pts[..., 0].astype(np.float32), pts[..., 1].astype(np.float32))
    score = polarity * (samples - baseline)
    rs, ss, ws = [], [], []
    central = np.flatnonzero(np.abs(lateral) <= max(2.0, width_px))
    for k in range(len(radii)):
        row = score[k]
        # The needle's own lobe: the peak near the expected line, grown to half height.
        # A lobe running into the window edge has merged with print beside the needle.
        i = int(central[np.argmax(row[central])])
        peak = row[i]
        if peak <= 0:
            continue
        lo, hi = i, i
        while lo > 0 and row[lo - 1] > peak / 2.0:
            lo -= 1
        while hi < len(row) - 1 and row[hi + 1] > peak / 2.0:
            hi += 1
        if lo == 0 or hi == len(row) - 1:
            continue
        wgt = row[lo : hi + 1] - peak / 2.0
        rs.append(radii[k])
        ss.append(float(np.sum(wgt * lateral[lo : hi + 1]) / wgt.sum()))
        ws.append(float(peak))
    if len(rs) < 5:
        return None
    r_arr, s_arr, w_arr = np.array(rs), np.array(ss), np.array(ws)
    keep = np.ones(len(r_arr), bool)
    for _ in range(2):  # refit without cross-sections spoilt by printed digits or ticks
        A = np.column_stack([np.ones(keep.sum()), r_arr[keep]]) * w_arr[keep, None]
        coef, *_ = np.linalg.lstsq(A, s_arr[keep] * w_arr[keep], rcond=None)
        resid = np.abs(s_arr - (coef[0] + coef[1] * r_arr))
        keep = resid <= max(0.3, 3.0 * 1.4826 * float(np.median(resid[keep])))
        if keep.sum() < 5:
            return None
    s_tip = coef[0] + coef[1] * r_tip
    return float(angle_deg + np.degrees(np.arctan2(s_tip, r_tip)))
