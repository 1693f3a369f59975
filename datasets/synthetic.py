"""Synthetic analog dials with exact ground truth.

A dial face is drawn frontally (anti-aliased, sub-pixel coordinates) and then put
into a camera view with a plane homography; keypoints are projected from the
face with the same homography, so they are exact by construction.

Where the keypoints sit (the labeler uses the same definitions):

- ``start``, ``mid``, ``end``: on the tick arc (radius R, the outer end of the
  scale's tick marks) at the scale minimum, halfway along the sweep angle, and the
  scale maximum;
- ``center``: the needle's pivot (the centre of the dial);
- ``tip``: the pointed end of the needle (never the counterweight tail).

Styles come in two families: ``train`` (what the bundled model sees) and
``heldout`` (tick dots, numbers outside the arc, sword needles, coloured faces
with light print), kept apart so that evaluation measures generalisation.
:data:`STYLE_TABLE` lists every style option; a test renders each.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from pipeline.camera import look_at_homography
from pipeline.config import ARUCO_DICTIONARY
from pipeline.geometry import dial_point, warp_points
from pipeline.schema import DialLayout, GaugeSpec

_SHIFT = 4
_ONE = 1 << _SHIFT

NEEDLE_SHAPES = ("line", "tapered", "arrow", "sword")
FACE_KINDS = ("white", "cream", "black", "coloured")
BEZELS = ("chrome", "black", "painted", "none")
TICK_STYLES = ("line", "dot")
NUMBER_PLACES = ("inside", "outside")
FONTS = (
    cv2.FONT_HERSHEY_SIMPLEX,
    cv2.FONT_HERSHEY_DUPLEX,
    cv2.FONT_HERSHEY_COMPLEX,
    cv2.FONT_HERSHEY_TRIPLEX,
    cv2.FONT_HERSHEY_PLAIN,
    cv2.FONT_HERSHEY_SIMPLEX | cv2.FONT_ITALIC,
)

STYLE_TABLE: dict[str, tuple[str, ...]] = {
    "needle_shape": NEEDLE_SHAPES,
    "face_kind": FACE_KINDS,
    "bezel": BEZELS,
    "tick_style": TICK_STYLES,
    "number_place": NUMBER_PLACES,
}
"""Every categorical style option; tests/test_synthetic.py renders each value."""


def _fx(pt: np.ndarray) -> tuple[int, int]:
    return int(round(pt[0] * _ONE)), int(round(pt[1] * _ONE))


def _poly(points: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(points) * _ONE).astype(np.int32)


def _bar(img: np.ndarray, p0: np.ndarray, p1: np.ndarray, width: float, colour) -> None:
    """A straight bar with flat ends exactly at p0 and p1 (cv2.line's round caps would
    overshoot the end by half the width, and the keypoints sit at the ends)."""
    d = np.asarray(p1, float) - np.asarray(p0, float)
    n = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-9) * width / 2.0
    cv2.fillPoly(img, [_poly(np.array([p0 + n, p1 + n, p1 - n, p0 - n]))], colour, cv2.LINE_AA, _SHIFT)


@dataclass(frozen=True)
class DialStyle:
    face_bgr: tuple[int, int, int] = (235, 235, 230)
    ink_bgr: tuple[int, int, int] = (25, 25, 25)
    needle_bgr: tuple[int, int, int] = (20, 20, 170)
    bezel_bgr: tuple[int, int, int] = (90, 90, 90)
    face_kind: str = "white"
    bezel: str = "painted"
    needle_shape: str = "tapered"
    needle_width_frac: float = 0.025
    """Needle width at the hub as a fraction of the tick-arc radius R."""
    tip_radius_frac: float = 0.9
    tail_frac: float = 0.2
    """Counterweight tail length over R (0: none)."""
    tail_disc: bool = False
    cap_frac: float = 0.03
    cap_bgr: tuple[int, int, int] | None = None
    major_ticks: int = 10
    minor_per_major: int = 5
    tick_style: str = "line"
    tick_len_frac: float = 0.14
    tick_width_frac: float = 0.012
    arc_line: bool = True
    numbers: bool = True
    number_place: str = "inside"
    font: int = cv2.FONT_HERSHEY_SIMPLEX
    number_scale: float = 1.0
    bands: tuple[tuple[float, float, tuple[int, int, int]], ...] = ()
    """Coloured zones: (position from, position to, BGR)."""
    labels: tuple[str, ...] = ()
    """Printed text (unit, maker) drawn below and above the centre."""
    logo: bool = False
    dirt: float = 0.0
    """0 (clean) to 1 (very dirty): blotches and scratches."""
    family: str = "train"
    seed: int = 0
    extra: dict = field(default_factory=dict, compare=False)


@dataclass(frozen=True)
class Face:
    image: np.ndarray
    """(H, W, 3) uint8 BGR frontal face."""
    alpha: np.ndarray
    """(H, W) float32 in [0, 1]: 1 on the dial (and panel), 0 outside."""
    keypoints: np.ndarray
    """(5, 2) face pixels: start, mid, end, center, tip."""
    radius_px: float
    """Tick-arc radius R in face pixels."""
    outline: np.ndarray | None = None
    """(N, 2) face pixels on the bezel's outer edge (for the bounding box)."""
    marker_id: int | None = None
    marker_corners: np.ndarray | None = None
    """(4, 2) face pixels of an ArUco marker on the same plane: TL, TR, BR, BL."""


