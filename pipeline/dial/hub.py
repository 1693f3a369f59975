"""The hub (the needle's cap): a small disc whose ellipse's centre is the image of the
dial's centre, looked for about seeds or where edges' votes meet."""

from __future__ import annotations

import cv2
import numpy as np

from .frames import ellipse_radius, frame_to_image_xy, polar_image, sample_at, to_image
from .params import RefineParams


def hub_centre(gray: np.ndarray, G: np.ndarray, p: RefineParams, seeds: list) -> np.ndarray | None:
    """The image of the dial's centre from the hub: the ellipse through the
    strongest radial step within 2 to 35 % of the ring's radius on rays about
    a seed (frame coordinates), fitted, then again on rays about that ellipse's
    centre, ``hub_iters`` rounds in all (from a point off the hub's centre the
    rays see its edge at varying radii); accepted where enough rays see the edge
    in the last round and it fits (the needle and its tail cross it: their rays
    are outliers).  The first of ``seeds`` to give one, or None."""
    for seed in seeds:
        hub = hub_from(gray, G, p, np.asarray(seed, dtype=np.float64))
        if hub is not None:
            return hub
    return None


def hub_vote(gray: np.ndarray, G: np.ndarray, ring_r: float, about: np.ndarray, half: float) -> np.ndarray:
    """Where a disc of 2-15 % of the ring's radius most likely is within ``half``
    (frame units) of ``about`` (frame coordinates): the strongest edges vote
    along their gradients at each such radius, bright discs and dark ones apart
    (a disc's votes meet at its centre; a needle's or a digit's spread along
    lines).  Frame coordinates."""
    size = int(np.clip(2 * half * ring_r, 24, 96))
    s = size / (2 * half)  # patch pixels per frame unit
    u = (np.arange(size) + 0.5) / s - half
    patch = sample_at(gray, *frame_to_image_xy(G, *np.meshgrid(u + about[0], u + about[1])))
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


def hub_from(gray: np.ndarray, G: np.ndarray, p: RefineParams, centre: np.ndarray) -> np.ndarray | None:
    """:func:`hub_centre` from one seed."""
    angles = np.arange(0.0, 360.0, 3.0)
    rho = np.linspace(0.02, 0.35, 67)
    n = np.arange(len(angles))
    for it in range(p.hub_iters):
        # The first rounds only move the rays' centre onto the hub: looser.
        need = p.hub_inliers if it == p.hub_iters - 1 else p.hub_first_inliers
        Gc = G @ np.array([[1.0, 0.0, centre[0]], [0.0, 1.0, centre[1]], [0.0, 0.0, 1.0]])
        sd = np.diff(polar_image(gray, Gc, angles, rho), axis=1)
        d = np.abs(sd)
        j = np.argmax(d[:, 1:], axis=1) + 1  # skip the first step (the start's own pixels)
        strength = d[n, j]
        seen = strength > max(0.5 * float(np.median(strength)), p.hub_min_step)
        if seen.mean() < need:
            return None
        pts = to_image(Gc, angles[seen], 0.5 * (rho[j] + rho[j + 1])[seen])
        ell = cv2.fitEllipseDirect(pts.astype(np.float32))
        misfit = np.abs(ellipse_radius(pts, ell) - 1.0)
        if not np.all(np.isfinite(misfit)):
            return None
        inl = misfit < 3 * p.hub_fit
        if inl.sum() < need * len(angles) or inl.sum() < 6:
            return None
        up = float(np.mean(sd[n, j][seen][inl] > 0))
        if max(up, 1.0 - up) < p.hub_polarity:
            return None  # a cap is a disc, darker or lighter than the face all round
        ell = cv2.fitEllipseDirect(pts[inl].astype(np.float32))
        misfit = np.abs(ellipse_radius(pts[inl], ell) - 1.0)
        if not np.all(np.isfinite(misfit)) or float(np.median(misfit)) > p.hub_fit:
            return None
        q = np.linalg.solve(G, np.array([ell[0][0], ell[0][1], 1.0]))
        centre = q[:2] / q[2]
        if np.linalg.norm(centre) > 0.3:
            return None
    return np.array(ell[0], dtype=np.float64)
