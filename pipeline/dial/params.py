"""The dial refinement's parameters, results and working frames."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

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


def failed(status: Status, detail: str, **kw) -> Refinement:
    return Refinement(status, None, detail, **kw)


@dataclass(frozen=True)
class Frame:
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
class Polar:
    """The frame ``G`` unwrapped: angles (n_a,), radii (n_rho,), image P and its
    fine structure hp, both (n_a, n_rho)."""

    G: np.ndarray
    angles: np.ndarray
    rho: np.ndarray
    P: np.ndarray
    hp: np.ndarray
    centre_known: bool = False
    """The frame's centre is the hub's (the pivot itself): not moved onto the needle."""