def _major_positions(spec: GaugeSpec | None, n_major: int) -> np.ndarray:
    if spec is not None and spec.ticks:
        return spec.tick_table()[:, 0]
    return np.linspace(0.0, 1.0, n_major + 1)


def _label_values(spec: GaugeSpec | None, positions: np.ndarray) -> list[str]:
    if spec is None:
        vals = positions * 100.0
    elif spec.ticks:
        vals = spec.tick_table()[:, 1]
    else:
        vals = spec.min_value + (spec.max_value - spec.min_value) * positions
    return [f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}" for v in vals]


def _draw_bezel(img: np.ndarray, alpha: np.ndarray, c: np.ndarray, s: int, st: DialStyle) -> None:
    r_out, r_in = 0.49 * s, 0.45 * s
    if st.bezel != "none":
        cv2.circle(alpha, _fx(c), int(r_out * _ONE), 255, -1, cv2.LINE_AA, _SHIFT)
        if st.bezel == "chrome":
            # Concentric rings from dark to light and back: a polished rim.
            for i, r in enumerate(np.linspace(r_out, r_in, 12)):
                g = int(110 + 120 * np.sin(np.pi * i / 11.0))
                cv2.circle(img, _fx(c), int(r * _ONE), (g, g, min(255, g + 6)), -1, cv2.LINE_AA, _SHIFT)
        else:
            colour = (20, 20, 22) if st.bezel == "black" else st.bezel_bgr
            cv2.circle(img, _fx(c), int(r_out * _ONE), colour, -1, cv2.LINE_AA, _SHIFT)
    else:
        cv2.circle(alpha, _fx(c), int(r_in * _ONE), 255, -1, cv2.LINE_AA, _SHIFT)
    cv2.circle(img, _fx(c), int(r_in * _ONE), st.face_bgr, -1, cv2.LINE_AA, _SHIFT)


def _draw_needle(img: np.ndarray, c: np.ndarray, a_deg: float, R: float, st: DialStyle) -> np.ndarray:
    tip = dial_point(a_deg, R * st.tip_radius_frac, c)[0]
    w = max(1.0, st.needle_width_frac * R)
    n = dial_point(a_deg + 90.0, 1.0, np.zeros(2))[0]
    tail = dial_point(a_deg + 180.0, R * st.tail_frac, c)[0] if st.tail_frac > 0 else c
    colour = st.needle_bgr
    if st.needle_shape == "line":
        _bar(img, tail, tip, max(1.0, w * 0.6), colour)
    elif st.needle_shape == "tapered":
        poly = np.array([tail + n * w / 2, tip, tail - n * w / 2])
        cv2.fillPoly(img, [_poly(poly)], colour, cv2.LINE_AA, _SHIFT)
    elif st.needle_shape == "arrow":
        head = dial_point(a_deg, R * st.tip_radius_frac * 0.82, c)[0]
        _bar(img, tail, head, max(1.0, w * 0.4), colour)
        poly = np.array([head + n * w * 0.9, tip, head - n * w * 0.9])
        cv2.fillPoly(img, [_poly(poly)], colour, cv2.LINE_AA, _SHIFT)
    elif st.needle_shape == "sword":
        wide = dial_point(a_deg, R * st.tip_radius_frac * 0.3, c)[0]
        poly = np.array([tail + n * w * 0.3, wide + n * w * 0.8, tip, wide - n * w * 0.8, tail - n * w * 0.3])
        cv2.fillPoly(img, [_poly(poly)], colour, cv2.LINE_AA, _SHIFT)
    else:
        raise ValueError(f"unknown needle_shape {st.needle_shape!r}; one of {NEEDLE_SHAPES}")
    if st.tail_disc and st.tail_frac > 0:
        cv2.circle(img, _fx(tail), int(w * 1.6 * _ONE), colour, -1, cv2.LINE_AA, _SHIFT)
    cap = st.cap_bgr or colour
    cv2.circle(img, _fx(c), int(max(w * 1.2, st.cap_frac * R) * _ONE), cap, -1, cv2.LINE_AA, _SHIFT)
    return tip


