"""The crop keypoint model's training data: pools of context crops and the jittered,
coloured crops cut from them (numpy and OpenCV; no torch).

Pools of *context* crops (wider than the model's, ``CONTEXT_MARGIN``) are rendered
once; every training step cuts a freshly jittered crop from them (scale, shift,
rotation: stage-1 boxes as they really are), so rendering does not compete with
training for the two cores.  Synthetic scenes (:mod:`datasets.scene`) give all five
points; real photos (``../shared/data/real-needles``, train split only) the centre
and tip, the marks masked (not labelled).  The needle mask is supervised by the
real needles' own polygons, and on synthetic crops by a tapered quad from the
hub's edge to the tip (:func:`needle_quad`).  The training loop and the export:
:mod:`datasets.crop_model`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from pipeline.crop import crop_affine, crop_pixels, image_to_crop_xy
from pipeline.errors import GeometryError
from pipeline.geometry import cw_delta_deg, dial_angle_deg, dial_point

from .crop_net import CROP_SIZE, STRIDE
from .eye_labels import eye_key
from .yolo_pose import PoseLabel

CROP_MARGIN = 0.25
CONTEXT_SIZE = 256
CONTEXT_MARGIN = 0.6
"""Pool crops keep this much context so that the jittered crops stay inside them."""


@dataclass(frozen=True)
class Jitter:
    """How far a training crop strays from the box (the stage-1 boxes' error)."""

    scale: tuple[float, float] = (0.8, 1.25)
    shift: float = 0.06
    """Standard deviation of the centre's shift, as a fraction of the crop side."""
    rotation_deg: float = 15.0


SYNTHETIC_JITTER = Jitter()
REAL_JITTER = Jitter(scale=(0.7, 1.4), shift=0.1, rotation_deg=15.0)
"""Real photos' boxes are squares about the labelled centre (the sources have no
gauge boxes): jittered more, so the centre is not handed to the model."""


@dataclass
class Pool:
    """Context crops with keypoints: ``images`` (N, S, S, 3) uint8 BGR, ``keypoints``
    (N, 5, 2) context pixels, ``labelled`` (N, 5) 1 where a keypoint is labelled,
    ``visible`` (N, 5) 1 visible / 0 outside, ``boxes`` (N, 4) the box in context
    pixels, ``real`` (N,) 1 for real photos, ``needles`` (N, NEEDLE_POINTS, 2) the needle's
    outline in context pixels (pools saved without it take :func:`needle_quad`)."""

    images: np.ndarray
    keypoints: np.ndarray
    labelled: np.ndarray
    visible: np.ndarray
    boxes: np.ndarray
    real: np.ndarray
    needles: np.ndarray

    def __len__(self) -> int:
        return len(self.images)

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, **self.__dict__)
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> Pool:
        with np.load(path) as z:
            fields = {k: z[k] for k in ("images", "keypoints", "labelled", "visible", "boxes", "real")}
            if "needles" in z:
                fields["needles"] = z["needles"]
            else:
                kp = fields["keypoints"]
                fields["needles"] = (
                    np.stack([needle_quad(k[3], k[4]) for k in kp])
                    if len(kp)
                    else np.zeros((0, NEEDLE_POINTS, 2))
                )
        return cls(**fields)

    @classmethod
    def concat(cls, pools: list[Pool]) -> Pool:
        return cls(**{k: np.concatenate([getattr(p, k) for p in pools]) for k in cls.__dataclass_fields__})


NEEDLE_QUAD = (0.1, 0.03, 0.012)
"""The synthetic needle's outline for the mask: from this fraction of the way out
from the pivot (the hub's edge, where the real polygons start), half-widths at
that end and at the tip in needle lengths (the renderer's needles are 2-6 % of
the dial radius wide)."""


NEEDLE_POINTS = 8
"""A pool's needle outlines have this many points (the real polygons 4 or 5 and their
first repeated; shorter outlines repeat their last point, which draws the same)."""


