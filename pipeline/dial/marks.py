"""The scale marks: the tick band, where the marks' lines meet (the image of the centre),
the ellipse through their outer ends, their peaks round the dial, and the view in
which they are evenly spaced."""

from __future__ import annotations

import cv2
import numpy as np

from ..geometry import circular_distance_deg
from .frames import ellipse_radius, frame_from_centre, to_image, to_image_xy
from .params import Polar, RefineParams


def tick_band(hp: np.ndarray, rho: np.ndarray, p: RefineParams) -> tuple[slice, int]:
    """The tick band of an unwrapped frame's fine structure (n_a, n_rho) at radii
    ``rho`` (of the ring's): the rows with the most of it inside the ring (the
    marks are printed on the face; outside it are the bezel and the scene), and
    the row of its outer edge (the tick arc).  A rim's edge just inside the ring
    can still win over faint or sparse marks; the rows standing out most above
    their own median avoid that on synthetic dials, but take the numerals inside
    dense minor marks for the band on a real one (``static/samples/real-1.jpg``),
    so the mean stays.  (With the true tick radius instead, three development
    sets read no more: the band is not what refuses most dials now.)"""
    n_rho = hp.shape[1]
    row_energy = hp.mean(axis=0)
    win = max(3, n_rho // 10)
    band_energy = np.convolve(row_energy, np.ones(win) / win, mode="same")
    top = max(win // 2 + 1, min(n_rho - win // 2, int(np.searchsorted(rho, p.max_band_rho))))
    j0 = int(np.argmax(band_energy[win // 2 : top])) + win // 2
    band = slice(max(0, j0 - win // 2), min(n_rho, j0 + win // 2 + 1))
    outer = j0
    last = min(n_rho, int(np.searchsorted(rho, p.max_arc_rho)))
    while outer + 1 < last and row_energy[outer + 1] > 0.5 * row_energy[j0]:
        outer += 1
    return band, outer


def tick_centre(pol: Polar, p: RefineParams) -> tuple[np.ndarray, int, np.ndarray] | None:
    """The image of the dial's centre where the tick marks' lines meet, how many
    agree, and those marks' outer ends (M, 2) (image), or None.  Every mark of
    the scale is radial on the face, and lines stay lines under any view, so the
    marks' lines meet at the image of the centre exactly, where a ring's ellipse
    centre is off by the perspective."""
    lines = _mark_lines(pol, p)
    if lines is None:
        return None
    N, b, wt, ends = lines
    c_frame = to_image(pol.G, [0.0], [0.0])[0]
    radius = float(np.median(np.linalg.norm(to_image(pol.G, [0.0, 90.0], [1.0, 1.0]) - c_frame, axis=1)))
    x = _where_lines_meet(N, b, wt, radius, p.seed)
    if x is None:
        return None
    agree = np.abs(N @ x - b) < 2 * max(0.02 * radius, 0.5)
    return x, int(agree.sum()), ends[agree]


def _mark_lines(pol: Polar, p: RefineParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The tick marks' lines (image) as unit normals (M, 2) and offsets (M,) (``n · x =
    b``), their weights (the surer a mark's direction, the more it counts) and their
    outer ends (M, 2); None when fewer than 8 straight, radial marks are seen."""
    G, angles, rho, hp = pol.G, pol.angles, pol.rho, pol.hp
    band, outer = tick_band(hp, rho, p)
    rows = np.arange(band.start, min(len(rho) - 1, max(outer, band.stop - 1) + 4) + 1)
    if len(rows) < 4:
        return None
    e = hp[:, band].mean(axis=1)
    level = max(0.35 * float(np.percentile(e, 90)), 0.25 * float(np.percentile(e, 99)))
    peaks = np.flatnonzero((e >= np.roll(e, 1)) & (e > np.roll(e, -1)) & (e > level))
    if len(peaks) < 8:
        return None
    w = max(1, int(round(1.5 / p.step_deg)))
    n_a = len(angles)
    offs = np.arange(-w, w + 1)
    idx = (peaks[:, None, None] + offs[None, None, :]) % n_a  # (K, 1, 2w+1)
    win = hp[idx, rows[None, :, None]]  # (K, n_rows, 2w+1)
    top = win.max(axis=2)
    # Each row's mark position: the centroid of its upper half (a wide mark's
    # top is flat, where the maximum alone would wander).
    above = np.clip(win - 0.5 * top[..., None], 0.0, None)
    pos = (above * offs).sum(axis=2) / np.maximum(above.sum(axis=2), 1e-9)
    edge = (win[..., 0] > 0.5 * top) | (win[..., -1] > 0.5 * top)  # not inside the window
    floor = np.median(hp[:, rows], axis=0)[None, :]
    strong = ~edge & (top > 0.5 * top.max(axis=1, keepdims=True)) & (top > 4.0 * floor + 1.0)
    ang = angles[peaks][:, None] + pos * p.step_deg  # (K, n_rows)
    normals, offsets, weights, ends = [], [], [], []
    c_frame = to_image(G, [0.0], [0.0])[0]
    for t in range(len(peaks)):
        m = strong[t]
        if m.sum() < 4:
            continue
        j = int(np.flatnonzero(m)[-1])
        if j + 1 >= len(rows):
            continue  # runs out of the rows looked at: its outer end is not seen
        q = to_image(G, ang[t, m], rho[rows[m]])
        mu = q.mean(axis=0)
        _, sv, vt = np.linalg.svd(q - mu, full_matrices=False)
        length, rms = sv[0] * np.sqrt(12.0 / m.sum()), sv[1] / np.sqrt(m.sum())
        if length < 3.0 or rms > 1.0:
            continue  # too short, or not straight: not a mark
        d = vt[0]
        radial = mu - c_frame
        if abs(d @ radial) < 0.7 * np.linalg.norm(radial):  # far from radial (a digit's stroke)
            continue
        n = np.array([-d[1], d[0]])
        normals.append(n)
        offsets.append(n @ mu)
        weights.append((length / (rms + 0.3)) ** 2)  # the surer its direction, the more it counts
        # Its outer end: where it falls to half its height, between rows.
        half = 0.5 * top[t].max()
        f = (top[t, j] - half) / max(top[t, j] - top[t, j + 1], 1e-9)
        r_end = rho[rows[j]] + np.clip(f, 0.0, 1.0) * (rho[rows[j + 1]] - rho[rows[j]])
        ends.append(to_image(G, [ang[t, j]], [r_end])[0])
    if len(normals) < 8:
        return None
    return np.array(normals), np.array(offsets), np.array(weights), np.array(ends)


def _where_lines_meet(
    N: np.ndarray, b: np.ndarray, wt: np.ndarray, radius: float, seed: int
) -> np.ndarray | None:
    """Where most of the lines (``N``, ``b``, weights ``wt``) meet (2,), or None when
    they come from too few directions."""
    # Where most lines meet: the best of the pairwise crossings, then a robust fit
    # that narrows its scale (a narrow one from the start stays near its start).
    rng = np.random.default_rng(seed)
    i, j = rng.integers(0, len(N), (2, 200))
    det = N[i, 0] * N[j, 1] - N[i, 1] * N[j, 0]
    keep = np.abs(det) > 0.3
    if not keep.any():
        return None
    i, j, det = i[keep], j[keep], det[keep]
    xs = np.stack([(b[i] * N[j, 1] - b[j] * N[i, 1]) / det, (N[i, 0] * b[j] - N[j, 0] * b[i]) / det], axis=1)
    tol = 0.03 * radius
    votes = ((np.abs(xs @ N.T - b[None, :]) < tol) * wt[None, :]).sum(axis=1)
    x = xs[int(np.argmax(votes))]
    for s_ in (0.08, 0.04, 0.02, 0.02, 0.02):
        scale = max(s_ * radius, 0.5)
        res = N @ x - b
        ww = wt / (1.0 + (res / scale) ** 2)  # Cauchy: digits' lines count little
        A = (N * ww[:, None]).T @ N
        if np.linalg.eigvalsh(A)[0] < 0.05 * np.trace(A):
            return None  # the lines come from too few directions
        x = np.linalg.solve(A, (N * ww[:, None]).T @ b)
    return x


def tick_arc(ends: np.ndarray, centre: np.ndarray, G: np.ndarray, p: RefineParams, min_arc_deg: float = 0.0):
    """The ellipse through the marks' outer ends (image), or None when they are too
    few, cover too little of the dial (``min_tick_arc_deg``, or ``min_arc_deg``
    where more), or do not lie on one ellipse."""
    if len(ends) < p.min_tick_ends:
        return None
    Gi = np.linalg.inv(G)
    q = np.column_stack([ends, np.ones(len(ends))]) @ Gi.T
    f = q[:, :2] / q[:, 2:3]
    g = Gi @ np.array([centre[0], centre[1], 1.0])
    a = np.sort(np.degrees(np.arctan2(f[:, 0] - g[0] / g[2], -(f[:, 1] - g[1] / g[2]))) % 360.0)
    gaps = np.diff(np.concatenate([a, [a[0] + 360.0]]))
    if 360.0 - gaps.max() < max(p.min_tick_arc_deg, min_arc_deg):
        return None
    pts = ends.astype(np.float32)
    for tol in (0.06, 0.02, 0.02):  # a digit's end or a long mark's fits loosely: refit without
        ell = cv2.fitEllipseDirect(pts)
        if not np.all(np.isfinite(ell[1])) or min(ell[1]) <= 1:
            return None
        r = ellipse_radius(pts.astype(np.float64), ell)
        keep = np.abs(r - np.median(r)) < tol
        if keep.sum() < p.min_tick_ends:
            return None
        pts = pts[keep]
    ell = cv2.fitEllipseDirect(pts)
    if not np.all(np.isfinite(ell[1])) or min(ell[1]) <= 1:
        return None
    return ell


def mark_peaks(e: np.ndarray, angles: np.ndarray, p: RefineParams) -> tuple[np.ndarray, np.ndarray, float]:
    """The clear marks in the band's angular energy ``e``: its peaks over 0.35 of
    its 90th percentile, their angles placed between samples (a parabola through
    the peak and its neighbours), their heights, and that percentile."""
    n_a = len(angles)
    level = float(np.percentile(e, 90))
    idx = np.flatnonzero((e >= np.roll(e, 1)) & (e > np.roll(e, -1)) & (e > 0.35 * level))
    v0, v1, v2 = e[(idx - 1) % n_a], e[idx], e[(idx + 1) % n_a]
    den = v0 - 2 * v1 + v2
    pos = angles[idx] + np.where(den < 0, 0.5 * (v0 - v2) / np.where(den < 0, den, -1.0), 0.0) * p.step_deg
    return pos, v1, level


def regular_view(pol: Polar, p: RefineParams) -> np.ndarray | None:
    """The frame, from the same ring's conic as ``pol``'s, whose centre makes the
    scale's marks most evenly spaced, where they then are (``regular_cv``), or None.

    The marks are the clear peaks of the band's angular energy, a peak within 0.4
    of the marks' spacing of a higher one dropped (noise on one mark).  Each pair
    of neighbours one to four spacings apart (a mark hidden, or too faint to
    peak) measures the spacing, the marks taken at the band's middle radius.  A
    view whose centre is off stretches the spacings on one side of the dial and
    shrinks them on the other; Gauss-Newton on the image of the centre (two
    unknowns; the conic fixes the rest of the view), the pairs far off the rest
    weighted down (a numeral, the needle, a mark counted once too often), evens
    them out, the steps between neighbours counted again in each round's view.
    Spread is measured robustly (1.4826 × the median absolute deviation of the
    spacings over their median).  Marks that are not evenly spaced (a non-linear
    scale, two scales in one band, numerals) stay uneven in every view and are
    left as they were."""
    marks = _clear_marks(pol, p)
    if marks is None:
        return None
    x, y = marks
    Gi = np.linalg.inv(pol.G)
    C = Gi.T @ np.diag([1.0, 1.0, -1.0]) @ Gi  # the ring: the frame's unit circle
    q = _even_out(lambda q: _gaps(pol.G, C, x, y, q), p)
    if q is None:
        return None
    c = pol.G @ np.array([q[0], q[1], 1.0])
    return frame_from_centre(C, c[:2] / c[2])


def _clear_marks(pol: Polar, p: RefineParams) -> tuple[np.ndarray, np.ndarray] | None:
    """Image (x, y) of the band's clear mark peaks at its middle radius, a peak within
    0.4 of the spacing of a higher one dropped; None when too few are left."""
    band, _ = tick_band(pol.hp, pol.rho, p)
    pos, h, _ = mark_peaks(pol.hp[:, band].mean(axis=1), pol.angles, p)
    if len(pos) <= p.regular_min_pairs:
        return None
    for _ in range(2):
        d = (np.roll(pos, -1) - pos) % 360.0
        close = np.flatnonzero(d < 0.4 * float(np.median(d)))
        if len(close) == 0:
            break
        right = (close + 1) % len(pos)
        keep = np.ones(len(pos), bool)
        keep[np.where(h[close] >= h[right], right, close)] = False
        pos, h = pos[keep], h[keep]
    if len(pos) <= p.regular_min_pairs:
        return None
    return to_image_xy(pol.G, pos, np.full(len(pos), float(pol.rho[(band.start + band.stop - 1) // 2])))


def _gaps(G0: np.ndarray, C: np.ndarray, x: np.ndarray, y: np.ndarray, q: np.ndarray):
    """The neighbouring marks' (x, y) angles apart (degrees) in the frame centred on
    ``q`` (frame coordinates of ``G0``), or None.  That frame up to a rotation (all
    the angles apart need; :func:`frame_from_centre` builds it whole): the centre's
    polar to the ring ``C`` sent to infinity, then the ring made round by a
    Cholesky factor of its shape."""
    c = G0 @ np.array([q[0], q[1], 1.0])
    c = np.array([c[0] / c[2], c[1] / c[2], 1.0])
    line = C @ c
    if abs(line[2]) < 1e-12:
        return None
    line = line / line[2]
    inv = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-line[0], -line[1], 1.0]])
    A = (inv.T @ C @ inv)[:2, :2]
    if A[0, 0] < 0:
        A = -A
    det = A[0, 0] * A[1, 1] - A[0, 1] ** 2
    if A[0, 0] <= 0 or det <= 0:
        return None
    den = line[0] * x + line[1] * y + 1.0
    dc = line @ c
    dx, dy = x / den - c[0] / dc, y / den - c[1] / dc
    sa = np.sqrt(A[0, 0])
    th = np.degrees(np.arctan2(sa * dx + A[0, 1] / sa * dy, np.sqrt(det) / sa * dy))
    nxt = (np.arange(len(x)) + 1) % len(x)
    return circular_distance_deg(th[nxt], th)


def _count_steps(d: np.ndarray, min_pairs: int):
    """Which neighbours are whole spacings apart, and how many; or None."""
    base = float(np.median(d))
    for _ in range(2):
        n = np.round(d / base)
        pair = (n >= 1) & (n <= 4) & (np.abs(d / base - n) < 0.25)
        if pair.sum() < min_pairs:
            return None
        base = float(np.median(d[pair] / n[pair]))
    return pair, n


def _spread(d: np.ndarray, pair: np.ndarray, n: np.ndarray) -> np.ndarray:
    s = d[pair] / n[pair]
    return s / np.median(s) - 1.0


def _mad(r: np.ndarray) -> float:
    return 1.4826 * float(np.median(np.abs(r)))


def _even_out(gaps, p: RefineParams) -> np.ndarray | None:
    """The frame centre ``q`` (2,) that evens out the spacings ``gaps(q)`` gives, by
    Gauss-Newton with the pairs far off the rest weighted down; None when the marks
    do not get even (``regular_cv``) or much more even than at the start."""
    q, eps = np.zeros(2), 0.003
    d = gaps(q)
    counted = None if d is None else _count_steps(d, p.regular_min_pairs)
    if counted is None:
        return None
    before = _mad(_spread(d, *counted))
    for _ in range(3):
        # Gauss-Newton with the Jacobian of the round's start (it hardly changes
        # over a round's steps), the steps between neighbours counted again after.
        r = _spread(d, *counted)
        J = np.empty((len(r), 2))
        for k in range(2):
            dk = gaps(q + eps * np.eye(2)[k])
            if dk is None:
                return None
            J[:, k] = (_spread(dk, *counted) - r) / eps
        for _ in range(4):
            w = np.sqrt(np.minimum(1.0, 2.0 * max(_mad(r), 1e-3) / np.maximum(np.abs(r), 1e-12)))
            step = np.linalg.lstsq(J * w[:, None], -r * w, rcond=None)[0]
            q = q + step
            if np.linalg.norm(q) > p.max_tick_shift:
                return None
            d = gaps(q)
            if d is None:
                return None
            r = _spread(d, *counted)
            if np.linalg.norm(step) < 1e-4:
                break
        counted = _count_steps(d, p.regular_min_pairs)
        if counted is None:
            return None
        after = _mad(_spread(d, *counted))
        if after > 2 * p.regular_cv:
            return None  # far from even after a round: it will not get there (three dev sets: none did)
    if after > p.regular_cv or after > p.regular_gain * before:
        return None
    return q
