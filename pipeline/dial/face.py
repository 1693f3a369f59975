"""Steps 2-5 in the frontal frame: the tick band, the needle, the scale's rotation from
its end marks, and the centre moved onto the needle's line; the skeleton mapped back."""

from __future__ import annotations

import numpy as np

from ..geometry import circular_distance_deg, cw_delta_deg
from .frames import circ_smooth, fine_structure, polar_image, sample_at, to_image
from .marks import mark_peaks, tick_band
from .params import Frame, Polar, Refinement, RefineParams, failed


def needle_line(gray: np.ndarray, G: np.ndarray, needle_deg: float, tick_r: float):
    """The needle's centre line across its length in the frame: (offset at the centre,
    slope), offsets perpendicular to ``needle_deg`` (positive clockwise), or None when
    the needle cannot be followed at enough radii."""
    a = np.radians(needle_deg)
    along = np.array([np.sin(a), -np.cos(a)])
    perp = np.array([np.cos(a), np.sin(a)])
    radii = np.linspace(0.3, 0.7, 9) * tick_r
    t = np.linspace(-0.08, 0.08, 33) * tick_r
    pts = radii[:, None, None] * along + t[None, :, None] * perp  # (n_r, n_t, 2)
    q = np.concatenate([pts, np.ones(pts.shape[:2] + (1,))], axis=-1) @ G.T
    q = q[..., :2] / q[..., 2:3]
    prof = sample_at(gray, q[..., 0], q[..., 1])
    dev = np.abs(prof - np.median(prof, axis=1, keepdims=True))
    rs, offs = [], []
    for k in range(len(radii)):
        d = dev[k]
        i = int(np.argmax(d))
        if not 0 < i < len(t) - 1 or d[i] < 3.0 * (np.median(d) + 1.0):
            continue
        den = d[i - 1] - 2 * d[i] + d[i + 1]
        frac = 0.5 * (d[i - 1] - d[i + 1]) / den if den < 0 else 0.0
        rs.append(radii[k])
        offs.append(t[i] + frac * (t[1] - t[0]))
    if len(rs) < 5:
        return None
    slope, offset = np.polyfit(np.array(rs), np.array(offs), 1)
    resid = np.abs(np.array(offs) - (offset + slope * np.array(rs)))
    if np.median(resid) > 0.01 * tick_r or abs(offset) > 0.1 * tick_r:
        return None
    return float(offset), float(slope)


def read_frame(gray: np.ndarray, pol: Polar, layout, p: RefineParams) -> Frame | Refinement:
    """Tick band, needle and scale rotation in one unwrapped frame."""
    G, angles, rho, P, hp = pol.G, pol.angles, pol.rho, pol.P, pol.hp
    n_a = len(angles)
    band, outer = tick_band(hp, rho, p)
    tick_r = float(rho[outer])

    # The needle: a consistent line from 30 to 75 % of the tick radius (needle_inner).
    line = needle_profile(P, rho, tick_r, p)
    needle, needle_fail = find_needle_in_band(line, angles, p)

    # The scale: the first and last marks, a pair of clear marks the registered
    # sweep apart over the band's angular energy (needle and tail masked).
    e = hp[:, band].mean(axis=1)
    if needle is not None:
        assert line is not None
        e = np.where(needle_mask(line, angles, needle[0]), np.median(e), e)
    sweep = layout.sweep_deg
    if not 10 <= sweep / p.step_deg <= n_a - 10:
        return failed("no_scale_arc", f"sweep {sweep:.0f}° leaves no gap to find")
    e_s = circ_smooth(e, int(2 / p.step_deg))
    found = end_pair(e, e_s, angles, sweep, p, needle_deg=None if needle is None else needle[0])
    if isinstance(found, str) and needle is not None:
        # A needle at rest on its stop hides the end mark under it: try it as that mark.
        at_rest = end_pair(e, e_s, angles, sweep, p, hidden_deg=needle[0])
        if not isinstance(at_rest, str):
            found = at_rest
    if isinstance(found, str):
        return failed("no_scale_arc", found)
    ends, contrast = found
    if contrast < p.min_arc_contrast:
        return failed("no_scale_arc", f"arc contrast {contrast:.2f}", arc_contrast=contrast)
    if needle_fail is not None:
        return needle_fail
    assert needle is not None
    needle_deg, n_contrast = needle
    measured_sweep = ends[1] - ends[0]
    bisector_frame = ends[0] + measured_sweep / 2.0
    sign = 1.0 if layout.direction.value == "clockwise" else -1.0
    rot = bisector_frame - (layout.start_deg + sign * sweep / 2.0)  # frame angle = layout angle + rot

    tip_r = tip_radius(gray, pol, needle_deg, tick_r)
    return Frame(G, tick_r, needle_deg, tip_r, rot, contrast, n_contrast, pol.centre_known)