def needle_outline(points: np.ndarray) -> np.ndarray:
    """(NEEDLE_POINTS, 2) of an outline of at most that many points."""
    pts = np.asarray(points, float).reshape(-1, 2)
    if not 1 <= len(pts) <= NEEDLE_POINTS:
        raise ValueError(f"a needle outline has 1-{NEEDLE_POINTS} points, got {len(pts)}")
    return np.concatenate([pts, np.repeat(pts[-1:], NEEDLE_POINTS - len(pts), axis=0)])


def needle_quad(centre: np.ndarray, tip: np.ndarray) -> np.ndarray:
    """(NEEDLE_POINTS, 2) a tapered quad from the hub's edge to the tip (:data:`NEEDLE_QUAD`)."""
    start, w0, w1 = NEEDLE_QUAD
    d = np.asarray(tip, float) - np.asarray(centre, float)
    n = np.array([-d[1], d[0]])
    base = centre + start * d
    return needle_outline(np.array([base + w0 * n, tip + w1 * n, tip - w1 * n, base - w0 * n]))


def needle_mask_target(quad_px: np.ndarray, size: int = CROP_SIZE, stride: int = STRIDE) -> np.ndarray:
    """(size / stride)² the area of the needle outline ``quad_px`` (crop pixels) in each
    heatmap cell, 0-1: filled and outlined anti-aliased at the crop's resolution (the
    outline, so that a needle thinner than a pixel still marks its cells), then averaged."""
    canvas = np.zeros((size, size), np.uint8)
    pts = np.round(np.asarray(quad_px, float) * 16).astype(np.int32)
    cv2.fillPoly(canvas, [pts], 255, lineType=cv2.LINE_AA, shift=4)
    cv2.polylines(canvas, [pts], True, 255, 1, cv2.LINE_AA, shift=4)
    cells = size // stride
    return cv2.resize(canvas.astype(np.float32) / 255.0, (cells, cells), interpolation=cv2.INTER_AREA)


