"""Classical skeleton refinement from the dial itself (beyond the paper).

The keypoint model finds gauges and their centres well long before it places the
scale marks and the needle tip well (see static/models/MODEL_CARD.md).  For a
gauge type with a registered layout the marks need not come from the model at
all: the layout fixes their angles on the face, so what is left to find in the
image is the view of the face and its rotation.  This module finds both from
the printed dial, starting from the model's box and centre:

1. **The view.**  Rays from the model's centre; on each, the strongest radial
   intensity steps (bezel, face rim, tick ends).  Concentric circles on the
   dial plane are concentric ellipses of one shape in the image under an affine
   camera, so any one ring that RANSAC (seeded with ellipses fitted to long edge
   contours) finds on most rays gives the view: the map that makes it a circle.
   The view is then taken again from the marks themselves: they are radial on
   the face and lines stay lines, so their lines meet at the image of the centre
   under any view (a ring's ellipse centre is off by the perspective: 10-20 % of
   the radius on close, wide-angle views), and the centre's polar with respect
   to the ellipse through their outer ends (on the face, where a bezel may stand
   proud of it) is the vanishing line.  Used when at least ``min_tick_lines``
   straight marks agree, from enough directions; twice, as the second unwrap
   sees the marks straighter.  Before the marks, the hub (the needle's cap: a
   small disc, whose ellipse's centre is the image of the centre to within its
   size squared; looked for about the ring's centre, then about the model's,
   then about the likeliest disc near the model's centre, where the edges'
   votes along their gradients meet) gives that centre where it is found, and
   its polar with respect to the ring the vanishing line, or with respect to
   the ellipse through the marks' outer ends where those go more than 200°
   round.  Where neither fixes it (dots, short
   marks, no cap), where a second
   ring of a clearly different size is found, the two rings
   give the perspective (the image of the centre is the eigenvector of C1⁻¹C2
   with the distinct eigenvalue, its polar the vanishing line), used when the
   second ring goes most of the way round and the correction is small.  Last,
   where still nothing fixed the centre, the view in which the marks are
   evenly spaced (a view centred off the pivot spreads a linear scale's marks
   on one side and crowds them on the other), where they then are.
2. **Tick band.**  In that frontal frame, each pixel's difference from the
   median of its ring over 8° (the face behind narrow marks); the rings inside
   the ring found with the most of it are the tick band, its outer edge the
   tick arc.
3. **Needle.**  The ray, inside the tick band, whose pixels differ most
   consistently from the face about them (their ring's median over 30°: a glare
   streak or a shaded face is broad) over 80 % of its band (a line the whole
   way, not a digit or a printed arrow).
   The counterweight ends near the hub, so a band from 30 to 75 % of the tick
   radius sees only the needle proper.  A second line nearly as strong: ambiguous.
4. **Scale rotation.**  The band's angular energy peaks at every mark (the
   needle masked over its own width, the tail where it reaches that far out).
   Of the pairs of clear marks that span the registered sweep (within 4° or
   2 % of it), with no clear mark within 15° beyond either end (they are the
   outermost; nor the needle, which may hide one; a needle at rest on an end
   mark stands in for the mark it hides) and whose arc, the end marks
   included, stands out from the gap nearly as well as the best
   arc of that sweep anywhere (not two stray peaks in a quiet part of the
   dial), the one that stands out most is the first and the last mark; its
   bisector fixes the face's rotation.
5. **Centre.**  The pivot lies on the needle: the centre is moved across onto
   the needle's own line (followed across its length), the error of a ring's
   centre that the needle angle feels most.

The marks are then placed at the layout's angles on the tick arc and the tip at
the needle's end, all mapped back to the image.  The reader validates that
skeleton like any other (and refines the needle again to a fraction of a
degree).  Each step checks itself and says why it gave up:

- ``no_layout``: the spec has no registered layout (nothing fixes the marks);
- ``too_small``: the dial is under ``min_radius_px``, or its tick arc under
  ``min_tick_radius_px`` (marks a few pixels apart cannot be told apart);
- ``no_dial_edge``: no round ring about the model's centre on enough rays;
- ``no_scale_arc``: no pair of outermost clear marks spans the registered
  sweep, or their arc does not stand out from the gap (a blank or cluttered
  face, end marks under a coloured band, the wrong type, a view not fixed);
- ``no_needle`` / ``ambiguous_needle``: no clear line, or two.

Limits (measured in ``gauge bench model``, see static/models/MODEL_CARD.md):
small dials whose marks are a few pixels (no arc stands out); scales of dots or
sparse marks, and coloured bands over the end marks; text in the gap as strong as the ticks;
printing lined up like a needle (on small dials the brand text and a logo over
the centre, beside a faint needle).  A refined
gauge carries the view found (``Refinement.view``): what a 180° layout, whose
start, centre and end are on one line, needs from the dial to be read.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import cv2
import numpy as np

from .geometry import circular_distance_deg, cw_delta_deg
from .schema import GaugeSpec

Status = Literal[
    "refined", "no_layout", "too_small", "no_dial_edge", "no_scale_arc", "no_needle", "ambiguous_needle"
]


@dataclass(frozen=True)
class RefineParams:
    n_rays: int = 180
    inner_frac: float = 0.35
    """Ring search from this fraction of the box half-size..."""
    outer_frac: float = 1.3
    """...to this one."""
    ransac_iters: int = 100
    steps_per_ray: int = 3
    ring_tolerance: float = 0.03
    """A step is on a ring when its normalized radius is within this of 1."""
    min_ray_support: float = 0.45
    """Fraction of rays that must have a step on the ring."""
    max_center_offset: float = 0.3
    """Ellipse centre to model centre, over the ring radius."""
    min_axis_ratio: float = 0.35
    """Minor over major axis (about cos 70°)."""
    min_radius_px: float = 12.0
    min_tick_radius_px: float = 24.0
    """The tick arc found must be this large (pixels, from the centre): on smaller
    dials a mark's neighbour is a few pixels off and the pair found is often one
    mark out.  Over six sets (2115 gauges, two with needles at rest): no floor
    read 721 with 8 confidently wrong, 20 px 718 / 8, 24 px 699 / 7, 28 px
    666 / 7, 32 px 627 / 7."""
    min_arc_contrast: float = 2.0
    """Mean angular energy over the scale arc over that over the gap."""
    end_pad_deg: float = 1.5
    """A pair's arc reaches this far past the centres of its end marks (the end
    marks belong to the scale: without it half of each counts as the gap, and a
    box a mark's width off scores higher than the true pair).  Over six sets
    (2115 gauges, two with needles at rest) 0° read 531 with 5 confidently wrong,
    1° 683 / 6, 1.5° 699 / 7, 2° 702 / 7 (before this and the band inside the
    ring, the floor and the needle's check: 529 / 6)."""
    max_second_arc: float = 0.8
    """A second pair of end marks whose arc stands out this much of the first's: ambiguous."""
    min_arc_score: float = 0.9
    """The end marks' arc must stand out (mean energy inside less outside) this much
    of the best arc of the registered sweep anywhere round the dial."""
    min_needle_contrast: float = 4.0
    """Needle peak over the robust spread of the needle profile."""
    min_needle_step: float = 3.0
    """...and it must stand this many grey levels out of its rings (the contrast
    above is relative: on a face with nothing else in the needle's band any speck
    is thousands of spreads out).  Over six sets (2115 gauges) 0 read 699 with 7
    confidently wrong (one a faint needle invisible in its band, a printed
    triangle 2 levels out taken for it), 3 698 / 6, 6 696 / 6, 10 677 / 6."""
    needle_cover: float = 0.8
    """The needle stands out over this fraction of ``needle_inner`` to 75 % of the tick radius
    (its profile is that quantile): a printed arrow or logo that covers part of
    the band is not taken for it.  Over five sets (1682 gauges) 0.8 read 427 with
    9 confidently wrong, the median (0.5) 412 with 13 (three of the fresh set's six
    were a printed triangle under the mid mark taken for a faint needle)."""
    needle_inner: float = 0.3
    """The needle's band starts this far out (of the tick radius): the needle runs
    in from there, where printing over the centre (a brand name, a logo) stops
    short of it.  Seven development sets (2487 gauges): 0.4 read 938 with 10
    confidently wrong (four of them such printing on 22-41 px dials), 0.35 942 /
    9, 0.3 950 / 8, 0.25 954 / 11, 0.2 949 / 9."""
    needle_face_deg: float = 30.0
    """The needle stands out from the face within this window of its ring (the
    running median), not from the whole ring's: a glare streak, a shadow or a
    shaded face is broad, a needle a few degrees.  Six development sets (2115
    gauges): the whole ring read 698 with 6 confidently wrong (46 of 1069 on three
    of them refused as two needles), 15° 787 / 8, 20° 799 / 8, 30° 789 / 6, 40°
    788 / 9, 60° 769 / 7; real needles (valid split) found 67 -> 77, within 3° of
    the label 55 -> 65 %."""
    max_second_needle: float = 0.7
    step_deg: float = 0.5
    max_band_rho: float = 1.0
    """The tick band's centre lies inside the ring found (of its radius): the marks
    are printed on the face; beyond it are the bezel and the scene."""
    max_arc_rho: float = 1.03
    """...and the tick arc (its outer edge) within this."""
    end_search_deg: float = 15.0
    """No clear mark may lie this close beyond the first or the last (a pair a
    mark or two inside the true ends spans the sweep under a view a few degrees
    off; over five sets, 1682 gauges, 6° read 455 with 10 confidently wrong, 12°
    439 with 7, 15° 435 with 6)..."""
    beyond_frac: float = 0.3
    """...that stands out this much of the end mark it lies beyond (a weaker peak
    beside a strong mark is the filter's ringing or a numeral's stroke, not a mark)."""
    max_sweep_error_deg: float = 4.0
    max_sweep_error_frac: float = 0.02
    """The marks found must span the registered sweep to within the smaller of
    ``max_sweep_error_deg`` and this fraction of it (a narrow scale is read from
    fewer degrees, so the same error in degrees is more of its range).  The view
    found is off by a few degrees round the dial under strong perspective; the
    other checks (outermost pair, arc standing out, no second arc) do most of the
    refusing.  Over five sets (1682 gauges, one of them fresh: bench seeds
    60000/60001), 3° / 1.5 % read 384 with 14 confidently wrong, 4° / 2 % 412
    with 13, 5° / 3 % 443 with 17 (the fresh set alone: 96 / 6, 102 / 6, 105 / 8)."""
    min_ring_ratio: float = 0.93
    """A second ring for the perspective view must differ in radius by this factor."""
    min_second_ring_support: float = 0.7
    """The second ring must go most of the way round: a partial arc (the ticks of a
    narrow scale) fits too loosely, and the two-ring centre amplifies that."""
    max_perspective_shift: float = 0.1
    """The perspective centre may move this far (of the ring radius) from the ellipse's."""
    tick_iters: int = 2
    min_tick_lines: int = 6
    max_tick_shift: float = 0.3
    """The marks' centre may be this far (of the ring radius) from the ring's centre."""
    min_tick_ends: int = 8
    min_tick_arc_deg: float = 120.0
    """The marks' ends must cover this much of the dial to fix the ellipse."""
    hub_inliers: float = 0.4
    """Fraction of rays round the hub that must see its edge, and fit its ellipse."""
    hub_min_step: float = 2.0
    """Grey-level step of the hub's edge (and at least half the rays' median)."""
    hub_fit: float = 0.05
    """Median misfit of the hub's ellipse, in its radii."""
    hub_iters: int = 3
    """Rounds of rays about the last round's hub."""
    hub_first_inliers: float = 0.25
    """``hub_inliers`` for the rounds before the last, which only bring the rays'
    centre onto the hub (from off its centre the rays see its edge unevenly)."""
    hub_polarity: float = 0.9
    """Fraction of the hub's edge that must step the same way (darker or lighter)."""
    hub_votes_half: float = 0.15
    """Half the side of the square about the model's centre the disc is looked for in."""
    hub_arc_deg: float = 200.0
    """The marks' ends must cover more than half the dial for their ellipse to beat
    the ring's (180°: 1030 / 8, but a 180° dial seen closely at 45° reads 1.2 %
    FS off, ``tests/test_refine.py``; 240°: 1021 / 8)."""
    regular_cv: float = 0.03
    """Taken where the spacings vary by at most this (robust coefficient of
    variation; 0.05: 1061 / 9) ..."""
    regular_gain: float = 0.8
    """... and by at most this much of what they varied by before (0.6: the same)."""
    regular_min_pairs: int = 8
    """Neighbouring marks needed (with the search's first, non-robust form: 6 the same,
    12: 1053 / 8 against 1060 / 7)."""
    crop_margin: float = 2.2
    """The dial is looked for within this many box half-sizes of the centre."""
    seed: int = 0


@dataclass(frozen=True)
class Refinement:
    status: Status
    skeleton_xy: np.ndarray | None
    """(5, 2) image pixels, when refined."""
    detail: str = ""
    arc_contrast: float = 0.0
    needle_contrast: float = 0.0
    view: np.ndarray | None = None
    """(3, 3) image pixels -> the dial's frontal plane (tick arc radius 1 about the
    origin), the view the refinement found, when refined."""


def _gray(image: np.ndarray) -> np.ndarray:
    g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return g.astype(np.float32)


def _sample(gray: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return cv2.remap(
        gray, x.astype(np.float32), y.astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )


def _ring_steps(gray: np.ndarray, c: np.ndarray, r0: float, p: RefineParams) -> np.ndarray:
    """(K, S, 2): the S strongest radial steps on each of K rays (image xy), NaN if none."""
    a = np.radians(np.arange(p.n_rays) * 360.0 / p.n_rays)[:, None]
    n_r = int(np.clip(r0 * (p.outer_frac - p.inner_frac), 24, 160))
    rho = np.linspace(p.inner_frac * r0, p.outer_frac * r0, n_r)[None, :]
    x, y = c[0] + rho * np.sin(a), c[1] - rho * np.cos(a)
    prof = _sample(gray, x, y)
    grad = np.abs(np.gradient(prof, axis=1))
    peak = np.zeros_like(grad)
    inner = (grad[:, 1:-1] >= grad[:, :-2]) & (grad[:, 1:-1] > grad[:, 2:]) & (grad[:, 1:-1] > 8.0)
    peak[:, 1:-1] = np.where(inner, grad[:, 1:-1], 0.0)
    best = np.argsort(-peak, axis=1, kind="stable")[:, : p.steps_per_ray]  # (K, S)
    rows = np.arange(p.n_rays)[:, None]
    out = np.stack([x[rows, best], y[rows, best]], axis=-1)
    out[peak[rows, best] <= 0] = np.nan
    return out


def _ellipse_radius(pts: np.ndarray, ell) -> np.ndarray:
    (cx, cy), (w, h), ang = ell
    t = np.radians(ang)
    d = pts - (cx, cy)
    u = d[:, 0] * np.cos(t) + d[:, 1] * np.sin(t)
    v = -d[:, 0] * np.sin(t) + d[:, 1] * np.cos(t)
    return np.sqrt((u / (w / 2)) ** 2 + (v / (h / 2)) ** 2)


def _support(steps: np.ndarray, ell, tol: float) -> float:
    """Fraction of rays (rows of ``steps`` (K, S, 2), NaN where none) with a step on ``ell``."""
    return float(_support_many(steps, [ell], tol)[0])


def _contour_ellipses(gray: np.ndarray, c0: np.ndarray, r0: float) -> list:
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


def _second_ring(steps: np.ndarray, ell, p: RefineParams, contours: list, c0: np.ndarray, r0: float):
    """A second ring of the dial (for perspective), well apart from ``ell`` in size, or None."""
    r1 = 0.5 * max(ell[1])
    flat = steps.reshape(-1, 2)
    ok = np.all(np.isfinite(flat), axis=1)
    off = np.ones(len(flat), dtype=bool)
    off[ok] = np.abs(_ellipse_radius(flat[ok], ell) - 1.0) > 2 * p.ring_tolerance
    rest = np.where(off[:, None], flat, np.nan).reshape(steps.shape)

    def apart(e) -> bool:
        ratio = 0.5 * max(e[1]) / r1
        return not (1 / p.min_ring_ratio > ratio > p.min_ring_ratio)

    fit = _fit_ring(rest, p, [e for e in contours if apart(e)], c0, r0, accept=apart)
    if fit is None or fit[1] < p.min_second_ring_support or not apart(fit[0]):
        return None
    return fit[0]


def _needle_line(gray: np.ndarray, G: np.ndarray, needle_deg: float, tick_r: float):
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
    prof = _sample(gray, q[..., 0], q[..., 1])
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


def _plausible(ell, c0: np.ndarray, r0: float, p: RefineParams) -> bool:
    """A dial ring for this detection: round enough, about its centre, its size."""
    (cx, cy), (w, h), _ = ell
    ring_r = 0.5 * max(w, h)
    return (
        min(w, h) / max(w, h) >= p.min_axis_ratio
        and np.hypot(cx - c0[0], cy - c0[1]) <= p.max_center_offset * ring_r
        and 0.3 * r0 <= ring_r <= 1.3 * r0
    )


def _support_many(steps: np.ndarray, ells: list, tol: float) -> np.ndarray:
    """:func:`_support` of each ellipse in ``ells`` at once, (M,)."""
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


_DROP_ONE_OF_SIX = np.array([[j for j in range(6) if j != i] for i in range(6)])
_ALTERNATE_SIGNS = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])


