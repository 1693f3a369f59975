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

import numpy as np

from .dial.face import find_needle_in_band, finish, needle_profile, pivot, read_frame, tip_radius
from .dial.frames import image_view, to_image
from .dial.marks import tick_band, tick_centre
from .dial.params import Refinement, RefineParams, Status, failed
from .dial.view import find_view
from .schema import GaugeSpec

__all__ = [
    "NeedleFind",
    "RefineParams",
    "Refinement",
    "Status",
    "dial_view",
    "find_needle",
    "marks_centre",
    "refine_skeleton",
]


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
        return failed("no_layout", "the gauge type has no registered layout")
    view = find_view(image, box_xyxy, center_xy, p)
    if isinstance(view, Refinement):
        return view
    gray, pol, off = view

    # 2-4. Tick band, needle, scale in that view.
    result = read_frame(gray, pol, layout, p)
    if isinstance(result, Refinement):
        return result
    done = finish(result, gray, layout, p)
    if done.skeleton_xy is None:
        return done
    return replace(done, skeleton_xy=done.skeleton_xy + off, view=image_view(result.G, off, result.tick_r))


def dial_view(
    image: np.ndarray, box_xyxy: np.ndarray, center_xy: np.ndarray, params: RefineParams | None = None
) -> np.ndarray | None:
    """Step 1 only: the view of the dial plane found from a box and a centre,
    (3, 3) image pixels -> a frontal view (its ring about the origin; scale and
    rotation arbitrary), or None where no ring is found.  What a layout of about
    180° needs besides its four keypoints (:func:`pipeline.reader.read_skeleton`)."""
    view = find_view(image, box_xyxy, center_xy, params or RefineParams())
    if isinstance(view, Refinement):
        return None
    _, pol, off = view
    return image_view(pol.G, off, 1.0)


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
    view = find_view(image, box_xyxy, center_xy, p)
    if isinstance(view, Refinement):
        return NeedleFind(view.status, None, None, view.detail)
    gray, pol, off = view
    _, outer = tick_band(pol.hp, pol.rho, p)
    tick_r = float(pol.rho[outer])
    needle, fail = find_needle_in_band(needle_profile(pol.P, pol.rho, tick_r, p), pol.angles, p)
    if fail is not None or needle is None:
        assert fail is not None
        return NeedleFind(fail.status, None, None, fail.detail, fail.needle_contrast)
    deg, contrast = needle
    tip = to_image(pol.G, np.array([deg]), np.array([tip_radius(gray, pol, deg, tick_r)]))[0]
    centre = pivot(gray, pol.G, deg, tick_r, p, pol.centre_known)
    return NeedleFind("refined", centre + off, tip + off, "", contrast)


def marks_centre(
    image: np.ndarray, box_xyxy: np.ndarray, center_xy: np.ndarray, params: RefineParams | None = None
) -> tuple[np.ndarray, int] | None:
    """The image of the dial's centre where its scale marks' lines meet (step 1's
    view, then :func:`tick_centre`), and how many marks agree; None when fewer
    than ``min_tick_lines`` do or the dial is not found."""
    p = params or RefineParams()
    view = find_view(image, box_xyxy, center_xy, p)
    if isinstance(view, Refinement):
        return None
    _, pol, off = view
    tc = tick_centre(pol, p)
    if tc is None or tc[1] < p.min_tick_lines:
        return None
    return tc[0] + off, tc[1]