def _draw_dirt(img: np.ndarray, c: np.ndarray, s: int, st: DialStyle) -> None:
    rng = np.random.default_rng(st.seed + 991)
    layer = img.astype(np.float32)
    n = int(2 + 20 * st.dirt)
    mask = np.zeros(img.shape[:2], np.float32)
    for _ in range(n):
        p = c + rng.normal(0, 0.2 * s, 2)
        r = rng.uniform(0.01, 0.06) * s
        cv2.circle(mask, (int(p[0]), int(p[1])), int(r), float(rng.uniform(0.1, 0.5)), -1)
    mask = cv2.GaussianBlur(mask, (0, 0), 0.02 * s + 1) * st.dirt
    dirt_colour = np.array([40, 60, 70], np.float32)
    layer = layer * (1 - mask[..., None]) + dirt_colour * mask[..., None]
    for _ in range(int(10 * st.dirt)):
        p0 = c + rng.normal(0, 0.25 * s, 2)
        p1 = p0 + rng.normal(0, 0.05 * s, 2)
        cv2.line(layer, (int(p0[0]), int(p0[1])), (int(p1[0]), int(p1[1])), (200, 200, 200), 1, cv2.LINE_AA)
    img[:] = np.clip(layer, 0, 255).astype(np.uint8)


def _draw_ticks(img: np.ndarray, c: np.ndarray, R: float, st: DialStyle, majors, angle_at) -> int:
    """The major and minor ticks (dots or lines) and the arc line; returns the ticks' width."""
    thick = max(1, round(st.tick_width_frac * R))
    minors = []
    for a, b in itertools.pairwise(majors):
        minors.extend(np.linspace(a, b, st.minor_per_major + 1)[1:-1])
    for p, major in [(p, True) for p in majors] + [(p, False) for p in minors]:
        a = float(angle_at(p))
        outer = dial_point(a, R, c)[0]
        length = st.tick_len_frac * R * (1.0 if major else 0.5)
        inner = dial_point(a, R - length, c)[0]
        if st.tick_style == "dot":
            mid = (outer + inner) / 2
            rad = max(1.0, thick * (1.6 if major else 0.9))
            cv2.circle(img, _fx(mid), int(rad * _ONE), st.ink_bgr, -1, cv2.LINE_AA, _SHIFT)
        elif st.tick_style == "line":
            _bar(img, inner, outer, thick * (2 if major else 1), st.ink_bgr)
        else:
            raise ValueError(f"unknown tick_style {st.tick_style!r}; one of {TICK_STYLES}")
    if st.arc_line:
        arc = dial_point(np.linspace(angle_at(0.0), angle_at(1.0), 200), R, c)
        cv2.polylines(img, [_poly(arc)], False, st.ink_bgr, thick, cv2.LINE_AA, _SHIFT)
    return thick


