"""Crop geometry for the second-stage keypoint model (pure: numpy and OpenCV).

A crop is a square view of one detection: the box's centre, a side of the box's
longer side times ``1 + 2 * margin``, optionally turned by ``rotation_deg`` and
scaled or shifted (training jitter, and the perturbations of the reliability
gate), resampled to ``size_px`` × ``size_px``.  It is one affine map
``A`` (2, 3), image pixels → crop pixels, so crop ↔ image coordinates are exact
(:func:`crop_to_image_xy` inverts :func:`image_to_crop_xy` to rounding error).

Conventions: pixel centres at integer coordinates, as ``cv2.warpAffine`` samples
(so the map of a pixel grid is the grid); points are (N, 2) float64, x right,
y down.  Parts of a crop beyond the image are filled with :data:`CROP_FILL`; a
box of zero or negative size, or with a non-finite coordinate, raises
:class:`~pipeline.errors.GeometryError`.
"""

from __future__ import annotations

import cv2
import numpy as np

from .errors import GeometryError

CROP_FILL = (114, 114, 114)
"""Grey outside the image (the detector's letterbox fill)."""
MIN_BOX_PX = 4.0
"""A box whose longer side is shorter than this holds no dial to crop."""


def crop_affine(
    box_xyxy: np.ndarray,
    *,
    size_px: int,
    margin: float,
    rotation_deg: float = 0.0,
    scale: float = 1.0,
    shift_xy: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """The (2, 3) affine map image pixels → crop pixels for a square crop of
    ``box_xyxy`` (4,): centre the box's centre plus ``shift_xy`` (fractions of the
    crop side), side ``max(w, h) * (1 + 2 margin) / scale``, turned by
    ``rotation_deg`` (counter-clockwise in the image, as ``cv2.getRotationMatrix2D``).

    >>> A = crop_affine(np.array([10.0, 10.0, 30.0, 30.0]), size_px=40, margin=0.0)
    >>> image_to_crop_xy(A, np.array([[20.0, 20.0]])).round(6).tolist()
    [[19.5, 19.5]]
    """
    b = np.asarray(box_xyxy, dtype=np.float64).reshape(4)
    if not np.all(np.isfinite(b)):
        raise GeometryError(f"box must be finite, got {b.tolist()}")
    w, h = b[2] - b[0], b[3] - b[1]
    if min(w, h) <= 0 or max(w, h) < MIN_BOX_PX:
        raise GeometryError(f"box {b.tolist()} is empty or smaller than {MIN_BOX_PX} px")
    if not (size_px >= 8 and margin >= 0 and scale > 0):
        raise GeometryError(f"size_px >= 8, margin >= 0, scale > 0 needed, got {size_px}, {margin}, {scale}")
    side = max(w, h) * (1.0 + 2.0 * margin) / scale
    k = size_px / side
    cx = (b[0] + b[2]) / 2 + shift_xy[0] * side
    cy = (b[1] + b[3]) / 2 + shift_xy[1] * side
    a = np.radians(rotation_deg)
    c, s = np.cos(a) * k, np.sin(a) * k
    # Rotate and scale about the crop centre: image (cx, cy) -> crop ((S - 1) / 2, (S - 1) / 2).
    half = (size_px - 1) / 2.0
    return np.array([[c, s, half - c * cx - s * cy], [-s, c, half + s * cx - c * cy]], dtype=np.float64)


def image_to_crop_xy(A: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(N, 2) image pixels → crop pixels under ``A`` (2, 3)."""
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return p @ A[:, :2].T + A[:, 2]


def crop_to_image_xy(A: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(N, 2) crop pixels → image pixels (the inverse of :func:`image_to_crop_xy`)."""
    inv = cv2.invertAffineTransform(np.asarray(A, dtype=np.float64))
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return p @ inv[:, :2].T + inv[:, 2]


def crop_pixels(image: np.ndarray, A: np.ndarray, size_px: int) -> np.ndarray:
    """The crop (size_px, size_px, 3) of a BGR ``image`` under ``A``; area-averaged
    when the crop shrinks the image by more than two (no aliasing of fine marks)."""
    return crops_pixels(image, [A], size_px)[0]


def crops_pixels(image: np.ndarray, affines: list[np.ndarray], size_px: int) -> list[np.ndarray]:
    """The crops of ``image`` under each of ``affines`` (image → crop, (2, 3)), e.g. the
    perturbed crops of one box.  Where they shrink the image by more than two, the
    part of the image under all of them (and a few pixels round it) is area-averaged
    once, to twice the finest crop's scale, and each crop is cut from that: shrinking
    the whole of a 1280 × 960 photo once per crop took most of the reader's time."""
    As = [np.asarray(A, dtype=np.float64) for A in affines]
    ks = [float(np.sqrt(abs(np.linalg.det(A[:, :2])))) for A in As]
    if not As:
        return []
    k = max(ks)
    if k >= 0.5:
        return [_warp(image, A, size_px) for A in As]
    h, w = image.shape[:2]
    square = np.array([[0, 0], [size_px, 0], [0, size_px], [size_px, size_px]], float) - 0.5
    corners = np.vstack([crop_to_image_xy(A, square) for A in As])
    pad = 2.0 / k  # the area filter's reach
    x0, y0 = (int(np.clip(np.floor(v - pad), 0, m)) for v, m in zip(corners.min(0), (w, h), strict=True))
    x1, y1 = (int(np.clip(np.ceil(v + pad), 0, m)) for v, m in zip(corners.max(0), (w, h), strict=True))
    if x1 - x0 < 1 or y1 - y0 < 1:  # wholly outside the image: all fill
        return [np.full((size_px, size_px, 3), CROP_FILL, dtype=image.dtype) for _ in As]
    rw, rh = x1 - x0, y1 - y0
    small = cv2.resize(
        image[y0:y1, x0:x1],
        (max(1, round(rw * 2 * k)), max(1, round(rh * 2 * k))),
        interpolation=cv2.INTER_AREA,
    )
    fx, fy = small.shape[1] / rw, small.shape[0] / rh
    # Pixel centres: small u = fx (x - x0 + 0.5) - 0.5, so x = (u + 0.5) / fx - 0.5 + x0.
    to_image = np.array([[1 / fx, 0, 0.5 / fx - 0.5 + x0], [0, 1 / fy, 0.5 / fy - 0.5 + y0], [0, 0, 1.0]])
    return [_warp(small, A @ to_image, size_px) for A in As]


def _warp(image: np.ndarray, A: np.ndarray, size_px: int) -> np.ndarray:
    return cv2.warpAffine(
        image,
        A,
        (size_px, size_px),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=CROP_FILL,
    )


def crops_to_input(crops_bgr: np.ndarray) -> np.ndarray:
    """(N, S, S, 3) uint8 BGR crops -> (N, 3, S, S) float32 RGB in [0, 1]: the crop
    model's input (metadata ``normalisation``: RGB, /255).  One channel at a time into
    the output: the same values as a transpose, cast and divide, a sixth of the time."""
    crops_bgr = np.asarray(crops_bgr)
    out = np.empty((crops_bgr.shape[0], 3, *crops_bgr.shape[1:3]), np.float32)
    for i in range(3):
        np.divide(crops_bgr[..., 2 - i], 255.0, out=out[:, i], dtype=np.float32)
    return out


def cell_centres(n: int, stride: int) -> np.ndarray:
    """Crop-pixel centres (n,) of the cells of a stride-``stride`` grid along one axis."""
    return np.arange(n) * stride + (stride - 1) / 2


NEEDLE_CONE_DEG = 20.0
"""The needle mask's cells count within this angle of the keypoints' needle (the
mask turns the needle, it does not pick another one)."""
NEEDLE_RADII = (0.25, 1.1)
"""... and between these fractions of the keypoints' needle length from the centre
(the hub and the face beyond the tip are not the needle's direction)."""
NEEDLE_MIN_MASS = 2.0
"""Below this much mask probability (cells) in the cone, the keypoints' tip stays."""


def needle_tip_from_mask(
    mask: np.ndarray, centre_xy: np.ndarray, tip_xy: np.ndarray, stride: int
) -> np.ndarray | None:
    """The tip (2,) turned to the needle mask's direction about ``centre_xy``, its
    distance from the centre kept; None when the mask holds too little needle in the
    cone about the keypoints' direction (:data:`NEEDLE_MIN_MASS`).

    ``mask`` (h, w): the needle's probability in each cell of a stride-``stride``
    grid over the crop (cell (i, j) centred on crop pixel ``stride * j +
    (stride - 1) / 2``); points in crop pixels.  The direction is the mean of the
    cells' directions weighted by probability times distance (farther cells fix
    the angle better): the whole visible needle, not one tip point."""
    c, t = np.asarray(centre_xy, float), np.asarray(tip_xy, float)
    length = float(np.linalg.norm(t - c))
    if not np.isfinite(length) or length < stride:
        return None
    h, w = mask.shape
    xs, ys = cell_centres(w, stride), cell_centres(h, stride)
    dx, dy = xs[None, :] - c[0], ys[:, None] - c[1]
    r = np.hypot(dx, dy)
    base = np.arctan2(t[1] - c[1], t[0] - c[0])
    rel = (np.arctan2(dy, dx) - base + np.pi) % (2 * np.pi) - np.pi
    lo, hi = NEEDLE_RADII
    inside = (r >= lo * length) & (r <= hi * length) & (np.abs(rel) <= np.radians(NEEDLE_CONE_DEG))
    p = np.where(inside, mask, 0.0)
    if float(p.sum()) < NEEDLE_MIN_MASS:
        return None
    wr = p * r
    turn = float(np.arctan2((wr * np.sin(rel)).sum(), (wr * np.cos(rel)).sum()))
    a = base + turn
    return c + length * np.array([np.cos(a), np.sin(a)])


PEAK_HALF_CELLS = 3
"""Half side, in heatmap cells, of the window about a mark heatmap's peak that
places start and end."""


def marks_from_heatmaps(heatmaps: np.ndarray, keypoints_xy: np.ndarray, stride: int) -> np.ndarray:
    """The keypoints (5, 2) with the scale marks placed where their heatmaps commit.

    ``heatmaps`` (5, h, w): each keypoint's probability over the cells of a
    stride-``stride`` grid (cell (i, j) centred on crop pixel ``stride * j +
    (stride - 1) / 2``); ``keypoints_xy``: the heatmaps' means (the soft-argmax),
    crop pixels.  On real photos the marks' heatmaps spread along the scale's arc,
    and start's often has a second mode at end's place: their mean lies inside the
    circle, or between the two ends (a quarter of the real development gauges had
    marks under radius ratio 0.4 that way, 1 % with this decoding;
    ``docs/experiments/2026-12-18-crop-marks-at-peak.md``).  Start and end are the
    mean of the (2 :data:`PEAK_HALF_CELLS` + 1)² cells about their peak; mid keeps
    its mean's direction from the centre (the arc's middle) at the heatmap's mean
    distance from the centre.  Centre and tip are left as they are."""
    hm = np.asarray(heatmaps, dtype=np.float64)
    out = np.array(keypoints_xy, dtype=np.float64, copy=True)
    _, h, w = hm.shape
    xs, ys = cell_centres(w, stride), cell_centres(h, stride)
    for k in (0, 2):
        iy, ix = np.unravel_index(int(np.argmax(hm[k])), (h, w))
        y0, y1 = max(iy - PEAK_HALF_CELLS, 0), iy + PEAK_HALF_CELLS + 1
        x0, x1 = max(ix - PEAK_HALF_CELLS, 0), ix + PEAK_HALF_CELLS + 1
        win = hm[k, y0:y1, x0:x1]
        mass = float(win.sum())
        if mass > 0:
            out[k] = [(win.sum(0) * xs[x0:x1]).sum() / mass, (win.sum(1) * ys[y0:y1]).sum() / mass]
    c = out[3]
    mid = hm[1]
    total = float(mid.sum())
    u = out[1] - c
    norm = float(np.linalg.norm(u))
    if total > 0 and norm > 1e-6:
        r = np.hypot(xs[None, :] - c[0], ys[:, None] - c[1])
        out[1] = c + u / norm * float((mid * r).sum() / total)
    return out
