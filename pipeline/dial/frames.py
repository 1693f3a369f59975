"""Frames of the dial: ellipses and conics, the views that make a ring round, sampling
and unwrapping the dial about its centre (polar images and their fine structure)."""

from __future__ import annotations

import cv2
import numpy as np

from .params import Polar, RefineParams


def to_gray(image: np.ndarray) -> np.ndarray:
    g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return g.astype(np.float32)


def sample_at(gray: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return cv2.remap(
        gray, x.astype(np.float32), y.astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )


def ellipse_radius(pts: np.ndarray, ell) -> np.ndarray:
    (cx, cy), (w, h), ang = ell
    t = np.radians(ang)
    d = pts - (cx, cy)
    u = d[:, 0] * np.cos(t) + d[:, 1] * np.sin(t)
    v = -d[:, 0] * np.sin(t) + d[:, 1] * np.cos(t)
    return np.sqrt((u / (w / 2)) ** 2 + (v / (h / 2)) ** 2)


def conic_of(ell) -> np.ndarray:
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


def affine_frame(ell) -> np.ndarray:
    """Frame (ring radius 1, centre 0) -> image homography that makes ``ell`` the unit circle."""
    (cx, cy), (w, h), ang = ell
    t = np.radians(ang)
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    G = np.eye(3)
    G[:2, :2] = R @ np.diag([w / 2, h / 2])  # orientation kept (det > 0)
    G[:2, 2] = (cx, cy)
    return G


def ellipse_of(C: np.ndarray):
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


def perspective_frame(ell1, ell2) -> np.ndarray | None:
    """Frame -> image homography from two concentric rings: the image of the centre is
    the eigenvector of C1^-1 C2 with the distinct eigenvalue, and its polar w.r.t. either
    conic is the vanishing line (pole and polar survive projection).  None when the
    pair does not give a plausible view."""
    C1, C2 = conic_of(ell1), conic_of(ell2)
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
    return frame_from_centre(C1, c[:2] / c[2])


def frame_from_centre(C: np.ndarray, centre: np.ndarray) -> np.ndarray | None:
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
    e = ellipse_of(inv.T @ C @ inv)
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


def to_image(G: np.ndarray, deg: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Frame points at dial angles ``deg`` and radii ``r`` -> image (N, 2)."""
    x, y = to_image_xy(G, np.asarray(deg, dtype=np.float64), np.asarray(r, dtype=np.float64))
    return np.stack([x, y], axis=-1)


def to_image_xy(G: np.ndarray, deg: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`to_image` as separate x and y arrays, broadcasting ``deg`` against ``r``."""
    a = np.radians(deg)
    return frame_to_image_xy(G, r * np.sin(a), -r * np.cos(a))


def frame_to_image_xy(G: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frame points (``u``, ``v``: x right, y down) -> image x and y arrays."""
    w = G[2, 0] * u + G[2, 1] * v + G[2, 2]
    return (G[0, 0] * u + G[0, 1] * v + G[0, 2]) / w, (G[1, 0] * u + G[1, 1] * v + G[1, 2]) / w


def polar_image(gray, G, angles_deg, rho):
    x, y = to_image_xy(
        G, np.asarray(angles_deg, dtype=np.float64)[:, None], np.asarray(rho, dtype=np.float64)[None, :]
    )
    return sample_at(gray, x, y)


def circ_smooth(v: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return v
    k = np.ones(n) / n
    pad = np.concatenate([v[-n:], v, v[:n]])
    return np.convolve(pad, k, mode="same")[n:-n]


def fine_structure(P: np.ndarray, k: int, stride: int = 2) -> np.ndarray:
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
        coarse = median9(taps)  # a sorting network: exact, several times faster than a partition
    else:
        coarse = np.median(np.stack(taps, axis=-1), axis=-1)
    pos = np.arange(n) / stride
    i0 = np.floor(pos).astype(int) % len(coarse)
    i1 = (i0 + 1) % len(coarse)
    f = (pos - np.floor(pos))[:, None]
    face = coarse[i0] * (1 - f) + coarse[i1] * f
    return np.abs(P - face).astype(np.float32)


MEDIAN9_NETWORK = (
    (1, 2), (4, 5), (7, 8), (0, 1), (3, 4), (6, 7), (1, 2), (4, 5), (7, 8), (0, 3),
    (5, 8), (4, 7), (3, 6), (1, 4), (2, 5), (4, 7), (4, 2), (6, 4), (4, 2),
)  # fmt: skip
"""Compare-exchange pairs that leave the median of nine in the fifth (Paeth's network)."""


def median9(taps: list[np.ndarray]) -> np.ndarray:
    """The elementwise median of nine equally shaped arrays."""
    p = list(taps)
    for a, b in MEDIAN9_NETWORK:
        p[a], p[b] = np.minimum(p[a], p[b]), np.maximum(p[a], p[b])
    return p[4]


def unwrap(gray: np.ndarray, G: np.ndarray, ring_r: float, p: RefineParams) -> Polar:
    angles = np.arange(int(round(360.0 / p.step_deg))) * p.step_deg
    rho = np.linspace(0.2, 1.25, int(np.clip(ring_r, 24, 120)))
    P = polar_image(gray, G, angles, rho)
    return Polar(G, angles, rho, P, fine_structure(P, int(8 / p.step_deg) | 1))


def image_view(G: np.ndarray, off: np.ndarray, radius: float) -> np.ndarray:
    """Image pixels -> the frontal plane of frame ``G`` (of the crop at ``off``),
    ``radius`` (frame units) to 1."""
    shift = np.array([[1.0, 0.0, -off[0]], [0.0, 1.0, -off[1]], [0.0, 0.0, 1.0]])
    view = np.diag([1.0 / radius, 1.0 / radius, 1.0]) @ np.linalg.inv(G) @ shift
    return view / view[2, 2]