def tip_radius(gray: np.ndarray, pol: Polar, needle_deg: float, tick_r: float) -> float:
    """The tip: where the needle stops standing out, no further than the ticks.

    Its reference level is the needle's over 40-75 % of the tick radius, not from
    ``needle_inner`` (30 %) as the needle's band: from 30 % a development set of
    702 gauges (scene seeds 61000-61003) read 320 against 319, 4 confidently
    wrong either way, but the tip of the held-out style's (`gauge bench model
    --n 60 --seed 51000`, the first 60 of those scenes) was 17.1 % of the radius
    off against 15.1 % (the training style's 12.0 against 12.5 %; the real
    photos' tips alike)."""
    rho, P = pol.rho, pol.P
    nb = (rho >= 0.4 * tick_r) & (rho <= 0.75 * tick_r)
    along = polar_image(gray, pol.G, np.array([needle_deg]), rho)[0]
    d_along = np.abs(along - np.median(P, axis=0))
    ref = float(np.median(d_along[nb]))
    j = int(np.flatnonzero(nb)[-1])
    while j + 1 < len(rho) and rho[j + 1] <= 1.05 * tick_r and d_along[j + 1] > 0.5 * ref:
        j += 1
    return float(rho[j])


def end_pair(
    e: np.ndarray,
    e_s: np.ndarray,
    angles: np.ndarray,
    sweep: float,
    p: RefineParams,
    hidden_deg: float | None = None,
    needle_deg: float | None = None,
):
    """The first and last marks: of the pairs of clear marks that span the registered
    sweep, with no clear mark just beyond either end, and whose arc stands out about
    as well as the best arc of that sweep anywhere, the one that stands out most.
    ``hidden_deg``: a mark taken to lie there, hidden (the needle at rest on an end
    mark covers it, as tall as most clear marks); then only pairs with it as one end.
    ``needle_deg``: the needle (masked in ``e``), which may hide a mark: no pair
    with it just beyond an end (within ``end_search_deg`` and its 5° mask).
    ((from, to) frame angles, arc contrast), or why none."""
    n_a = len(angles)
    pos, height, level = mark_peaks(e, angles, p)
    if len(pos) < 2 - (hidden_deg is not None):
        return "no clear first or last mark"
    if hidden_deg is not None:
        hidden_height = max(level, float(np.percentile(height, 90)))  # idx holds a peak at least
        pos, height = np.append(pos, hidden_deg % 360.0), np.append(height, hidden_height)
    tol = min(p.max_sweep_error_deg, p.max_sweep_error_frac * sweep)
    span = (pos[None, :] - pos[:, None]) % 360.0  # (from i, to j)
    spans = np.abs(span - sweep) <= tol
    if hidden_deg is not None:
        k = len(pos) - 1
        spans &= (np.arange(len(pos))[:, None] == k) | (np.arange(len(pos))[None, :] == k)
    i, j = np.nonzero(spans)
    if len(i) == 0:
        return f"no two clear marks span the registered sweep {sweep:.1f}°"
    # Outermost: no clear mark within end_search_deg beyond either end that stands
    # out about as much as that end.
    before = (pos[i][:, None] - pos[None, :]) % 360.0  # from each mark back to the start
    after = (pos[None, :] - pos[j][:, None]) % 360.0  # from the end on to each mark
    beyond_i = (
        (before > 0.5)
        & (before <= p.end_search_deg)
        & (height[None, :] >= p.beyond_frac * height[i][:, None])
    )
    beyond_j = (
        (after > 0.5) & (after <= p.end_search_deg) & (height[None, :] >= p.beyond_frac * height[j][:, None])
    )
    ok = ~(beyond_i | beyond_j).any(axis=1)
    if needle_deg is not None:
        reach = p.end_search_deg + NEEDLE_MASK_DEG  # the needle's mask reaches this far each side
        before_n = (pos[i] - needle_deg) % 360.0
        after_n = (needle_deg - pos[j]) % 360.0
        ok &= ~(((before_n > 0.5) & (before_n <= reach)) | ((after_n > 0.5) & (after_n <= reach)))
    if not ok.any():
        return f"no first and last marks span the registered sweep {sweep:.1f}° (other marks beyond them)"
    i, j = i[ok], j[ok]
    cs = np.concatenate([[0.0], np.cumsum(np.concatenate([e_s, e_s]))])
    pad = p.end_pad_deg
    k0 = np.round((pos[i] - pad) / p.step_deg).astype(int) % n_a
    n_in = np.maximum(np.round((span[i, j] + 2 * pad) / p.step_deg).astype(int), 1)
    inside = (cs[k0 + n_in + 1] - cs[k0]) / (n_in + 1)
    outside = (cs[-1] / 2 - (cs[k0 + n_in + 1] - cs[k0])) / np.maximum(n_a - n_in - 1, 1)
    # The pair's arc must stand out about as well as the best arc of its sweep
    # anywhere: a pair in a quiet part of the dial is two stray peaks.
    n_box = int(round((sweep + 2 * pad) / p.step_deg))
    box_in = (cs[np.arange(n_a) + n_box] - cs[np.arange(n_a)]) / n_box
    best = float(np.max(box_in - (cs[-1] / 2 - box_in * n_box) / (n_a - n_box)))
    score = inside - outside
    good = score >= p.min_arc_score * best
    if not good.any():
        return f"the marks spanning the registered sweep {sweep:.1f}° are not where the scale stands out"
    b = int(np.flatnonzero(good)[np.argmax(score[good])])
    # Another pair, well round the dial, whose arc stands out as well: which is the
    # scale cannot be told (sparse marks, a quiet stretch inside the arc).
    apart = circular_distance_deg(pos[i], pos[i[b]]) > 2 * p.end_search_deg
    if np.any(good & apart & (score >= p.max_second_arc * score[b])):
        return f"two arcs of the registered sweep {sweep:.1f}° stand out as well"
    contrast = inside / np.maximum(outside, 1e-6)
    return (float(pos[i[b]]), float(pos[i[b]] + span[i[b], j[b]])), float(contrast[b])


