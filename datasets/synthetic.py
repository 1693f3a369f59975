"""Synthetic analog dials with exact ground truth.

A dial face is drawn frontally (anti-aliased, sub-pixel coordinates) and then put
into a camera view with a plane homography; keypoints are projected from the
face with the same homography, so they are exact by construction.

Where the keypoints sit (keep the labeler's definitions the same):

- ``start``, ``mid``, ``end``: the outer end of the scale's minimum, halfway and
  maximum tick marks, i.e. on the tick arc of radius R;
- ``center``: the needle's pivot (the centre of the dial);
- ``tip``: the pointed end of the needle (not the counterweight tail).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.camera import look_at_homography
from pipeline.geometry import dial_point, warp_points
from pipeline.schema import DialLayout, GaugeSpec

_SHIFT = 4
_ONE = 1 << _SHIFT


def _fx(pt: np.ndarray) -> tuple[int, int]:
    return int(round(pt[0] * _ONE)), int(round(pt[1] * _ONE))


@dataclass(frozen=True)
class DialStyle:
    face_bgr: tuple[int, int, int] = (235, 235, 230)
    ink_bgr: tuple[int, int, int] = (25, 25, 25)
    needle_bgr: tuple[int, int, int] = (20, 20, 170)
    bezel_bgr: tuple[int, int, int] = (90, 90, 90)
    needle_width_frac: float = 0.025
    """Needle width at the hub as a fraction of the tick-arc radius."""
    tip_radius_frac: float = 0.9
    tail_frac: float = 0.2
    major_ticks: int = 10
    minor_per_major: int = 5
    numbers: bool = True


@dataclass(frozen=True)
class Face:
    image: np.ndarray
    """(S, S, 3) uint8 BGR frontal face."""
    alpha: np.ndarray
    """(S, S) float32 in [0, 1]: 1 on the dial, 0 outside the bezel."""
    keypoints: np.ndarray
    """(5, 2) face pixels: start, mid, end, center, tip."""
    radius_px: float
    """Tick-arc radius in face pixels."""
    marker_id: int | None = None
    marker_corners: np.ndarray | None = None
    """(4, 2) face pixels of an ArUco marker on the same plane: TL, TR, BR, BL."""


def render_face(
    *,
    layout: DialLayout,
    position: float,
    spec: GaugeSpec | None = None,
    size_px: int = 512,
    style: DialStyle | None = None,
    draw_needle: bool = True,
) -> Face:
    """Draw a frontal dial with the needle at ``position`` (fraction of the sweep)."""
    st = style or DialStyle()
    s = size_px
    c = np.array([s / 2.0, s / 2.0])
    R = 0.38 * s
    img = np.zeros((s, s, 3), np.uint8)
    cv2.circle(img, _fx(c), int(0.49 * s * _ONE), st.bezel_bgr, -1, cv2.LINE_AA, _SHIFT)
    cv2.circle(img, _fx(c), int(0.45 * s * _ONE), st.face_bgr, -1, cv2.LINE_AA, _SHIFT)
    alpha = np.zeros((s, s), np.uint8)
    cv2.circle(alpha, _fx(c), int(0.49 * s * _ONE), 255, -1, cv2.LINE_AA, _SHIFT)

    sign = 1.0 if layout.direction.value == "clockwise" else -1.0
    sweep = layout.sweep_deg

    def angle_at(p: float) -> float:
        return layout.start_deg + sign * sweep * p

    n_minor = st.major_ticks * st.minor_per_major
    thick = max(1, round(0.012 * R))
    for i in range(n_minor + 1):
        p = i / n_minor
        major = i % st.minor_per_major == 0
        a = angle_at(p)
        outer = dial_point(a, R, c)[0]
        inner = dial_point(a, R * (0.86 if major else 0.93), c)[0]
        cv2.line(img, _fx(inner), _fx(outer), st.ink_bgr, thick * (2 if major else 1), cv2.LINE_AA, _SHIFT)
    # Arc along the outer tick ends.
    arc = dial_point(np.linspace(angle_at(0), angle_at(1), 200), R, c)
    cv2.polylines(img, [np.round(arc * _ONE).astype(np.int32)], False, st.ink_bgr, thick, cv2.LINE_AA, _SHIFT)
    if st.numbers:
        lo, hi = (spec.min_value, spec.max_value) if spec is not None else (0.0, 100.0)
        for i in range(st.major_ticks + 1):
            p = i / st.major_ticks
            value = lo + (hi - lo) * p
            text = f"{value:g}"
            scale = 0.0022 * R
            (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
            pt = dial_point(angle_at(p), R * 0.7, c)[0]
            org = (int(pt[0] - tw / 2), int(pt[1] + th / 2))
            cv2.putText(
                img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, st.ink_bgr, max(1, thick), cv2.LINE_AA
            )

    a_needle = angle_at(position)
    tip = dial_point(a_needle, R * st.tip_radius_frac, c)[0]
    if draw_needle:
        tail = dial_point(a_needle + 180.0, R * st.tail_frac, c)[0]
        w = st.needle_width_frac * R
        normal = dial_point(a_needle + 90.0, w / 2.0, np.zeros(2))[0]
        poly = np.array([tail + normal, tail - normal, tip], dtype=np.float64)
        cv2.fillPoly(img, [np.round(poly * _ONE).astype(np.int32)], st.needle_bgr, cv2.LINE_AA, _SHIFT)
        cv2.circle(img, _fx(c), int(w * 1.2 * _ONE), st.needle_bgr, -1, cv2.LINE_AA, _SHIFT)
    marks = dial_point([angle_at(0.0), angle_at(0.5), angle_at(1.0)], R, c)
    kpts = np.vstack([marks, c[None, :], tip[None, :]])
    return Face(image=img, alpha=alpha.astype(np.float32) / 255.0, keypoints=kpts, radius_px=R)


def add_marker_beside(
    face: Face, *, marker_id: int = 7, side_frac: float = 0.5, dictionary: str = "DICT_ARUCO_ORIGINAL"
) -> Face:
    """Widen the face's canvas with a white panel holding an ArUco marker to the
    right of the dial, on the same plane.  ``side_frac``: marker side over dial size."""
    s = face.image.shape[0]
    side = int(round(side_frac * s))
    quiet = max(4, side // 6)
    w = s + side + 3 * quiet
    img = np.full((s, w, 3), 255, np.uint8)
    a = face.alpha[..., None]
    img[:, :s] = (face.image * a + img[:, :s] * (1 - a)).astype(np.uint8)
    dic = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    marker = cv2.aruco.generateImageMarker(dic, marker_id, side)
    x0, y0 = s + quiet * 2, (s - side) // 2
    img[y0 : y0 + side, x0 : x0 + side] = marker[..., None]
    alpha = np.ones((s, w), np.float32)
    # Corners at pixel edges: pixel (i, j) covers [j - 0.5, j + 0.5] in OpenCV's convention.
    corners = np.array(
        [
            [x0 - 0.5, y0 - 0.5],
            [x0 + side - 0.5, y0 - 0.5],
            [x0 + side - 0.5, y0 + side - 0.5],
            [x0 - 0.5, y0 + side - 0.5],
        ]
    )
    return Face(
        image=img,
        alpha=alpha,
        keypoints=face.keypoints,
        radius_px=face.radius_px,
        marker_id=marker_id,
        marker_corners=corners,
    )


def face_px_to_units(face: Face) -> np.ndarray:
    """(3, 3) map from face pixels to face units (tick-arc radius 1, dial centre at 0)."""
    cx, cy = face.keypoints[3]
    r = face.radius_px
    return np.array([[1 / r, 0, -cx / r], [0, 1 / r, -cy / r], [0, 0, 1.0]])


def face_to_image_homography(
    face: Face,
    *,
    image_wh: tuple[int, int],
    radius_px: float,
    focal_px: float,
    roll_deg: float = 0.0,
    pitch_deg: float = 0.0,
    yaw_deg: float = 0.0,
    offset_px: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """Homography (3, 3) from face pixels to image pixels for a camera whose view of
    the frontal dial would show the tick arc at ``radius_px``."""
    A = face_px_to_units(face)
    distance = focal_px / radius_px
    H = look_at_homography(
        image_wh=image_wh,
        focal_px=focal_px,
        distance=distance,
        roll_deg=roll_deg,
        pitch_deg=pitch_deg,
        yaw_deg=yaw_deg,
        offset_px=offset_px,
    )
    return H @ A


def place_face(face: Face, H: np.ndarray, background: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Warp ``face`` into ``background`` (H, W, 3) with homography ``H`` (face px -> image
    px); returns the composed image and the projected keypoints (5, 2)."""
    h, w = background.shape[:2]
    warped = cv2.warpPerspective(face.image, H, (w, h), flags=cv2.INTER_LINEAR)
    a = cv2.warpPerspective(face.alpha, H, (w, h), flags=cv2.INTER_LINEAR)[..., None]
    out = (warped.astype(np.float32) * a + background.astype(np.float32) * (1 - a)).round().astype(np.uint8)
    return out, warp_points(H, face.keypoints)


def random_style(rng: np.random.Generator) -> DialStyle:
    """A plain random style (faces light or dark, needles of three colours)."""
    dark = rng.random() < 0.25
    face = tuple(int(v) for v in (rng.integers(15, 50, 3) if dark else rng.integers(200, 250, 3)))
    ink = (235, 235, 235) if dark else (20, 20, 20)
    needle = [(20, 20, 190), (15, 15, 15), (240, 240, 240)][int(rng.integers(0, 3))]
    if needle == face or (dark and needle == (15, 15, 15)):
        needle = (20, 20, 190)
    return DialStyle(
        face_bgr=face,
        ink_bgr=ink,
        needle_bgr=needle,
        bezel_bgr=tuple(int(v) for v in rng.integers(40, 160, 3)),
        needle_width_frac=float(rng.uniform(0.02, 0.05)),
        tip_radius_frac=float(rng.uniform(0.75, 0.95)),
        major_ticks=int(rng.integers(4, 11)),
        minor_per_major=int(rng.integers(2, 6)),
    )