def _draw_text(
    img: np.ndarray, c: np.ndarray, R: float, st: DialStyle, spec, majors, angle_at, thick: int
) -> None:
    """The numerals at the major ticks (inside or outside the arc) and the printed labels."""
    if st.numbers:
        if st.number_place not in NUMBER_PLACES:
            raise ValueError(f"unknown number_place {st.number_place!r}; one of {NUMBER_PLACES}")
        r_num = R * (0.7 if st.number_place == "inside" else 1.1)
        scale = 0.0022 * R * st.number_scale * (0.8 if st.number_place == "outside" else 1.0)
        for p, text in zip(majors, _label_values(spec, majors), strict=True):
            (tw, th), _ = cv2.getTextSize(text, st.font, scale, 1)
            pt = dial_point(float(angle_at(p)), r_num, c)[0]
            org = (int(pt[0] - tw / 2), int(pt[1] + th / 2))
            cv2.putText(img, text, org, st.font, scale, st.ink_bgr, max(1, thick), cv2.LINE_AA)
    for i, text in enumerate(st.labels[:2]):
        scale = 0.0018 * R
        (tw, th), _ = cv2.getTextSize(text, st.font, scale, 1)
        y = c[1] + (0.42 * R if i == 0 else -0.38 * R)
        cv2.putText(
            img, text, (int(c[0] - tw / 2), int(y + th / 2)), st.font, scale, st.ink_bgr, 1, cv2.LINE_AA
        )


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
    alpha = np.zeros((s, s), np.uint8)
    _draw_bezel(img, alpha, c, s, st)

    sign = 1.0 if layout.direction.value == "clockwise" else -1.0
    sweep = layout.sweep_deg

    def angle_at(p: float | np.ndarray) -> float | np.ndarray:
        return layout.start_deg + sign * sweep * np.asarray(p)

    for p0, p1, colour in st.bands:
        arc = dial_point(np.linspace(angle_at(p0), angle_at(p1), 60), R * 0.93, c)
        cv2.polylines(img, [_poly(arc)], False, colour, max(2, int(0.08 * R)), cv2.LINE_AA, _SHIFT)

    majors = _major_positions(spec, st.major_ticks)
    thick = _draw_ticks(img, c, R, st, majors, angle_at)
    _draw_text(img, c, R, st, spec, majors, angle_at, thick)
    if st.logo:
        p = c + np.array([0.0, -0.55 * R])
        tri = p + np.array([[0, -0.06], [0.06, 0.05], [-0.06, 0.05]]) * R
        cv2.fillPoly(img, [_poly(tri)], st.ink_bgr, cv2.LINE_AA, _SHIFT)
    if st.dirt > 0:
        _draw_dirt(img, c, s, st)

    a_needle = float(angle_at(position))
    tip = dial_point(a_needle, R * st.tip_radius_frac, c)[0]
    if draw_needle:
        tip = _draw_needle(img, c, a_needle, R, st)
    marks = dial_point([float(angle_at(0.0)), float(angle_at(0.5)), float(angle_at(1.0))], R, c)
    kpts = np.vstack([marks, c[None, :], tip[None, :]])
    outline = dial_point(
        np.linspace(0, 360, 72, endpoint=False), 0.49 * s if st.bezel != "none" else 0.45 * s, c
    )
    return Face(
        image=img, alpha=alpha.astype(np.float32) / 255.0, keypoints=kpts, radius_px=R, outline=outline
    )


def add_glare(face: Face, rng: np.random.Generator, strength: float = 0.5) -> Face:
    """A soft bright reflection on the glass (an elongated ellipse), moving with the dial."""
    s = face.image.shape[0]
    layer = np.zeros(face.image.shape[:2], np.float32)
    c = face.keypoints[3] + rng.normal(0, 0.15 * s, 2)
    axes = (int(rng.uniform(0.08, 0.3) * s), int(rng.uniform(0.02, 0.08) * s))
    cv2.ellipse(layer, (int(c[0]), int(c[1])), axes, float(rng.uniform(0, 180)), 0, 360, 1.0, -1)
    layer = cv2.GaussianBlur(layer, (0, 0), 0.03 * s + 1) * strength * (face.alpha > 0)
    out = face.image.astype(np.float32) * (1 - layer[..., None]) + 255.0 * layer[..., None]
    return replace(face, image=np.clip(out, 0, 255).astype(np.uint8))


