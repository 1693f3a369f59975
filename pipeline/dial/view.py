"""Step 1, the view of the face: the ring, then the hub, the marks' lines, a second
ring or the marks' spacing, whichever fixes the image of the centre first."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from .frames import affine_frame, conic_of, frame_from_centre, perspective_frame, to_gray, to_image, unwrap
from .hub import hub_centre, hub_vote
from .marks import regular_view, tick_arc, tick_centre
from .params import Polar, RefineParams, failed
from .rings import contour_ellipses, fit_ring, ring_steps, second_ring


def view_from_hub(gray: np.ndarray, G: np.ndarray, ell, ring_r: float, c0: np.ndarray, p: RefineParams):
    """The dial unwrapped in the view from the hub (the needle's cap: its ellipse's
    centre is the image of the centre), looked for about the ring's centre, the
    model's, then the likeliest disc near the model's; with the ellipse through
    the marks' outer ends where they go ``hub_arc_deg`` round (a ring may be a
    bezel standing proud of the face).  None where no hub is found."""
    q = np.linalg.solve(G, np.array([c0[0], c0[1], 1.0]))
    seeds = [np.zeros(2), q[:2] / q[2]]
    hub = hub_centre(gray, G, p, seeds)
    if hub is None:  # neither seed on the cap: the likeliest disc near the model's centre
        hub = hub_centre(gray, G, p, [hub_vote(gray, G, ring_r, seeds[-1], p.hub_votes_half)])
    if hub is None or np.linalg.norm(hub - ell[0]) > p.max_tick_shift * ring_r:
        return None
    Gh = frame_from_centre(conic_of(ell), hub)
    if Gh is None:
        return None
    pol = replace(unwrap(gray, Gh, ring_r, p), centre_known=True)
    tc = tick_centre(pol, p)
    enough = tc is not None and tc[1] >= p.min_tick_lines
    arc = tick_arc(tc[2], hub, Gh, p, p.hub_arc_deg) if enough else None
    Ga = None if arc is None else frame_from_centre(conic_of(arc), hub)
    if Ga is not None:
        pol = replace(unwrap(gray, Ga, ring_r, p), centre_known=True)
    return pol


def view_from_marks(gray: np.ndarray, pol, ell, ring_r: float, p: RefineParams) -> tuple[Polar, bool]:
    """The dial unwrapped in the view about where the marks' lines meet, when they
    agree on it, with the ellipse through their outer ends where those go far
    enough round (``tick_iters`` times: the second unwrap sees the marks
    straighter); and whether they fixed the centre (else ``pol`` itself).  The
    marks' centre is not the hub's: it is still moved onto the needle."""
    G = pol.G
    fixed = False
    for _ in range(p.tick_iters):
        tc = tick_centre(pol, p)
        if tc is None or tc[1] < p.min_tick_lines:
            break
        centre, _, ends = tc
        if np.linalg.norm(centre - ell[0]) > p.max_tick_shift * ring_r:
            break
        arc = tick_arc(ends, centre, G, p)
        Gt = frame_from_centre(conic_of(ell) if arc is None else conic_of(arc), centre)
        if Gt is None:
            break
        G, fixed = Gt, True
        pol = unwrap(gray, G, ring_r, p)
    return pol, fixed


def find_view(image: np.ndarray, box_xyxy: np.ndarray, center_xy: np.ndarray, p: RefineParams):
    """Step 1: the blurred grey crop about the dial, the dial unwrapped in the view
    found, and the crop's offset in the image; or the failure."""
    box = np.asarray(box_xyxy, dtype=np.float64)
    c0 = np.asarray(center_xy, dtype=np.float64)
    if box.shape != (4,) or c0.shape != (2,) or not (np.all(np.isfinite(box)) and np.all(np.isfinite(c0))):
        return failed("no_dial_edge", "no finite box and centre to start from")
    r0 = 0.5 * float(max(box[2] - box[0], box[3] - box[1]))
    if r0 * 0.6 < p.min_radius_px:
        return failed("too_small", f"box half-size {r0:.0f} px")
    # Work on the dial's surroundings only (everything sampled lies well inside).
    h, w = image.shape[:2]
    m = p.crop_margin * r0
    x0, y0 = int(max(0, np.floor(c0[0] - m))), int(max(0, np.floor(c0[1] - m)))
    x1, y1 = int(min(w, np.ceil(c0[0] + m))), int(min(h, np.ceil(c0[1] + m)))
    if x1 - x0 < 8 or y1 - y0 < 8:
        return failed("no_dial_edge", "the centre is outside the image")
    off = np.array([x0, y0], dtype=np.float64)
    gray = cv2.GaussianBlur(to_gray(image[y0:y1, x0:x1]), (0, 0), 0.8)
    c0 = c0 - off

    # 1. A ring of the dial, and the view that makes it round.
    steps, contours = ring_steps(gray, c0, r0, p), contour_ellipses(gray, c0, r0)
    fit = fit_ring(steps, p, contours, c0, r0)
    if fit is None:
        return failed("no_dial_edge", "no round ring about the centre")
    ell, support = fit
    ring_r = 0.5 * max(ell[1])
    if support < p.min_ray_support:
        return failed("no_dial_edge", f"best ring on {support:.0%} of the rays")
    G = affine_frame(ell)
    pol = view_from_hub(gray, G, ell, ring_r, c0, p)
    centre_fixed = pol is not None
    if pol is None:
        pol, centre_fixed = view_from_marks(gray, unwrap(gray, G, ring_r, p), ell, ring_r, p)
    if not centre_fixed:
        second = second_ring(steps, ell, p, contours, c0, r0)
        Gp = None if second is None else perspective_frame(ell, second)
        # The perspective view from two rings, where it is a small, sane correction.
        if Gp is not None:
            shift = np.linalg.norm(to_image(Gp, [0.0], [0.0])[0] - ell[0]) / ring_r
            if shift < p.max_perspective_shift:
                pol = unwrap(gray, Gp, ring_r, p)
        # Last, the view in which the marks are evenly spaced.
        Gr = regular_view(pol, p)
        if Gr is not None:
            pol = unwrap(gray, Gr, ring_r, p)

    return gray, pol, off