def _ellipses_through(samples: np.ndarray) -> list:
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
    minors = np.linalg.det(np.moveaxis(D[:, :, _DROP_ONE_OF_SIX], 2, 1))  # (M, 6)
    A, B, C, Dx, Ey, F = np.moveaxis(minors * _ALTERNATE_SIGNS, -1, 0)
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


def _fit_ring(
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
    cands = [e for e in hypotheses if _plausible(e, c0, r0, p) and accept(e)]
    # Samples of five steps on five different rays, drawn all at once, and the
    # ellipse through each sample's five points.
    draws = rng.integers(0, len(pts), (p.ransac_iters, 5))
    distinct = np.all(np.diff(np.sort(rays[draws], axis=1), axis=1) > 0, axis=1)
    for ell in _ellipses_through(pts[draws[distinct]]):
        if _plausible(ell, c0, r0, p) and accept(ell):
            cands.append(ell)
    if not cands:
        return None
    support = _support_many(steps, cands, tol)
    k = int(np.argmax(support))
    best, best_support = cands[k], float(support[k])
    inl = np.abs(_ellipse_radius(pts, best) - 1.0) < tol
    if inl.sum() >= 6:
        refit = cv2.fitEllipseDirect(pts[inl].astype(np.float32))
        if np.all(np.isfinite(refit[1])) and min(refit[1]) > 1 and _plausible(refit, c0, r0, p):
            support = _support(steps, refit, tol)
            if support >= best_support:
                best, best_support = refit, support
    return best, best_support


def _conic(ell) -> np.ndarray:
    """The 3x3 conic matrix of an OpenCV ellipse ((cx, cy), (w, h), angle)."""
    (cx, cy), (w, h), ang = ell
    t = np.radians(ang)
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    A = R @ np.diag([4.0 / w**2, 4.0 / h**2]) @ R.T
    c = np.array([cx, cy])
    C = np.zeros((3, 3))
    C[:2, :2] = A
    C[:2, 2] = C[2, :2] = -A @ c
    C[2, 2] = c @ A @ c - 1.0
    return C


def _affine_frame(ell) -> np.ndarray:
    """Frame (ring radius 1, centre 0) -> image homography that makes ``ell`` the unit circle."""
    (cx, cy), (w, h), ang = ell
    t = np.radians(ang)
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    G = np.eye(3)
    G[:2, :2] = R @ np.diag([w / 2, h / 2])  # orientation kept (det > 0)
    G[:2, 2] = (cx, cy)
    return G


def _ellipse_of(C: np.ndarray):
    """Centre (2,) and the 2x2 shape A ((p - c)^T A (p - c) = 1) of an ellipse conic, or None."""
    A, b = C[:2, :2], C[:2, 2]
    try:
        c = -np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        return None
    k = c @ A @ c - C[2, 2]  # (p - c)^T A (p - c) = k, for any scale of C
    if abs(k) < 1e-300:
        return None
    A = A / k
    if np.any(np.linalg.eigvalsh(A) <= 0):
        return None
    return c, A


def _perspective_frame(ell1, ell2) -> np.ndarray | None:
    """Frame -> image homography from two concentric rings: the image of the centre is
    the eigenvector of C1^-1 C2 with the distinct eigenvalue, and its polar w.r.t. either
    conic is the vanishing line (pole and polar survive projection).  None when the
    pair does not give a plausible view."""
    C1, C2 = _conic(ell1), _conic(ell2)
    vals, vecs = np.linalg.eig(np.linalg.solve(C1, C2))
    if np.max(np.abs(vals.imag)) > 1e-6 * np.max(np.abs(vals)):
        # One real eigenvalue (the centre) and a complex pair.
        i = int(np.argmin(np.abs(vals.imag)))
    else:
        v = vals.real
        d = [abs(v[i] - v[j]) + abs(v[i] - v[k]) for i, j, k in ((0, 1, 2), (1, 0, 2), (2, 0, 1))]
        i = int(np.argmax(d))
    c = vecs[:, i].real
    if abs(c[2]) < 1e-12:
        return None
    return _frame_from_centre(C1, c[:2] / c[2])


def _frame_from_centre(C: np.ndarray, centre: np.ndarray) -> np.ndarray | None:
    """Frame -> image homography from one ring's conic ``C`` and the image of its
    centre: the centre's polar w.r.t. ``C`` is the vanishing line, and with the line
    at infinity the ring is an ellipse about the centre (metric up to rotation)."""
    c = np.array([centre[0], centre[1], 1.0])
    line = C @ c
    if abs(line[2]) < 1e-12:
        return None
    line = line / line[2]
    # Send the vanishing line to infinity, then the ring is an ellipse about the centre.
    Hp = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], line])
    inv = np.linalg.inv(Hp)
    e = _ellipse_of(inv.T @ C @ inv)
    if e is None:
        return None
    cc, A = e
    evals, evecs = np.linalg.eigh(A)
    if np.linalg.det(evecs) < 0:
        evecs[:, 0] = -evecs[:, 0]
    G = np.eye(3)
    G[:2, :2] = evecs @ np.diag(1.0 / np.sqrt(evals))
    G[:2, 2] = cc
    return inv @ G