def needle_profile(P: np.ndarray, rho: np.ndarray, tick_r: float, p: RefineParams) -> np.ndarray | None:
    """How much each angle of the unwrapped frame stands out from the face about
    it (its ring's median over ``needle_face_deg``) over ``needle_cover`` of
    ``needle_inner`` to 75 % of the tick radius (the needle the whole way, not a
    digit or a printed arrow; the counterweight ends before), (n_a,); None when
    that band is too thin."""
    nb = (rho >= p.needle_inner * tick_r) & (rho <= 0.75 * tick_r)
    if nb.sum() < 3:
        return None
    Q = P[:, nb]
    d = fine_structure(Q, int(round(p.needle_face_deg / p.step_deg)) | 1, stride=8)
    return circ_smooth(np.percentile(d, 100.0 * (1.0 - p.needle_cover), axis=1), 2)


def find_needle_in_band(
    line: np.ndarray | None, angles: np.ndarray, p: RefineParams
) -> tuple[tuple[float, float] | None, Refinement | None]:
    """(angle, contrast) of the needle in its :func:`needle_profile`, or the failure."""
    n_a = len(angles)
    if line is None:
        return None, failed("no_needle", "tick band too close to the centre")
    floor = float(np.median(line))
    spread = float(np.median(np.abs(line - floor))) + 1e-3
    kn = int(np.argmax(line))
    stands_out = float(line[kn] - floor)
    n_contrast = stands_out / spread
    if n_contrast < p.min_needle_contrast:
        return None, failed("no_needle", f"needle contrast {n_contrast:.1f}")
    if stands_out < p.min_needle_step:
        return None, failed("no_needle", f"the strongest line stands {stands_out:.1f} grey levels out")
    # The strongest other line: a separate local maximum outside the needle's own lobe.
    lobe = np.zeros(n_a, dtype=bool)
    for step in (1, -1):
        i = kn
        while not lobe[(i + step) % n_a] and line[(i + step) % n_a] <= line[i % n_a]:
            i += step
            lobe[i % n_a] = True
    lobe |= circular_distance_deg(angles, angles[kn]) < 8.0
    is_max = (line >= np.roll(line, 1)) & (line >= np.roll(line, -1)) & ~lobe
    second = float(line[is_max].max() - floor) / max(stands_out, 1e-6) if is_max.any() else 0.0
    if second > p.max_second_needle:
        k2 = int(np.flatnonzero(is_max)[np.argmax(line[is_max])])
        detail = (
            f"a second line {second:.2f} as strong, {cw_delta_deg(angles[kn], angles[k2]):.0f}° clockwise"
        )
        return (float(angles[kn]), n_contrast), failed("ambiguous_needle", detail, needle_contrast=n_contrast)
    return (float(angles[kn]), n_contrast), None