def add_marker_beside(
    face: Face, *, marker_id: int = 7, side_frac: float = 0.5, dictionary: str = ARUCO_DICTIONARY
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
    return replace(face, image=img, alpha=alpha, marker_id=marker_id, marker_corners=corners)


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
    return H @ face_px_to_units(face)


def place_face(face: Face, H: np.ndarray, background: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Warp ``face`` into ``background`` (H, W, 3) with homography ``H`` (face px -> image
    px); returns the composed image and the projected keypoints (5, 2)."""
    h, w = background.shape[:2]
    warped = cv2.warpPerspective(face.image, H, (w, h), flags=cv2.INTER_LINEAR)
    a = cv2.warpPerspective(face.alpha, H, (w, h), flags=cv2.INTER_LINEAR)[..., None]
    out = (warped.astype(np.float32) * a + background.astype(np.float32) * (1 - a)).round().astype(np.uint8)
    return out, warp_points(H, face.keypoints)


def _contrasting(
    rng: np.random.Generator, against: tuple[int, int, int], options: list
) -> tuple[int, int, int]:
    lum = np.mean(against)
    good = [o for o in options if abs(np.mean(o) - lum) > 80]
    pool = good or options
    return tuple(int(v) for v in pool[int(rng.integers(0, len(pool)))])


def random_style(rng: np.random.Generator, family: str = "train") -> DialStyle:
    """A random style of the given family (``train`` or ``heldout``)."""
    if family not in ("train", "heldout"):
        raise ValueError(f"family must be 'train' or 'heldout', got {family!r}")
    held = family == "heldout"
    if held:
        kind = str(rng.choice(["coloured", "black"]))
    else:
        kind = str(rng.choice(["white", "white", "cream", "black", "coloured"]))
    if kind == "white":
        face = tuple(int(v) for v in rng.integers(225, 256, 3))
    elif kind == "cream":
        face = (int(rng.integers(170, 200)), int(rng.integers(215, 235)), int(rng.integers(235, 250)))
    elif kind == "black":
        face = tuple(int(v) for v in rng.integers(10, 45, 3))
    else:
        face = tuple(int(v) for v in rng.integers(60, 200, 3))
    ink = (240, 240, 240) if np.mean(face) < 120 else (15, 15, 15)
    needles = [(20, 20, 200), (10, 10, 10), (245, 245, 245), (0, 110, 230)]
    needle = _contrasting(rng, face, needles)
    shapes = ["sword"] if held else ["line", "tapered", "tapered", "arrow"]
    n_major = int(rng.integers(4, 11))
    bands: list = []
    if rng.random() < 0.35:
        p0 = float(rng.uniform(0.6, 0.85))
        bands.append((p0, 1.0, (30, 30, 210)))
        if rng.random() < 0.5:
            bands.append((0.0, float(rng.uniform(0.2, 0.5)), (40, 170, 40)))
    units = ["bar", "psi", "kPa", "MPa", "°C", "A", "V", "kg/cm2", "inHg", "%"]
    makers = ["WIKA", "ASHCROFT", "NUOVA", "BOURDON", "AFRISO", "BAUMER", "TECSIS", "ENFM"]
    labels = []
    if rng.random() < 0.8:
        labels.append(str(rng.choice(units)).replace("°", ""))
    if rng.random() < 0.5:
        labels.append(str(rng.choice(makers)))
    return DialStyle(
        face_bgr=face,
        ink_bgr=ink,
        needle_bgr=needle,
        bezel_bgr=tuple(int(v) for v in rng.integers(30, 200, 3)),
        face_kind=kind,
        bezel=str(rng.choice(BEZELS if not held else ["chrome", "black"])),
        needle_shape=str(rng.choice(shapes)),
        needle_width_frac=float(rng.uniform(0.02, 0.06)),
        tip_radius_frac=float(rng.uniform(0.75, 0.97)),
        tail_frac=float(rng.choice([0.0, rng.uniform(0.1, 0.35), rng.uniform(0.2, 0.45)])),
        tail_disc=bool(rng.random() < 0.25),
        cap_frac=float(rng.uniform(0.03, 0.12)),
        cap_bgr=None if rng.random() < 0.6 else tuple(int(v) for v in rng.integers(0, 255, 3)),
        major_ticks=n_major,
        minor_per_major=int(rng.integers(1, 6)),
        tick_style="dot" if held else "line",
        tick_len_frac=float(rng.uniform(0.08, 0.2)),
        tick_width_frac=float(rng.uniform(0.007, 0.02)),
        arc_line=bool(rng.random() < (0.2 if held else 0.6)),
        numbers=bool(rng.random() < 0.9),
        number_place="outside" if held else "inside",
        font=int(FONTS[int(rng.integers(0, len(FONTS)))]),
        number_scale=float(rng.uniform(0.7, 1.4)),
        bands=tuple(bands),
        labels=tuple(labels),
        logo=bool(rng.random() < 0.3),
        dirt=float(rng.choice([0.0, 0.0, rng.uniform(0.1, 0.8)])),
        family=family,
        seed=int(rng.integers(0, 2**31)),
    )
