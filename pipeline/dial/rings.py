"""Step 1a, the ring: radial intensity steps on rays from the model's centre and edge
contours, the ellipse RANSAC finds on most rays, a second ring for the perspective."""

from __future__ import annotations

import cv2
import numpy as np

from .frames import ellipse_radius, sample_at
from .params import RefineParams


def ring_steps(gray: np.ndarray, c: np.ndarray, r0: float, p: RefineParams) -> np.ndarray:
    """(K, S, 2): the S strongest radial steps on each of K rays (image xy), NaN if none."""
    a = np.radians(np.arange(p.n_rays) * 360.0 / p.n_rays)[:, None]
    n_r = int(np.clip(r0 * (p.outer_frac - p.inner_frac), 24, 160))
    rho = np.linspace(p.inner_frac * r0, p.outer_frac * r0, n_r)[None, :]
    x, y = c[0] + rho * np.sin(a), c[1] - rho * np.cos(a)
    prof = sample_at(gray, x, y)
    grad = np.abs(np.gradient(prof, axis=1))
    peak = np.zeros_like(grad)
    inner = (grad[:, 1:-1] >= grad[:, :-2]) & (grad[:, 1:-1] > grad[:, 2:]) & (grad[:, 1:-1] > 8.0)
    peak[:, 1:-1] = np.where(inner, grad[:, 1:-1], 0.0)
    best = np.argsort(-peak, axis=1, kind="stable")[:, : p.steps_per_ray]  # (K, S)
    rows = np.arange(p.n_rays)[:, None]
    out = np.stack([x[rows, best], y[rows, best]], axis=-1)
    out[peak[rows, best] <= 0] = np.nan
    return out


def ring_support(steps: np.ndarray, ell, tol: float) -> float:
    """Fraction of rays (rows of ``steps`` (K, S, 2), NaN where none) with a step on ``ell``."""
    return float(support_many(steps, [ell], tol)[0])


def contour_ellipses(gray: np.ndarray, c0: np.ndarray, r0: float) -> list:
    """Ellipses fitted to the long edge contours around the dial (image coordinates):
    rims and bezels are long closed edges, which random samples of steps rarely hit."""
    h, w = gray.shape[:2]
    x0, y0 = int(max(0, c0[0] - 1.3 * r0)), int(max(0, c0[1] - 1.3 * r0))
    x1, y1 = int(min(w, c0[0] + 1.3 * r0)), int(min(h, c0[1] + 1.3 * r0))
    if x1 - x0 < 8 or y1 - y0 < 8:
        return []
    crop = gray[y0:y1, x0:x1]
    s = min(1.0, 200.0 / max(crop.shape))
    if s < 1.0:
        crop = cv2.resize(crop, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    edges = cv2.Canny(np.clip(crop, 0, 255).astype(np.uint8), 30, 90)
    contours, _ = cv2.findContours(edges, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    out = []
    for cnt in contours:
        if len(cnt) < 20:
            continue
        (cx, cy), (ew, eh), ang = cv2.fitEllipse(cnt)
        if not (np.isfinite(ew) and np.isfinite(eh)) or min(ew, eh) <= 1:
            continue
        out.append(((cx / s + x0, cy / s + y0), (ew / s, eh / s), ang))
    return out


def second_ring(steps: np.ndarray, ell, p: RefineParams, contours: list, c0: np.ndarray, r0: float):
    """A second ring of the dial (for perspective), well apart from ``ell`` in size, or None."""
    r1 = 0.5 * max(ell[1])
    flat = steps.reshape(-1, 2)
    ok = np.all(np.isfinite(flat), axis=1)
    off = np.ones(len(flat), dtype=bool)
    off[ok] = np.abs(ellipse_radius(flat[ok], ell) - 1.0) > 2 * p.ring_tolerance
    rest = np.where(off[:, None], flat, np.nan).reshape(steps.shape)

    def apart(e) -> bool:
        ratio = 0.5 * max(e[1]) / r1
        return not (1 / p.min_ring_ratio > ratio > p.min_ring_ratio)

    fit = fit_ring(rest, p, [e for e in contours if apart(e)], c0, r0, accept=apart)
    if fit is None or fit[1] < p.min_second_ring_support or not apart(fit[0]):
        return None
    return fit[0]


def plausible_ring(ell, c0: np.ndarray, r0: float, p: RefineParams) -> bool:
    """A dial ring for this detection: round enough, about its centre, its size."""
    (cx, cy), (w, h), _ = ell
    ring_r = 0.5 * max(w, h)
    return (
        min(w, h) / max(w, h) >= p.min_axis_ratio
        and np.hypot(cx - c0[0], cy - c0[1]) <= p.max_center_offset * ring_r
        and 0.3 * r0 <= ring_r <= 1.3 * r0
    )


def support_many(steps: np.ndarray, ells: list, tol: float) -> np.ndarray:
    """:func:`ring_support` of each ellipse in ``ells`` at once, (M,)."""
    (cx, cy), (w, h), ang = (np.array(v, dtype=np.float64).T for v in zip(*ells, strict=True))
    t = np.radians(ang)[:, None]
    pts = steps.reshape(-1, 2)
    dx, dy = pts[None, :, 0] - cx[:, None], pts[None, :, 1] - cy[:, None]
    u = dx * np.cos(t) + dy * np.sin(t)
    v = -dx * np.sin(t) + dy * np.cos(t)
    r = np.sqrt((u / (w[:, None] / 2)) ** 2 + (v / (h[:, None] / 2)) ** 2)
    with np.errstate(invalid="ignore"):
        on = (np.abs(r - 1.0) < tol).reshape(len(ells), *steps.shape[:2])
    return on.any(axis=2).mean(axis=1)


DROP_ONE_OF_SIX = np.array([[j for j in range(6) if j != i] for i in range(6)])


ALTERNATE_SIGNS = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])


