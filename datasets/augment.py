"""The shared offline augmentation recipe (albumentations 2.0.8, the MIT release),
used by the training-set builder and the labeler's export.

Keypoints move with the image and are never dropped silently: albumentations
runs with ``remove_invisible=False`` and we mark points ourselves — a point
pushed out of the frame becomes *not labelled* (v = 0), a point under an
occluder stays labelled but *occluded* (v = 1).  The gauge box is recomputed
from 16 points on the ellipse inscribed in the old box, which is tight for
round gauges under perspective.

:data:`RECIPE_STEPS` names every step; a test walks it.
"""

from __future__ import annotations

import albumentations as A  # noqa: N812 - the library's own convention
import cv2
import numpy as np

from .yolo_pose import PoseLabel

RECIPE_STEPS: dict[str, str] = {
    "perspective": "Perspective",
    "affine": "Affine",
    "colour": "ColorJitter",
    "blur": "OneOf",
    "noise": "GaussNoise",
    "jpeg": "ImageCompression",
    "occlusion": "occlude",
}
"""Every step of the recipe: albumentations class name, or our own function."""
_OUTLINE_N = 16


def build_recipe(*, seed: int, strength: float = 1.0) -> A.Compose:
    """The geometric and photometric part of the recipe (occlusion is ours, below)."""
    s = float(strength)
    return A.Compose(
        [
            A.Perspective(scale=(0.02 * s, 0.08 * s), keep_size=True, p=0.5),
            A.Affine(
                scale=(1 - 0.2 * s, 1 + 0.2 * s),
                rotate=(-15 * s, 15 * s),
                translate_percent=(-0.05 * s, 0.05 * s),
                p=0.5,
            ),
            A.ColorJitter(brightness=0.3 * s, contrast=0.3 * s, saturation=0.3 * s, hue=0.04 * s, p=0.7),
            A.OneOf([A.GaussianBlur(sigma_limit=(0.3, 1.5)), A.MotionBlur(blur_limit=(3, 7))], p=0.3),
            A.GaussNoise(std_range=(0.01, 0.06 * s), p=0.3),
            A.ImageCompression(quality_range=(40, 95), p=0.3),
        ],
        keypoint_params=A.KeypointParams(format="xy", remove_invisible=False),
        seed=seed,
    )


def _ellipse_points(box: np.ndarray) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, _OUTLINE_N, endpoint=False)
    cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    rx, ry = (box[2] - box[0]) / 2, (box[3] - box[1]) / 2
    return np.stack([cx + rx * np.cos(t), cy + ry * np.sin(t)], axis=1)


def occlude(
    image: np.ndarray, labels: list[PoseLabel], rng: np.random.Generator, *, area_frac: float = 0.05
) -> tuple[np.ndarray, list[PoseLabel]]:
    """Cover a rectangle of ``area_frac`` of one gauge's keypoint box, black or
    blurred; labelled keypoints under it become occluded (v = 1)."""
    if not labels:
        return image, labels
    out = image.copy()
    k = int(rng.integers(0, len(labels)))
    lbl = labels[k]
    pts = lbl.keypoints[lbl.visibility > 0]
    if len(pts) < 2:
        return image, labels
    x0, y0 = pts.min(0)
    x1, y1 = pts.max(0)
    area = max((x1 - x0) * (y1 - y0), 16.0) * area_frac
    aspect = float(rng.uniform(0.5, 2.0))
    w, h = np.sqrt(area * aspect), np.sqrt(area / aspect)
    cx, cy = rng.uniform([x0, y0], [x1 + 1e-6, y1 + 1e-6])
    r0 = (int(max(0, cx - w / 2)), int(max(0, cy - h / 2)))
    r1 = (int(min(image.shape[1], cx + w / 2)), int(min(image.shape[0], cy + h / 2)))
    if r1[0] <= r0[0] or r1[1] <= r0[1]:
        return image, labels
    if rng.random() < 0.5:
        out[r0[1] : r1[1], r0[0] : r1[0]] = 0
    else:
        patch = out[r0[1] : r1[1], r0[0] : r1[0]]
        out[r0[1] : r1[1], r0[0] : r1[0]] = cv2.GaussianBlur(patch, (0, 0), max(2.0, w / 4))
    new = []
    for i, lb in enumerate(labels):
        vis = lb.visibility.copy()
        if i == k:
            inside = (
                (lb.keypoints[:, 0] >= r0[0])
                & (lb.keypoints[:, 0] < r1[0])
                & (lb.keypoints[:, 1] >= r0[1])
                & (lb.keypoints[:, 1] < r1[1])
            )
            vis[(vis > 0) & inside] = 1
        new.append(PoseLabel(lb.class_id, lb.box_xyxy, lb.keypoints, vis))
    return out, new


