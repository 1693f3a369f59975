"""Synthetic scenes: gauges on cluttered industrial backgrounds, each under its own
camera view, with exact ground truth per gauge.

Deterministic for a seed: ``render_scene(np.random.default_rng(seed), ...)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from pipeline.camera import rotation_matrix
from pipeline.geometry import warp_points
from pipeline.schema import DialLayout, Direction, GaugeSpec, Tick

from .synthetic import Face, add_glare, add_marker_beside, face_px_to_units, random_style, render_face

# (max value, number of major intervals) pairs that print as round numbers.
RANGES: tuple[tuple[float, int], ...] = (
    (1.0, 5),
    (1.0, 10),
    (1.6, 8),
    (2.5, 5),
    (4.0, 8),
    (6.0, 6),
    (10.0, 5),
    (10.0, 10),
    (16.0, 8),
    (25.0, 5),
    (40.0, 8),
    (60.0, 6),
    (100.0, 5),
    (100.0, 10),
    (160.0, 8),
    (250.0, 5),
    (400.0, 8),
)
UNITS = ("bar", "psi", "kPa", "MPa", "degC", "A", "V", "%")


@dataclass(frozen=True)
class SceneParams:
    image_wh: tuple[int, int] = (640, 480)
    max_gauges: int = 3
    radius_frac: tuple[float, float] = (0.04, 0.42)
    """Tick-arc radius over the shorter image side (log-uniform)."""
    max_tilt_deg: float = 70.0
    marker_prob: float = 0.2
    nonlinear_prob: float = 0.1
    ccw_prob: float = 0.1
    family: str = "train"
    rest_prob: float = 0.0
    """Chance that a gauge's needle rests on its start or end mark (an idle line, a
    pegged gauge: the end mark under the needle).  0 draws nothing extra, so the
    scenes of a seed stay as they were."""


@dataclass(frozen=True)
class GaugeTruth:
    spec: GaugeSpec
    value: float
    position: float
    keypoints: np.ndarray
    """(5, 2) image pixels."""
    visibility: np.ndarray
    """(5,) 2 visible in the image, 0 outside it."""
    box_xyxy: np.ndarray
    camera: dict[str, float]
    marker_id: int | None
    marker_corners: np.ndarray | None
    style_family: str
    face_to_image: np.ndarray
    """(3, 3) face units (tick-arc radius 1) -> image pixels."""

    def to_json(self) -> dict[str, Any]:
        return {
            "spec": self.spec.model_dump(mode="json"),
            "value": self.value,
            "position": self.position,
            "keypoints": self.keypoints.tolist(),
            "visibility": self.visibility.astype(int).tolist(),
            "box_xyxy": self.box_xyxy.tolist(),
            "camera": self.camera,
            "marker_id": self.marker_id,
            "marker_corners": None if self.marker_corners is None else self.marker_corners.tolist(),
            "style_family": self.style_family,
        }


@dataclass(frozen=True)
class Scene:
    image: np.ndarray
    gauges: list[GaugeTruth]


def random_spec(rng: np.random.Generator, params: SceneParams) -> tuple[GaugeSpec, int]:
    """A random gauge type and its number of major ticks."""
    top, n_major = RANGES[int(rng.integers(0, len(RANGES)))]
    lo = 0.0 if rng.random() < 0.85 else -top / 4
    direction = Direction.COUNTER_CLOCKWISE if rng.random() < params.ccw_prob else Direction.CLOCKWISE
    sweep = float(rng.choice([90.0, 180.0 + 60.0 * rng.random(), 240.0, 270.0, 270.0, 300.0]))
    layout = DialLayout.symmetric(sweep, direction)
    ticks = None
    if rng.random() < params.nonlinear_prob:
        # A compressed upper scale (e.g. a square-root or log-like dial).
        pos = np.linspace(0, 1, n_major + 1)[1:-1]
        vals = lo + (top - lo) * pos**1.8
        ticks = tuple(Tick(position=float(p), value=float(v)) for p, v in zip(pos, vals, strict=True))
    spec = GaugeSpec(
        name=f"synthetic-{int(sweep)}",
        unit=str(rng.choice(UNITS)),
        min_value=lo,
        max_value=top,
        direction=direction,
        layout=layout,
        ticks=ticks,
    )
    return spec, n_major


def random_background(rng: np.random.Generator, wh: tuple[int, int]) -> np.ndarray:
    """Walls, pipes, cables and boxes: clutter with edges and round shapes."""
    w, h = wh
    base = rng.integers(40, 200, 3).astype(np.float32)
    img = np.ones((h, w, 3), np.float32) * base
    noise = cv2.resize(rng.normal(0, 1, (h // 16 + 1, w // 16 + 1, 1)).astype(np.float32), (w, h))
    img += noise[..., None] * rng.uniform(5, 25)
    img += rng.normal(0, rng.uniform(1, 6), (h, w, 3)).astype(np.float32)
    for _ in range(int(rng.integers(0, 4))):  # boxes and panels
        x0, y0 = int(rng.integers(-w // 4, w)), int(rng.integers(-h // 4, h))
        x1, y1 = x0 + int(rng.integers(w // 10, w // 2)), y0 + int(rng.integers(h // 10, h // 2))
        cv2.rectangle(img, (x0, y0), (x1, y1), rng.integers(20, 230, 3).tolist(), -1)
    for _ in range(int(rng.integers(0, 4))):  # pipes: shaded thick bands
        thick = int(rng.integers(8, max(9, h // 5)))
        vertical = rng.random() < 0.5
        pos = int(rng.integers(0, w if vertical else h))
        colour = rng.integers(40, 220, 3).astype(np.float32)
        for k in range(thick):
            shade = 0.55 + 0.6 * np.sin(np.pi * (k + 0.5) / thick)
            c = np.clip(colour * shade, 0, 255).tolist()
            if vertical:
                cv2.line(img, (pos + k, 0), (pos + k, h), c, 1)
            else:
                cv2.line(img, (0, pos + k), (w, pos + k), c, 1)
    for _ in range(int(rng.integers(0, 5))):  # cables
        pts = np.cumsum(rng.normal(0, max(w, h) / 8, (6, 2)), axis=0) + rng.uniform(0, [w, h])
        cv2.polylines(
            img,
            [pts.astype(np.int32)],
            False,
            rng.integers(0, 80, 3).tolist(),
            int(rng.integers(2, 7)),
            cv2.LINE_AA,
        )
    for _ in range(int(rng.integers(0, 3))):  # round things that are not gauges
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.circle(img, c, int(rng.integers(5, h // 6)), rng.integers(20, 230, 3).tolist(), -1, cv2.LINE_AA)
    return np.clip(img, 0, 255).astype(np.uint8)


def _camera(
    rng: np.random.Generator, params: SceneParams, radius_px: float, center_px: np.ndarray, face: Face
) -> tuple[np.ndarray, dict[str, float]]:
    w, h = params.image_wh
    # Tilt mostly moderate, sometimes steep; random axis; roll mostly near upright.
    tilt = float(min(params.max_tilt_deg, abs(rng.normal(0, params.max_tilt_deg / 2.2))))
    phi = rng.uniform(0, 2 * np.pi)
    R_tilt = cv2.Rodrigues(np.array([np.cos(phi), np.sin(phi), 0.0]) * np.radians(tilt))[0]
    roll = float(rng.normal(0, 25) if rng.random() < 0.8 else rng.uniform(-180, 180))
    R = rotation_matrix(roll_deg=roll) @ R_tilt
    focal = float(max(w, h) * np.exp(rng.uniform(np.log(0.6), np.log(3.0))))
    distance = focal / radius_px
    K = np.array([[focal, 0, w / 2], [0, focal, h / 2], [0, 0, 1.0]])
    t = np.array(
        [(center_px[0] - w / 2) * distance / focal, (center_px[1] - h / 2) * distance / focal, distance]
    )
    H = K @ np.column_stack([R[:, 0], R[:, 1], t])
    H = H / H[2, 2]
    pitch = float(np.degrees(np.arctan2(R[2, 1], R[2, 2])))
    yaw = float(np.degrees(np.arcsin(np.clip(-R[2, 0], -1, 1))))
    return H @ face_px_to_units(face), {
        "tilt_deg": tilt,
        "roll_deg": roll,
        "pitch_deg": pitch,
        "yaw_deg": yaw,
        "focal_px": focal,
    }


def _overlap(a: np.ndarray, b: np.ndarray) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / max(1e-9, min((a[2] - a[0]) * (a[3] - a[1]), (b[2] - b[0]) * (b[3] - b[1])))


def _post(rng: np.random.Generator, img: np.ndarray) -> np.ndarray:
    out = img.astype(np.float32)
    h, w = img.shape[:2]
    # Lighting: a smooth gradient and a colour cast.
    gx, gy = np.meshgrid(np.linspace(-1, 1, w), np.linspace(-1, 1, h))
    a, b = rng.normal(0, 0.25, 2)
    light = 1.0 + a * gx + b * gy
    out *= light[..., None] * rng.uniform(0.6, 1.25) * rng.uniform(0.9, 1.1, 3)
    if rng.random() < 0.5:
        k = rng.uniform(0.3, 2.0)
        out = cv2.GaussianBlur(out, (0, 0), k)
    elif rng.random() < 0.3:
        n = int(rng.integers(3, 9))
        kernel = np.zeros((n, n), np.float32)
        kernel[n // 2, :] = 1.0 / n
        M = cv2.getRotationMatrix2D((n / 2 - 0.5, n / 2 - 0.5), float(rng.uniform(0, 180)), 1.0)
        kernel = cv2.warpAffine(kernel, M, (n, n))
        out = cv2.filter2D(out, -1, kernel / max(kernel.sum(), 1e-6))
    out += rng.normal(0, rng.uniform(0, 8), out.shape).astype(np.float32)
    out = np.clip(out, 0, 255).astype(np.uint8)
    if rng.random() < 0.7:
        q = int(rng.integers(35, 96))
        out = cv2.imdecode(cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, q])[1], cv2.IMREAD_COLOR)
    return out


FaceSource = Callable[[np.random.Generator], tuple[Face, GaugeSpec, float, float, str]]
"""Draws one gauge: (face with its keypoints, spec, value, position, style family)."""


def synthetic_face(
    rng: np.random.Generator, p: SceneParams, restyle: Callable | None = None
) -> tuple[Face, GaugeSpec, float, float, str]:
    """A procedural dial of a random style and scale (the default face source).
    ``restyle(style, spec, rng)``, where given, returns the style to draw instead
    (e.g. a benchmark's legible numerals), drawing from ``rng`` right after the style."""
    spec, n_major = random_spec(rng, p)
    style = random_style(rng, p.family)
    style = type(style)(**{**style.__dict__, "major_ticks": n_major})
    if restyle is not None:
        style = restyle(style, spec, rng)
    position = float(rng.uniform(0.0, 1.0))
    if p.rest_prob > 0 and rng.random() < p.rest_prob:
        position = float(rng.integers(0, 2))
    value = float(np.interp(position, spec.tick_table()[:, 0], spec.tick_table()[:, 1]))
    face = render_face(layout=spec.layout, position=position, spec=spec, size_px=384, style=style)
    return face, spec, value, position, p.family


def render_scene(
    rng: np.random.Generator, params: SceneParams | None = None, *, faces: FaceSource | None = None
) -> Scene:
    """One scene with 1 to ``max_gauges`` gauges (boxes do not overlap by more than 20 %).
    ``faces`` draws each gauge (default: :func:`synthetic_face`); cameras, glare,
    markers, shadows, backgrounds and the photo effects are the same for any source."""
    p = params or SceneParams()
    w, h = p.image_wh
    img = random_background(rng, p.image_wh).astype(np.float32)
    gauges: list[GaugeTruth] = []
    occupied: list[np.ndarray] = []
    n = int(rng.integers(1, p.max_gauges + 1))
    lo, hi = p.radius_frac
    for _ in range(n * 4):
        if len(gauges) >= n:
            break
        face, spec, value, position, family = faces(rng) if faces is not None else synthetic_face(rng, p)
        if rng.random() < 0.5:
            face = add_glare(face, rng, float(rng.uniform(0.2, 0.7)))
        marker_id = None
        if rng.random() < p.marker_prob:
            marker_id = int(rng.integers(0, 250))
            face = add_marker_beside(face, marker_id=marker_id, side_frac=float(rng.uniform(0.35, 0.55)))
        radius = float(np.exp(rng.uniform(np.log(lo), np.log(hi))) * min(w, h))
        center = rng.uniform([0.1 * w, 0.1 * h], [0.9 * w, 0.9 * h])
        H, cam = _camera(rng, p, radius, center, face)
        outline = warp_points(H, face.outline)
        if not np.all(np.isfinite(outline)):
            continue
        box = np.array([*outline.min(0), *outline.max(0)])
        clipped = np.array([max(box[0], 0), max(box[1], 0), min(box[2], w), min(box[3], h)])
        area = (box[2] - box[0]) * (box[3] - box[1])
        if clipped[2] <= clipped[0] or clipped[3] <= clipped[1]:
            continue
        if (clipped[2] - clipped[0]) * (clipped[3] - clipped[1]) < 0.7 * area:
            continue
        fh, fw = face.image.shape[:2]
        canvas = warp_points(H, np.array([[0, 0], [fw, 0], [fw, fh], [0, fh]], float))
        extent = np.array([*canvas.min(0), *canvas.max(0)]) if face.marker_corners is not None else box
        if any(_overlap(extent, e) > 0.1 for e in occupied):
            continue
        occupied.append(extent)
        # Soft shadow below the housing, then the gauge.
        shadow = np.zeros((h, w), np.float32)
        off = rng.normal(0, 0.08 * radius, 2)
        cv2.fillPoly(shadow, [np.round(outline + off).astype(np.int32)], 1.0)
        shadow = cv2.GaussianBlur(shadow, (0, 0), 0.1 * radius + 1) * rng.uniform(0.2, 0.6)
        img *= 1 - shadow[..., None]
        warped = cv2.warpPerspective(face.image, H, (w, h), flags=cv2.INTER_LINEAR)
        a = cv2.warpPerspective(face.alpha, H, (w, h), flags=cv2.INTER_LINEAR)[..., None]
        img = warped.astype(np.float32) * a + img * (1 - a)
        kpts = warp_points(H, face.keypoints)
        inside = (kpts[:, 0] >= 0) & (kpts[:, 0] < w) & (kpts[:, 1] >= 0) & (kpts[:, 1] < h)
        corners = None if face.marker_corners is None else warp_points(H, face.marker_corners)
        gauges.append(
            GaugeTruth(
                spec=spec,
                value=value,
                position=position,
                keypoints=kpts,
                visibility=np.where(inside, 2, 0),
                box_xyxy=clipped,
                camera=cam,
                marker_id=marker_id,
                marker_corners=corners,
                style_family=family,
                face_to_image=H @ np.linalg.inv(face_px_to_units(face)),
            )
        )
    return Scene(image=_post(rng, np.clip(img, 0, 255).astype(np.uint8)), gauges=gauges)