def _to_image(G: np.ndarray, deg: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Frame points at dial angles ``deg`` and radii ``r`` -> image (N, 2)."""
    x, y = _to_image_xy(G, np.asarray(deg, dtype=np.float64), np.asarray(r, dtype=np.float64))
    return np.stack([x, y], axis=-1)


def _to_image_xy(G: np.ndarray, deg: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_to_image` as separate x and y arrays, broadcasting ``deg`` against ``r``."""
    a = np.radians(deg)
    return _frame_to_image_xy(G, r * np.sin(a), -r * np.cos(a))


def _frame_to_image_xy(G: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frame points (``u``, ``v``: x right, y down) -> image x and y arrays."""
    w = G[2, 0] * u + G[2, 1] * v + G[2, 2]
    return (G[0, 0] * u + G[0, 1] * v + G[0, 2]) / w, (G[1, 0] * u + G[1, 1] * v + G[1, 2]) / w


def _polar(gray, G, angles_deg, rho):
    x, y = _to_image_xy(
        G, np.asarray(angles_deg, dtype=np.float64)[:, None], np.asarray(rho, dtype=np.float64)[None, :]
    )
    return _sample(gray, x, y)


def _circ_smooth(v: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return v
    k = np.ones(n) / n
    pad = np.concatenate([v[-n:], v, v[:n]])
    return np.convolve(pad, k, mode="same")[n:-n]


def _fine_structure(P: np.ndarray, k: int, stride: int = 2) -> np.ndarray:
    """How far each sample of the polar image (n_angles, n_radii) stands out from the
    face behind it: the distance from the median of its ring over ``k`` (odd)
    angular samples, the face behind narrow marks, without the halo a running mean
    would leave beside them.  The median is taken every ``stride`` samples and
    interpolated (the face varies slowly), which makes it ``stride`` times cheaper."""
    n = P.shape[0]
    pad = k // 2
    wrapped = np.concatenate([P[-pad:], P, P[:pad]], axis=0)
    n_coarse = -(-n // stride)
    # Every second sample of the window: an odd count, whose median is one order statistic.
    taps = [wrapped[j : j + stride * (n_coarse - 1) + 1 : stride] for j in range(0, k, 2)]
    if len(taps) == 9:
        coarse = _median9(taps)  # a sorting network: exact, several times faster than a partition
    else:
        coarse = np.median(np.stack(taps, axis=-1), axis=-1)
    pos = np.arange(n) / stride
    i0 = np.floor(pos).astype(int) % len(coarse)
    i1 = (i0 + 1) % len(coarse)
    f = (pos - np.floor(pos))[:, None]
    face = coarse[i0] * (1 - f) + coarse[i1] * f
    return np.abs(P - face).astype(np.float32)


_MEDIAN9_NETWORK = (
    (1, 2), (4, 5), (7, 8), (0, 1), (3, 4), (6, 7), (1, 2), (4, 5), (7, 8), (0, 3),
    (5, 8), (4, 7), (3, 6), (1, 4), (2, 5), (4, 7), (4, 2), (6, 4), (4, 2),
)  # fmt: skip
"""Compare-exchange pairs that leave the median of nine in the fifth (Paeth's network)."""


def _median9(taps: list[np.ndarray]) -> np.ndarray:
    """The elementwise median of nine equally shaped arrays."""
    p = list(taps)
    for a, b in _MEDIAN9_NETWORK:
        p[a], p[b] = np.minimum(p[a], p[b]), np.maximum(p[a], p[b])
    return p[4]


def _fail(status: Status, detail: str, **kw) -> Refinement:
    return Refinement(status, None, detail, **kw)


@dataclass(frozen=True)
class _Frame:
    """A frame in which the scale and the needle were found."""

    G: np.ndarray
    tick_r: float
    needle_deg: float
    tip_r: float
    rot: float
    contrast: float
    needle_contrast: float
    centre_known: bool = False


@dataclass(frozen=True)
class _Polar:
    """The frame ``G`` unwrapped: angles (n_a,), radii (n_rho,), image P and its
    fine structure hp, both (n_a, n_rho)."""

    G: np.ndarray
    angles: np.ndarray
    rho: np.ndarray
    P: np.ndarray
    hp: np.ndarray
    centre_known: bool = False
    """The frame's centre is the hub's (the pivot itself): not moved onto the needle."""


def _unwrap(gray: np.ndarray, G: np.ndarray, ring_r: float, p: RefineParams) -> _Polar:
    angles = np.arange(int(round(360.0 / p.step_deg))) * p.step_deg
    rho = np.linspace(0.2, 1.25, int(np.clip(ring_r, 24, 120)))
    P = _polar(gray, G, angles, rho)
    return _Polar(G, angles, rho, P, _fine_structure(P, int(8 / p.step_deg) | 1))


def _tick_band(hp: np.ndarray, rho: np.ndarray, p: RefineParams) -> tuple[slice, int]:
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


def _tick_centre(pol: _Polar, p: RefineParams) -> tuple[np.ndarray, int, np.ndarray] | None:
    """The image of the dial's centre where the tick marks' lines meet, how many
    agree, and those marks' outer ends (M, 2) (image), or None.  Every mark of
    the scale is radial on the face, and lines stay lines under any view, so the
    marks' lines meet at the image of the centre exactly, where a ring's ellipse
    centre is off by the perspective."""
    G, angles, rho, hp = pol.G, pol.angles, pol.rho, pol.hp
    band, outer = _tick_band(hp, rho, p)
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
    c_frame = _to_image(G, [0.0], [0.0])[0]
    for t in range(len(peaks)):
        m = strong[t]
        if m.sum() < 4:
            continue
        j = int(np.flatnonzero(m)[-1])
        if j + 1 >= len(rows):
            continue  # runs out of the rows looked at: its outer end is not seen
        q = _to_image(G, ang[t, m], rho[rows[m]])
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
        ends.append(_to_image(G, [ang[t, j]], [r_end])[0])
    if len(normals) < 8:
        return None
    N, b, wt = np.array(normals), np.array(offsets), np.array(weights)
    radius = float(np.median(np.linalg.norm(_to_image(G, [0.0, 90.0], [1.0, 1.0]) - c_frame, axis=1)))
    # Where most lines meet: the best of the pairwise crossings, then a robust fit
    # that narrows its scale (a narrow one from the start stays near its start).
    rng = np.random.default_rng(p.seed)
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
    agree = np.abs(N @ x - b) < 2 * max(0.02 * radius, 0.5)
    return x, int(agree.sum()), np.array(ends)[agree]


def _tick_arc(ends: np.ndarray, centre: np.ndarray, G: np.ndarray, p: RefineParams, min_arc_deg: float = 0.0):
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
        r = _ellipse_radius(pts.astype(np.float64), ell)
        keep = np.abs(r - np.median(r)) < tol
        if keep.sum() < p.min_tick_ends:
            return None
        pts = pts[keep]
    ell = cv2.fitEllipseDirect(pts)
    if not np.all(np.isfinite(ell[1])) or min(ell[1]) <= 1:
        return None
    return ell


def _read_frame(gray: np.ndarray, pol: _Polar, layout, p: RefineParams) -> _Frame | Refinement:
    """Tick band, needle and scale rotation in one unwrapped frame."""
    G, angles, rho, P, hp = pol.G, pol.angles, pol.rho, pol.P, pol.hp
    n_a = len(angles)
    band, outer = _tick_band(hp, rho, p)
    tick_r = float(rho[outer])

    # The needle: a consistent line from 30 to 75 % of the tick radius (needle_inner).
    line = _needle_profile(P, rho, tick_r, p)
    needle, needle_fail = _find_needle(line, angles, p)

    # The scale: the first and last marks, a pair of clear marks the registered
    # sweep apart over the band's angular energy (needle and tail masked).
    e = hp[:, band].mean(axis=1)
    if needle is not None:
        assert line is not None
        e = np.where(_needle_mask(line, angles, needle[0]), np.median(e), e)
    sweep = layout.sweep_deg
    if not 10 <= sweep / p.step_deg <= n_a - 10:
        return _fail("no_scale_arc", f"sweep {sweep:.0f}° leaves no gap to find")
    e_s = _circ_smooth(e, int(2 / p.step_deg))
    found = _end_pair(e, e_s, angles, sweep, p, needle_deg=None if needle is None else needle[0])
    if isinstance(found, str) and needle is not None:
        # A needle at rest on its stop hides the end mark under it: try it as that mark.
        at_rest = _end_pair(e, e_s, angles, sweep, p, hidden_deg=needle[0])
        if not isinstance(at_rest, str):
            found = at_rest
    if isinstance(found, str):
        return _fail("no_scale_arc", found)
    ends, contrast = found
    if contrast < p.min_arc_contrast:
        return _fail("no_scale_arc", f"arc contrast {contrast:.2f}", arc_contrast=contrast)
    if needle_fail is not None:
        return needle_fail
    assert needle is not None
    needle_deg, n_contrast = needle
    measured_sweep = ends[1] - ends[0]
    bisector_frame = ends[0] + measured_sweep / 2.0
    sign = 1.0 if layout.direction.value == "clockwise" else -1.0
    rot = bisector_frame - (layout.start_deg + sign * sweep / 2.0)  # frame angle = layout angle + rot

    tip_r = _tip_radius(gray, pol, needle_deg, tick_r)
    return _Frame(G, tick_r, needle_deg, tip_r, rot, contrast, n_contrast, pol.centre_known)


def _tip_radius(gray: np.ndarray, pol: _Polar, needle_deg: float, tick_r: float) -> float:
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
    along = _polar(gray, pol.G, np.array([needle_deg]), rho)[0]
    d_along = np.abs(along - np.median(P, axis=0))
    ref = float(np.median(d_along[nb]))
    j = int(np.flatnonzero(nb)[-1])
    while j + 1 < len(rho) and rho[j + 1] <= 1.05 * tick_r and d_along[j + 1] > 0.5 * ref:
        j += 1
    return float(rho[j])


def _mark_peaks(e: np.ndarray, angles: np.ndarray, p: RefineParams) -> tuple[np.ndarray, np.ndarray, float]:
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


def _end_pair(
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
    pos, height, level = _mark_peaks(e, angles, p)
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
        reach = p.end_search_deg + _NEEDLE_MASK_DEG  # the needle's mask reaches this far each side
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


def _needle_profile(P: np.ndarray, rho: np.ndarray, tick_r: float, p: RefineParams) -> np.ndarray | None:
    """How much each angle of the unwrapped frame stands out from the face about
    it (its ring's median over ``needle_face_deg``) over ``needle_cover`` of
    ``needle_inner`` to 75 % of the tick radius (the needle the whole way, not a
    digit or a printed arrow; the counterweight ends before), (n_a,); None when
    that band is too thin."""
    nb = (rho >= p.needle_inner * tick_r) & (rho <= 0.75 * tick_r)
    if nb.sum() < 3:
        return None
    Q = P[:, nb]
    d = _fine_structure(Q, int(round(p.needle_face_deg / p.step_deg)) | 1, stride=8)
    return _circ_smooth(np.percentile(d, 100.0 * (1.0 - p.needle_cover), axis=1), 2)


def _find_needle(
    line: np.ndarray | None, angles: np.ndarray, p: RefineParams
) -> tuple[tuple[float, float] | None, Refinement | None]:
    """(angle, contrast) of the needle in its :func:`_needle_profile`, or the failure."""
    n_a = len(angles)
    if line is None:
        return None, _fail("no_needle", "tick band too close to the centre")
    floor = float(np.median(line))
    spread = float(np.median(np.abs(line - floor))) + 1e-3
    kn = int(np.argmax(line))
    stands_out = float(line[kn] - floor)
    n_contrast = stands_out / spread
    if n_contrast < p.min_needle_contrast:
        return None, _fail("no_needle", f"needle contrast {n_contrast:.1f}")
    if stands_out < p.min_needle_step:
        return None, _fail("no_needle", f"the strongest line stands {stands_out:.1f} grey levels out")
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
        return (float(angles[kn]), n_contrast), _fail("ambiguous_needle", detail, needle_contrast=n_contrast)
    return (float(angles[kn]), n_contrast), None


_NEEDLE_MASK_DEG = 5.0
"""How far each side of the needle (and of its tail) :func:`_needle_mask` may reach."""


def _needle_mask(line: np.ndarray, angles: np.ndarray, needle_deg: float) -> np.ndarray:
    """The angles the needle (and its tail, where that reaches out as far) covers,
    where the marks cannot be seen: its lobe in the needle profile ``line``
    (:func:`_needle_profile`), 1 to 5° each side."""
    floor = float(np.median(line))
    d = circular_distance_deg(angles, needle_deg)
    kn = int(np.argmin(d))
    half = line[kn] - floor
    mask = np.zeros(len(angles), dtype=bool)
    for centre in (needle_deg, needle_deg + 180.0):
        dc = circular_distance_deg(angles, centre)
        near = dc < _NEEDLE_MASK_DEG
        strong = near & (line - floor > 0.5 * half)
        if centre != needle_deg and not strong.any():
            continue  # the tail ends before the needle band: nothing hidden there
        w = float(dc[strong].max()) if strong.any() else 0.0
        mask |= dc <= float(np.clip(w + 1.0, 1.0, _NEEDLE_MASK_DEG))
    return mask


def _finish(f: _Frame, gray: np.ndarray, layout, p: RefineParams) -> Refinement:
    G = f.G
    marks = _to_image(
        G, np.array([layout.start_deg, layout.mid_deg, layout.end_deg]) + f.rot, np.full(3, f.tick_r)
    )
    tip = _to_image(G, np.array([f.needle_deg]), np.array([f.tip_r]))
    centre = _pivot(gray, G, f.needle_deg, f.tick_r, p, f.centre_known)
    xy = np.vstack([marks, centre[None, :], tip])
    r_px = float(np.median(np.linalg.norm(marks - centre, axis=1)))
    if r_px < p.min_tick_radius_px:
        return _fail("too_small", f"tick arc radius {r_px:.0f} px")
    return Refinement("refined", xy, "", arc_contrast=f.contrast, needle_contrast=f.needle_contrast)


def _pivot(
    gray: np.ndarray, G: np.ndarray, needle_deg: float, tick_r: float, p: RefineParams, known: bool = False
) -> np.ndarray:
    """The centre (image): the frame's, moved across onto the needle's own line
    where it can be followed (the pivot is on the needle; the one error of a
    ring's centre that the needle's angle feels most), unless ``known`` (the
    hub's: on five sets the medians 0.18-0.26 -> 0.16-0.26 % FS left so)."""
    centre = _to_image(G, np.array([0.0]), np.array([0.0]))[0]
    if not known:
        line = _needle_line(gray, G, needle_deg, tick_r)
        if line is not None:
            offset, _ = line
            a = np.radians(needle_deg)
            frame_c = offset * np.array([np.cos(a), np.sin(a)])  # across the needle
            q = G @ np.array([frame_c[0], frame_c[1], 1.0])
            centre = q[:2] / q[2]
    return centre


def refine_skeleton(
    image: np.ndarray,
    box_xyxy: np.ndarray,
    center_xy: np.ndarray,
    spec: GaugeSpec,
    params: RefineParams | None = None,
) -> Refinement:
    """A skeleton (5, 2) for ``spec`` found on the dial in ``image`` (BGR or gray),
    starting from a detection's box and centre keypoint.  Never raises for a
    hard image: the status says what was not found."""
    p = params or RefineParams()
    layout = spec.layout
    if layout is None:
        return _fail("no_layout", "the gauge type has no registered layout")
    view = _view(image, box_xyxy, center_xy, p)
    if isinstance(view, Refinement):
        return view
    gray, pol, off = view

    # 2-4. Tick band, needle, scale in that view.
    result = _read_frame(gray, pol, layout, p)
    if isinstance(result, Refinement):
        return result
    done = _finish(result, gray, layout, p)
    if done.skeleton_xy is None:
        return done
    return replace(done, skeleton_xy=done.skeleton_xy + off, view=_image_view(result.G, off, result.tick_r))


def _image_view(G: np.ndarray, off: np.ndarray, radius: float) -> np.ndarray:
    """Image pixels -> the frontal plane of frame ``G`` (of the crop at ``off``),
    ``radius`` (frame units) to 1."""
    shift = np.array([[1.0, 0.0, -off[0]], [0.0, 1.0, -off[1]], [0.0, 0.0, 1.0]])
    view = np.diag([1.0 / radius, 1.0 / radius, 1.0]) @ np.linalg.inv(G) @ shift
    return view / view[2, 2]


def dial_view(
    image: np.ndarray, box_xyxy: np.ndarray, center_xy: np.ndarray, params: RefineParams | None = None
) -> np.ndarray | None:
    """Step 1 only: the view of the dial plane found from a box and a centre,
    (3, 3) image pixels -> a frontal view (its ring about the origin; scale and
    rotation arbitrary), or None where no ring is found.  What a layout of about
    180° needs besides its four keypoints (:func:`pipeline.reader.read_skeleton`)."""
    view = _view(image, box_xyxy, center_xy, params or RefineParams())
    if isinstance(view, Refinement):
        return None
    _, pol, off = view
    return _image_view(pol.G, off, 1.0)


def _hub_centre(gray: np.ndarray, G: np.ndarray, p: RefineParams, seeds: list) -> np.ndarray | None:
    """The image of the dial's centre from the hub: the ellipse through the
    strongest radial step within 2 to 35 % of the ring's radius on rays about
    a seed (frame coordinates), fitted, then again on rays about that ellipse's
    centre, ``hub_iters`` rounds in all (from a point off the hub's centre the
    rays see its edge at varying radii); accepted where enough rays see the edge
    in the last round and it fits (the needle and its tail cross it: their rays
    are outliers).  The first of ``seeds`` to give one, or None."""
    for seed in seeds:
        hub = _hub_from(gray, G, p, np.asarray(seed, dtype=np.float64))
        if hub is not None:
            return hub
    return None


def _hub_vote(gray: np.ndarray, G: np.ndarray, ring_r: float, about: np.ndarray, half: float) -> np.ndarray:
    """Where a disc of 2-15 % of the ring's radius most likely is within ``half``
    (frame units) of ``about`` (frame coordinates): the strongest edges vote
    along their gradients at each such radius, bright discs and dark ones apart
    (a disc's votes meet at its centre; a needle's or a digit's spread along
    lines).  Frame coordinates."""
    size = int(np.clip(2 * half * ring_r, 24, 96))
    s = size / (2 * half)  # patch pixels per frame unit
    u = (np.arange(size) + 0.5) / s - half
    patch = _sample(gray, *_frame_to_image_xy(G, *np.meshgrid(u + about[0], u + about[1])))
    gx = cv2.Sobel(patch, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(patch, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.hypot(gx, gy)
    iy, ix = np.nonzero(mag > max(float(np.percentile(mag, 85)), 8.0))  # 8: a grey level a pixel
    if len(ix) == 0:
        return np.asarray(about, dtype=np.float64)
    dx, dy = gx[iy, ix] / mag[iy, ix], gy[iy, ix] / mag[iy, ix]
    radii = np.unique(np.round(np.linspace(max(2.0, 0.02 * s), 0.15 * s, 12)))[:, None]
    acc = []
    for sign in (1.0, -1.0):  # a bright disc's edges' gradients point in, a dark one's out
        cx = np.rint(ix + sign * radii * dx).astype(int).ravel()
        cy = np.rint(iy + sign * radii * dy).astype(int).ravel()
        ok = (cx >= 0) & (cx < size) & (cy >= 0) & (cy < size)
        votes = np.bincount(cy[ok] * size + cx[ok], minlength=size * size).reshape(size, size)
        acc.append(cv2.GaussianBlur(votes.astype(np.float32), (0, 0), 1.0))
    _, py, px = np.unravel_index(int(np.argmax(np.stack(acc))), (2, size, size))
    return np.asarray(about, dtype=np.float64) + np.array([(px + 0.5) / s - half, (py + 0.5) / s - half])


def _hub_from(gray: np.ndarray, G: np.ndarray, p: RefineParams, centre: np.ndarray) -> np.ndarray | None:
    """:func:`_hub_centre` from one seed."""
    angles = np.arange(0.0, 360.0, 3.0)
    rho = np.linspace(0.02, 0.35, 67)
    n = np.arange(len(angles))
    for it in range(p.hub_iters):
        # The first rounds only move the rays' centre onto the hub: looser.
        need = p.hub_inliers if it == p.hub_iters - 1 else p.hub_first_inliers
        Gc = G @ np.array([[1.0, 0.0, centre[0]], [0.0, 1.0, centre[1]], [0.0, 0.0, 1.0]])
        sd = np.diff(_polar(gray, Gc, angles, rho), axis=1)
        d = np.abs(sd)
        j = np.argmax(d[:, 1:], axis=1) + 1  # skip the first step (the start's own pixels)
        strength = d[n, j]
        seen = strength > max(0.5 * float(np.median(strength)), p.hub_min_step)
        if seen.mean() < need:
            return None
        pts = _to_image(Gc, angles[seen], 0.5 * (rho[j] + rho[j + 1])[seen])
        ell = cv2.fitEllipseDirect(pts.astype(np.float32))
        misfit = np.abs(_ellipse_radius(pts, ell) - 1.0)
        if not np.all(np.isfinite(misfit)):
            return None
        inl = misfit < 3 * p.hub_fit
        if inl.sum() < need * len(angles) or inl.sum() < 6:
            return None
        up = float(np.mean(sd[n, j][seen][inl] > 0))
        if max(up, 1.0 - up) < p.hub_polarity:
            return None  # a cap is a disc, darker or lighter than the face all round
        ell = cv2.fitEllipseDirect(pts[inl].astype(np.float32))
        misfit = np.abs(_ellipse_radius(pts[inl], ell) - 1.0)
        if not np.all(np.isfinite(misfit)) or float(np.median(misfit)) > p.hub_fit:
            return None
        q = np.linalg.solve(G, np.array([ell[0][0], ell[0][1], 1.0]))
        centre = q[:2] / q[2]
        if np.linalg.norm(centre) > 0.3:
            return None
    return np.array(ell[0], dtype=np.float64)


def _regular_view(pol: _Polar, p: RefineParams) -> np.ndarray | None:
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
    G0, angles, rho = pol.G, pol.angles, pol.rho
    band, _ = _tick_band(pol.hp, rho, p)
    pos, h, _ = _mark_peaks(pol.hp[:, band].mean(axis=1), angles, p)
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
    x, y = _to_image_xy(G0, pos, np.full(len(pos), float(rho[(band.start + band.stop - 1) // 2])))
    Gi = np.linalg.inv(G0)
    C = Gi.T @ np.diag([1.0, 1.0, -1.0]) @ Gi  # the ring: the frame's unit circle
    nxt = (np.arange(len(pos)) + 1) % len(pos)

    def gaps(q: np.ndarray):
        """The neighbouring marks' angles apart (degrees) in the frame centred on
        ``q`` (frame coordinates of ``pol``), or None.  That frame up to a rotation
        (all the angles apart need; :func:`_frame_from_centre` builds it whole):
        the centre's polar sent to infinity, then the ring made round by a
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
        return circular_distance_deg(th[nxt], th)

    def count_steps(d: np.ndarray):
        """Which neighbours are whole spacings apart, and how many; or None."""
        base = float(np.median(d))
        for _ in range(2):
            n = np.round(d / base)
            pair = (n >= 1) & (n <= 4) & (np.abs(d / base - n) < 0.25)
            if pair.sum() < p.regular_min_pairs:
                return None
            base = float(np.median(d[pair] / n[pair]))
        return pair, n

    def spread(d: np.ndarray, pair: np.ndarray, n: np.ndarray) -> np.ndarray:
        s = d[pair] / n[pair]
        return s / np.median(s) - 1.0

    def mad(r: np.ndarray) -> float:
        return 1.4826 * float(np.median(np.abs(r)))

    q, eps = np.zeros(2), 0.003
    d = gaps(q)
    counted = None if d is None else count_steps(d)
    if counted is None:
        return None
    before = mad(spread(d, *counted))
    for _ in range(3):
        # Gauss-Newton with the Jacobian of the round's start (it hardly changes
        # over a round's steps), the steps between neighbours counted again after.
        r = spread(d, *counted)
        J = np.empty((len(r), 2))
        for k in range(2):
            dk = gaps(q + eps * np.eye(2)[k])
            if dk is None:
                return None
            J[:, k] = (spread(dk, *counted) - r) / eps
        for _ in range(4):
            w = np.sqrt(np.minimum(1.0, 2.0 * max(mad(r), 1e-3) / np.maximum(np.abs(r), 1e-12)))
            step = np.linalg.lstsq(J * w[:, None], -r * w, rcond=None)[0]
            q = q + step
            if np.linalg.norm(q) > p.max_tick_shift:
                return None
            d = gaps(q)
            if d is None:
                return None
            r = spread(d, *counted)
            if np.linalg.norm(step) < 1e-4:
                break
        counted = count_steps(d)
        if counted is None:
            return None
        after = mad(spread(d, *counted))
        if after > 2 * p.regular_cv:
            return None  # far from even after a round: it will not get there (three dev sets: none did)
    if after > p.regular_cv or after > p.regular_gain * before:
        return None
    c = G0 @ np.array([q[0], q[1], 1.0])
    return _frame_from_centre(C, c[:2] / c[2])


def _view_from_hub(gray: np.ndarray, G: np.ndarray, ell, ring_r: float, c0: np.ndarray, p: RefineParams):
    """The dial unwrapped in the view from the hub (the needle's cap: its ellipse's
    centre is the image of the centre), looked for about the ring's centre, the
    model's, then the likeliest disc near the model's; with the ellipse through
    the marks' outer ends where they go ``hub_arc_deg`` round (a ring may be a
    bezel standing proud of the face).  None where no hub is found."""
    q = np.linalg.solve(G, np.array([c0[0], c0[1], 1.0]))
    seeds = [np.zeros(2), q[:2] / q[2]]
    hub = _hub_centre(gray, G, p, seeds)
    if hub is None:  # neither seed on the cap: the likeliest disc near the model's centre
        hub = _hub_centre(gray, G, p, [_hub_vote(gray, G, ring_r, seeds[-1], p.hub_votes_half)])
    if hub is None or np.linalg.norm(hub - ell[0]) > p.max_tick_shift * ring_r:
        return None
    Gh = _frame_from_centre(_conic(ell), hub)
    if Gh is None:
        return None
    pol = replace(_unwrap(gray, Gh, ring_r, p), centre_known=True)
    tc = _tick_centre(pol, p)
    enough = tc is not None and tc[1] >= p.min_tick_lines
    arc = _tick_arc(tc[2], hub, Gh, p, p.hub_arc_deg) if enough else None
    Ga = None if arc is None else _frame_from_centre(_conic(arc), hub)
    if Ga is not None:
        pol = replace(_unwrap(gray, Ga, ring_r, p), centre_known=True)
    return pol


def _view_from_marks(gray: np.ndarray, pol, ell, ring_r: float, p: RefineParams) -> tuple[_Polar, bool]:
    """The dial unwrapped in the view about where the marks' lines meet, when they
    agree on it, with the ellipse through their outer ends where those go far
    enough round (``tick_iters`` times: the second unwrap sees the marks
    straighter); and whether they fixed the centre (else ``pol`` itself).  The
    marks' centre is not the hub's: it is still moved onto the needle."""
    G = pol.G
    fixed = False
    for _ in range(p.tick_iters):
        tc = _tick_centre(pol, p)
        if tc is None or tc[1] < p.min_tick_lines:
            break
        centre, _, ends = tc
        if np.linalg.norm(centre - ell[0]) > p.max_tick_shift * ring_r:
            break
        arc = _tick_arc(ends, centre, G, p)
        Gt = _frame_from_centre(_conic(ell) if arc is None else _conic(arc), centre)
        if Gt is None:
            break
        G, fixed = Gt, True
        pol = _unwrap(gray, G, ring_r, p)
    return pol, fixed


def _view(image: np.ndarray, box_xyxy: np.ndarray, center_xy: np.ndarray, p: RefineParams):
    """Step 1: the blurred grey crop about the dial, the dial unwrapped in the view
    found, and the crop's offset in the image; or the failure."""
    box = np.asarray(box_xyxy, dtype=np.float64)
    c0 = np.asarray(center_xy, dtype=np.float64)
    if box.shape != (4,) or c0.shape != (2,) or not (np.all(np.isfinite(box)) and np.all(np.isfinite(c0))):
        return _fail("no_dial_edge", "no finite box and centre to start from")
    r0 = 0.5 * float(max(box[2] - box[0], box[3] - box[1]))
    if r0 * 0.6 < p.min_radius_px:
        return _fail("too_small", f"box half-size {r0:.0f} px")
    # Work on the dial's surroundings only (everything sampled lies well inside).
    h, w = image.shape[:2]
    m = p.crop_margin * r0
    x0, y0 = int(max(0, np.floor(c0[0] - m))), int(max(0, np.floor(c0[1] - m)))
    x1, y1 = int(min(w, np.ceil(c0[0] + m))), int(min(h, np.ceil(c0[1] + m)))
    if x1 - x0 < 8 or y1 - y0 < 8:
        return _fail("no_dial_edge", "the centre is outside the image")
    off = np.array([x0, y0], dtype=np.float64)
    gray = cv2.GaussianBlur(_gray(image[y0:y1, x0:x1]), (0, 0), 0.8)
    c0 = c0 - off

    # 1. A ring of the dial, and the view that makes it round.
    steps, contours = _ring_steps(gray, c0, r0, p), _contour_ellipses(gray, c0, r0)
    fit = _fit_ring(steps, p, contours, c0, r0)
    if fit is None:
        return _fail("no_dial_edge", "no round ring about the centre")
    ell, support = fit
    ring_r = 0.5 * max(ell[1])
    if support < p.min_ray_support:
        return _fail("no_dial_edge", f"best ring on {support:.0%} of the rays")
    G = _affine_frame(ell)
    pol = _view_from_hub(gray, G, ell, ring_r, c0, p)
    centre_fixed = pol is not None
    if pol is None:
        pol, centre_fixed = _view_from_marks(gray, _unwrap(gray, G, ring_r, p), ell, ring_r, p)
    if not centre_fixed:
        second = _second_ring(steps, ell, p, contours, c0, r0)
        Gp = None if second is None else _perspective_frame(ell, second)
        # The perspective view from two rings, where it is a small, sane correction.
        if Gp is not None:
            shift = np.linalg.norm(_to_image(Gp, [0.0], [0.0])[0] - ell[0]) / ring_r
            if shift < p.max_perspective_shift:
                pol = _unwrap(gray, Gp, ring_r, p)
        # Last, the view in which the marks are evenly spaced.
        Gr = _regular_view(pol, p)
        if Gr is not None:
            pol = _unwrap(gray, Gr, ring_r, p)

    return gray, pol, off


@dataclass(frozen=True)
class NeedleFind:
    status: Status
    centre_xy: np.ndarray | None
    tip_xy: np.ndarray | None
    detail: str = ""
    needle_contrast: float = 0.0


def find_needle(
    image: np.ndarray, box_xyxy: np.ndarray, center_xy: np.ndarray, params: RefineParams | None = None
) -> NeedleFind:
    """Steps 1, 2, 3 and 5 only: the view, the tick band, the needle and the pivot,
    without a registered scale (``status`` is ``refined`` when found).  Measures
    the refinement on photos whose scale is not known (`gauge bench model --real`)."""
    p = params or RefineParams()
    view = _view(image, box_xyxy, center_xy, p)
    if isinstance(view, Refinement):
        return NeedleFind(view.status, None, None, view.detail)
    gray, pol, off = view
    _, outer = _tick_band(pol.hp, pol.rho, p)
    tick_r = float(pol.rho[outer])
    needle, fail = _find_needle(_needle_profile(pol.P, pol.rho, tick_r, p), pol.angles, p)
    if fail is not None or needle is None:
        assert fail is not None
        return NeedleFind(fail.status, None, None, fail.detail, fail.needle_contrast)
    deg, contrast = needle
    tip = _to_image(pol.G, np.array([deg]), np.array([_tip_radius(gray, pol, deg, tick_r)]))[0]
    centre = _pivot(gray, pol.G, deg, tick_r, p, pol.centre_known)
    return NeedleFind("refined", centre + off, tip + off, "", contrast)


def marks_centre(
    image: np.ndarray, box_xyxy: np.ndarray, center_xy: np.ndarray, params: RefineParams | None = None
) -> tuple[np.ndarray, int] | None:
    """The image of the dial's centre where its scale marks' lines meet (step 1's
    view, then :func:`_tick_centre`), and how many marks agree; None when fewer
    than ``min_tick_lines`` do or the dial is not found."""
    p = params or RefineParams()
    view = _view(image, box_xyxy, center_xy, p)
    if isinstance(view, Refinement):
        return None
    _, pol, off = view
    tc = _tick_centre(pol, p)
    if tc is None or tc[1] < p.min_tick_lines:
        return None
    return tc[0] + off, tc[1]