def augment(
    image: np.ndarray,
    labels: list[PoseLabel],
    rng: np.random.Generator,
    *,
    strength: float = 1.0,
    occlusion_p: float = 0.3,
) -> tuple[np.ndarray, list[PoseLabel]]:
    """One augmented copy of ``image`` (H, W, 3) and its labels (pixels)."""
    recipe = build_recipe(seed=int(rng.integers(0, 2**31)), strength=strength)
    pts = []
    for lb in labels:
        pts.append(lb.keypoints)
        pts.append(_ellipse_points(lb.box_xyxy))
    flat = np.concatenate(pts) if pts else np.zeros((0, 2))
    res = recipe(image=image, keypoints=flat.astype(np.float32))
    out_img = res["image"]
    moved = np.asarray(res["keypoints"], dtype=np.float64).reshape(-1, 2)
    oh, ow = out_img.shape[:2]
    new = []
    stride = 5 + _OUTLINE_N
    for i, lb in enumerate(labels):
        kp = moved[i * stride : i * stride + 5]
        outline = moved[i * stride + 5 : (i + 1) * stride]
        inside = (kp[:, 0] >= 0) & (kp[:, 0] < ow) & (kp[:, 1] >= 0) & (kp[:, 1] < oh)
        vis = np.where(inside, lb.visibility, 0)
        box = np.array([*outline.min(0), *outline.max(0)])
        box = np.clip(box, [0, 0, 0, 0], [ow, oh, ow, oh])
        if box[2] - box[0] < 2 or box[3] - box[1] < 2:
            continue  # the gauge left the frame: drop the instance, not a point
        new.append(PoseLabel(lb.class_id, box, kp, vis.astype(int)))
    if rng.random() < occlusion_p:
        out_img, new = occlude(out_img, new, rng)
    return out_img, new


def copy_paste(
    src: np.ndarray,
    src_label: PoseLabel,
    dst: np.ndarray,
    dst_labels: list[PoseLabel],
    rng: np.random.Generator,
    *,
    scale_range: tuple[float, float] = (0.5, 1.5),
) -> tuple[np.ndarray, list[PoseLabel]]:
    """Paste one gauge (the ellipse inscribed in its box) from ``src`` onto ``dst`` at a
    random place and scale that overlaps no existing box; Ultralytics' copy_paste does
    nothing for pose labels, so this is ours.  Returns ``dst`` unchanged if it finds no
    free place in 20 tries."""
    x0, y0, x1, y1 = (int(round(v)) for v in src_label.box_xyxy)
    patch = src[y0:y1, x0:x1]
    if patch.size == 0:
        return dst, dst_labels
    dh, dw = dst.shape[:2]
    for _ in range(20):
        s = float(rng.uniform(*scale_range))
        pw, ph = max(4, int(patch.shape[1] * s)), max(4, int(patch.shape[0] * s))
        if pw >= dw or ph >= dh:
            continue
        px, py = int(rng.integers(0, dw - pw)), int(rng.integers(0, dh - ph))
        box = np.array([px, py, px + pw, py + ph], float)
        if any(
            min(box[2], b.box_xyxy[2]) > max(box[0], b.box_xyxy[0])
            and min(box[3], b.box_xyxy[3]) > max(box[1], b.box_xyxy[1])
            for b in dst_labels
        ):
            continue
        resized = cv2.resize(patch, (pw, ph), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
        mask = np.zeros((ph, pw), np.float32)
        cv2.ellipse(mask, (pw // 2, ph // 2), (pw // 2, ph // 2), 0, 0, 360, 1.0, -1, cv2.LINE_AA)
        out = dst.copy()
        roi = out[py : py + ph, px : px + pw].astype(np.float32)
        out[py : py + ph, px : px + pw] = (resized * mask[..., None] + roi * (1 - mask[..., None])).astype(
            np.uint8
        )
        sx, sy = pw / patch.shape[1], ph / patch.shape[0]
        # cv2.resize maps pixel centres: x' = (x + 0.5) s - 0.5.
        kp = (src_label.keypoints - [x0, y0] + 0.5) * [sx, sy] - 0.5 + [px, py]
        return out, [*dst_labels, PoseLabel(src_label.class_id, box, kp, src_label.visibility.copy())]
    return dst, dst_labels