NEEDLE_MASK_DEG = 5.0
"""How far each side of the needle (and of its tail) :func:`needle_mask` may reach."""


def needle_mask(line: np.ndarray, angles: np.ndarray, needle_deg: float) -> np.ndarray:
    """The angles the needle (and its tail, where that reaches out as far) covers,
    where the marks cannot be seen: its lobe in the needle profile ``line``
    (:func:`needle_profile`), 1 to 5° each side."""
    floor = float(np.median(line))
    d = circular_distance_deg(angles, needle_deg)
    kn = int(np.argmin(d))
    half = line[kn] - floor
    mask = np.zeros(len(angles), dtype=bool)
    for centre in (needle_deg, needle_deg + 180.0):
        dc = circular_distance_deg(angles, centre)
        near = dc < NEEDLE_MASK_DEG
        strong = near & (line - floor > 0.5 * half)
        if centre != needle_deg and not strong.any():
            continue  # the tail ends before the needle band: nothing hidden there
        w = float(dc[strong].max()) if strong.any() else 0.0
        mask |= dc <= float(np.clip(w + 1.0, 1.0, NEEDLE_MASK_DEG))
    return mask


def finish(f: Frame, gray: np.ndarray, layout, p: RefineParams) -> Refinement:
    G = f.G
    marks = to_image(
        G, np.array([layout.start_deg, layout.mid_deg, layout.end_deg]) + f.rot, np.full(3, f.tick_r)
    )
    tip = to_image(G, np.array([f.needle_deg]), np.array([f.tip_r]))
    centre = pivot(gray, G, f.needle_deg, f.tick_r, p, f.centre_known)
    xy = np.vstack([marks, centre[None, :], tip])
    r_px = float(np.median(np.linalg.norm(marks - centre, axis=1)))
    if r_px < p.min_tick_radius_px:
        return failed("too_small", f"tick arc radius {r_px:.0f} px")
    return Refinement("refined", xy, "", arc_contrast=f.contrast, needle_contrast=f.needle_contrast)


def pivot(
    gray: np.ndarray, G: np.ndarray, needle_deg: float, tick_r: float, p: RefineParams, known: bool = False
) -> np.ndarray:
    """The centre (image): the frame's, moved across onto the needle's own line
    where it can be followed (the pivot is on the needle; the one error of a
    ring's centre that the needle's angle feels most), unless ``known`` (the
    hub's: on five sets the medians 0.18-0.26 -> 0.16-0.26 % FS left so)."""
    centre = to_image(G, np.array([0.0]), np.array([0.0]))[0]
    if not known:
        line = needle_line(gray, G, needle_deg, tick_r)
        if line is not None:
            offset, _ = line
            a = np.radians(needle_deg)
            frame_c = offset * np.array([np.cos(a), np.sin(a)])  # across the needle
            q = G @ np.array([frame_c[0], frame_c[1], 1.0])
            centre = q[:2] / q[2]
    return centre