def ellipses_through(samples: np.ndarray) -> list:
    """The ellipse through each sample's five points, (M, 5, 2), in OpenCV's form
    ((cx, cy), (w, h), angle in degrees); samples whose conic is not a real ellipse
    (a hyperbola, five points on one line) are left out.  All at once, where a
    call of ``cv2.fitEllipseDirect`` per sample costs most of the RANSAC."""
    if len(samples) == 0:
        return []
    mu = samples.mean(axis=1, keepdims=True)
    sc = np.maximum(np.abs(samples - mu).max(axis=(1, 2), keepdims=True), 1e-9)
    q = (samples - mu) / sc  # centred and scaled: a well-conditioned design matrix
    x, y = q[..., 0], q[..., 1]
    D = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=-1)  # (M, 5, 6)
    # The conic's coefficients, D's null vector: its signed 5x5 minors (cofactors).
    minors = np.linalg.det(np.moveaxis(D[:, :, DROP_ONE_OF_SIX], 2, 1))  # (M, 6)
    A, B, C, Dx, Ey, F = np.moveaxis(minors * ALTERNATE_SIGNS, -1, 0)
    M = np.stack([np.stack([A, B / 2], -1), np.stack([B / 2, C], -1)], -2)  # (M, 2, 2)
    ok = 4 * A * C - B * B > 1e-12 * (A * A + C * C)  # an ellipse, not a hyperbola or a line pair
    M, Dx, Ey, F, s_ = M[ok], Dx[ok], Ey[ok], F[ok], sc[ok, 0, 0]
    c = np.linalg.solve(M, -0.5 * np.stack([Dx, Ey], -1)[..., None])[..., 0]  # (K, 2)
    f = F + 0.5 * (Dx * c[:, 0] + Ey * c[:, 1])
    lam, vec = np.linalg.eigh(M)
    semi = -f[:, None] / lam
    real = np.all(semi > 0, axis=1)  # not an imaginary ellipse
    ax = 2.0 * np.sqrt(np.where(real[:, None], semi, 1.0)) * s_[:, None]
    ang = np.degrees(np.arctan2(vec[:, 1, 0], vec[:, 0, 0]))
    ctr = c * s_[:, None] + mu[ok, 0]
    keep = real & (ax.min(axis=1) > 1)
    return [
        ((float(ctr[k, 0]), float(ctr[k, 1])), (float(ax[k, 0]), float(ax[k, 1])), float(ang[k]))
        for k in np.flatnonzero(keep)
    ]


def fit_ring(
    steps: np.ndarray, p: RefineParams, hypotheses: list, c0: np.ndarray, r0: float, accept=lambda e: True
):
    """The plausible ellipse (from ``hypotheses`` or RANSAC over steps on distinct
    rays) on which most rays have a step, refitted to those steps; (ellipse,
    support), or None when no plausible ellipse was found."""
    rng = np.random.default_rng(p.seed)
    n_rays = steps.shape[0]
    flat = steps.reshape(-1, 2)
    ray_of = np.repeat(np.arange(n_rays), steps.shape[1])
    ok = np.all(np.isfinite(flat), axis=1)
    pts, rays = flat[ok], ray_of[ok]
    if len(np.unique(rays)) < 8:
        return None
    tol = p.ring_tolerance
    cands = [e for e in hypotheses if plausible_ring(e, c0, r0, p) and accept(e)]
    # Samples of five steps on five different rays, drawn all at once, and the
    # ellipse through each sample's five points.
    draws = rng.integers(0, len(pts), (p.ransac_iters, 5))
    distinct = np.all(np.diff(np.sort(rays[draws], axis=1), axis=1) > 0, axis=1)
    for ell in ellipses_through(pts[draws[distinct]]):
        if plausible_ring(ell, c0, r0, p) and accept(ell):
            cands.append(ell)
    if not cands:
        return None
    support = support_many(steps, cands, tol)
    k = int(np.argmax(support))
    best, best_support = cands[k], float(support[k])
    inl = np.abs(ellipse_radius(pts, best) - 1.0) < tol
    if inl.sum() >= 6:
        refit = cv2.fitEllipseDirect(pts[inl].astype(np.float32))
        if np.all(np.isfinite(refit[1])) and min(refit[1]) > 1 and plausible_ring(refit, c0, r0, p):
            support = ring_support(steps, refit, tol)
            if support >= best_support:
                best, best_support = refit, support
    return best, best_support