def _context(
    image: np.ndarray, box: np.ndarray, kp: np.ndarray, needle: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    A = crop_affine(box, size_px=CONTEXT_SIZE, margin=CONTEXT_MARGIN)
    corners = image_to_crop_xy(A, box.reshape(2, 2))
    crop = crop_pixels(image, A, CONTEXT_SIZE)
    return crop, image_to_crop_xy(A, kp), corners.reshape(4), image_to_crop_xy(A, needle)


def synthetic_pool(seeds: range, *, params=None, progress=None) -> Pool:
    """Context crops of every gauge in the scenes of ``seeds`` (one scene a seed)."""
    from .scene import SceneParams, render_scene

    p = params or SceneParams()
    out: dict[str, list] = {k: [] for k in Pool.__dataclass_fields__}
    for n, seed in enumerate(seeds, 1):
        scene = render_scene(np.random.default_rng(seed), p)
        for g in scene.gauges:
            try:
                img, kp, box, quad = _context(
                    scene.image, g.box_xyxy, g.keypoints, needle_quad(g.keypoints[3], g.keypoints[4])
                )
            except GeometryError:
                continue
            out["images"].append(img)
            out["keypoints"].append(kp)
            out["labelled"].append(np.ones(5))
            out["visible"].append((g.visibility > 0).astype(float))
            out["boxes"].append(box)
            out["real"].append(0.0)
            out["needles"].append(quad)
        if progress is not None:
            progress(n, len(seeds))
    return Pool(**{k: np.asarray(v) for k, v in out.items()})


def real_pool(
    root: Path,
    split: str = "train",
    *,
    detector: Path | None = None,
    conf: float = 0.05,
    pivots: bool = True,
    eye: dict | None = None,
) -> Pool:
    """Context crops of the real needle photos of ``root/*/split`` (centre, tip and the
    needle's polygon).  With ``pivots``, each centre is the needle's pivot as
    :func:`datasets.real_needles.with_marks_pivots` estimates it (the synthetic
    crops' centre), not the polygon's wide end, which lies short of it: the two
    taught different points before.

    Each needle is cut about its square needle box (the sources have no gauge
    boxes); with ``detector`` (a stage-1 ONNX model) also about the stage-1 box that
    holds its centre at score >= ``conf``, so that training sees the real framing
    the reader hands the model (v1 read the development set's tips better on the
    detector's boxes than on the needle boxes it was trained on: 61 against 48 %).

    ``eye`` (:func:`datasets.eye_labels.load_eye_labels`) adds the by-eye labels:
    the scale's start and end marks, labelled where given (the mid mark halfway
    along the arc between them), and the pivot by eye in place of the estimate, on
    the needle that turns about it (:func:`with_eye_labels`)."""
    from pipeline.detector import PoseModel

    from .real_needles import load_split, with_marks_pivots

    stage1 = PoseModel(detector) if detector is not None else None
    out: dict[str, list] = {k: [] for k in Pool.__dataclass_fields__}
    for source in sorted(p for p in Path(root).iterdir() if (p / split).is_dir()):
        for sample in load_split(source, split):
            image = cv2.imread(str(sample.image_path), cv2.IMREAD_COLOR)
            dets = stage1.predict(image, conf=conf) if stage1 is not None else []
            labels = with_marks_pivots(image, sample.labels, source.name)[0] if pivots else sample.labels
            if eye is not None:
                labels = with_eye_labels(labels, eye.get(eye_key(sample.image_path)), image.shape[1::-1])
            for lb, polygon in zip(labels, sample.polygons, strict=True):
                boxes = [lb.box_xyxy]
                holding = box_holding(dets, lb.keypoints[3])
                if holding is not None:
                    boxes.append(holding.box_xyxy)
                for box in boxes:
                    try:
                        img, kp, ctx_box, quad = _context(image, box, lb.keypoints, needle_outline(polygon))
                    except GeometryError:
                        continue
                    out["images"].append(img)
                    out["keypoints"].append(kp)
                    out["labelled"].append((lb.visibility > 0).astype(float))
                    out["visible"].append((lb.visibility > 0).astype(float))
                    out["boxes"].append(ctx_box)
                    out["real"].append(1.0)
                    out["needles"].append(quad)
    return Pool(**{k: np.asarray(v) for k, v in out.items()})


TIP_BY_EYE_REACH = 0.35
"""A tip by eye replaces the sources' within this share of the needle's length of it
(further off it is another needle's, or the counterweight's)."""


def with_eye_labels(labels: list, lab, image_wh: tuple[int, int]) -> list:
    """``labels`` (pose labels of one photo's needles) with the by-eye ``lab``
    (:class:`datasets.eye_labels.EyeLabel`, or None: unchanged) on the needles that
    turn about its pivot (label centre within 25 % of the needle's length of it):
    their centre moved to the pivot by eye (box recentred), the tip moved to the tip
    by eye where one is given within ``TIP_BY_EYE_REACH`` of the sources' (the same
    end of this needle: the sources' tips fall short of the visible tip on most of
    their disagreements with the eye, ``docs/experiments/2026-12-22-reviewed-labels-strip-n2.md``),
    the start and end marks set and labelled where given and inside the photo, and
    the mid mark halfway along the arc between them where the direction is known
    (:func:`_mid_on_arc`)."""
    from .real_needles import needle_box

    if lab is None or lab.centre is None or lab.quality == "unreadable":
        return labels
    w, h = image_wh
    out = []
    for lb in labels:
        kp, vis = lb.keypoints.copy(), lb.visibility.copy()
        length = float(np.linalg.norm(kp[4] - kp[3]))
        if length <= 0 or np.linalg.norm(kp[3] - lab.centre) > 0.25 * length:
            out.append(lb)
            continue
        kp[3], vis[3] = lab.centre, 2
        if lab.tip is not None and np.linalg.norm(lab.tip - kp[4]) <= TIP_BY_EYE_REACH * length:
            kp[4] = lab.tip
        for i, p in ((0, lab.start), (2, lab.end), (1, _mid_on_arc(lab))):
            if p is not None and 0 <= p[0] < w and 0 <= p[1] < h:
                kp[i], vis[i] = p, 2
        box = needle_box(kp[3], kp[4], image_wh)
        out.append(PoseLabel(class_id=lb.class_id, box_xyxy=box, keypoints=kp, visibility=vis))
    return out


def _mid_on_arc(lab) -> np.ndarray | None:
    """The mid mark of a by-eye label: on the arc about its pivot, halfway (in the
    photo's angle) from the start to the end mark the way the scale runs, at their
    mean radius; None without both marks and a direction, or for a sweep under 30°.
    Exact on a frontal dial; on an oblique or stretched photo a few degrees off the
    definition's dial angle.  Without it the crop model learnt no real mid mark, and
    a mid mark on the wrong side of the pivot turns the skeleton's direction round
    (``direction_mismatch``)."""
    if lab.start is None or lab.end is None or lab.centre is None or lab.direction not in ("cw", "ccw"):
        return None
    c = lab.centre
    a0, a1 = dial_angle_deg(np.stack([lab.start, lab.end]), c)
    sweep = float(cw_delta_deg(a0, a1))
    if lab.direction == "ccw":
        sweep -= 360.0
    if abs(sweep) < 30.0:
        return None
    r = 0.5 * (np.linalg.norm(lab.start - c) + np.linalg.norm(lab.end - c))
    return dial_point(a0 + sweep / 2, r, c)[0]


def box_holding(dets, xy: np.ndarray):
    """The detection whose box holds ``xy``, the nearest box centre first; None if none."""
    inside = [
        d for d in dets if d.box_xyxy[0] <= xy[0] <= d.box_xyxy[2] and d.box_xyxy[1] <= xy[1] <= d.box_xyxy[3]
    ]
    if not inside:
        return None
    return min(inside, key=lambda d: float(np.linalg.norm((d.box_xyxy[:2] + d.box_xyxy[2:]) / 2 - xy)))


def jittered_crop(
    pool: Pool, i: int, rng: np.random.Generator, jitter: Jitter | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One training crop of pool item ``i``: (CROP_SIZE², 3) uint8, keypoints (5, 2)
    crop pixels, the loss mask (5,) of keypoints labelled inside the crop, and the
    needle's outline (NEEDLE_POINTS, 2) crop pixels."""
    if jitter is None:
        A = crop_affine(pool.boxes[i], size_px=CROP_SIZE, margin=CROP_MARGIN)
    else:
        A = crop_affine(
            pool.boxes[i],
            size_px=CROP_SIZE,
            margin=CROP_MARGIN,
            rotation_deg=float(rng.uniform(-jitter.rotation_deg, jitter.rotation_deg)),
            scale=float(np.exp(rng.uniform(*np.log(jitter.scale)))),
            shift_xy=tuple(np.clip(rng.normal(0, jitter.shift, 2), -0.25, 0.25)),
        )
    img = cv2.warpAffine(
        pool.images[i], A, (CROP_SIZE, CROP_SIZE), flags=cv2.INTER_LINEAR, borderValue=(114, 114, 114)
    )
    kp = image_to_crop_xy(A, pool.keypoints[i])
    inside = np.all((kp >= 0) & (kp <= CROP_SIZE - 1), axis=1)
    return img, kp, pool.labelled[i] * inside, image_to_crop_xy(A, pool.needles[i])


def photometric(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Colour, contrast, blur, noise and JPEG of one crop (the real photos' range)."""
    out = img.astype(np.float32)
    if rng.random() < 0.2:
        out = out.mean(axis=2, keepdims=True).repeat(3, axis=2)
    out = (out - 128) * rng.uniform(0.6, 1.4) + 128 + rng.uniform(-40, 40)
    out *= rng.uniform(0.85, 1.15, 3)
    if rng.random() < 0.3:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(0.4, 1.5))
    out += rng.normal(0, rng.uniform(0, 6), out.shape)
    out = np.clip(out, 0, 255).astype(np.uint8)
    if rng.random() < 0.4:
        q = int(rng.integers(30, 90))
        out = cv2.imdecode(cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, q])[1], cv2.IMREAD_COLOR)
    return out
