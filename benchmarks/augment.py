"""Augmentation benchmark: augmented images per second at 1280 px with the shared
recipe (``datasets.augment``) including the JPEG encoding the export does, one
process, and the time the seed paper's 11,000
augmented images would take.

Run: ``gauge bench augment [--n 60]``.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from pipeline.compat import require_our_datasets


def main(*, n: int = 60, seed: int = 0) -> int:
    require_our_datasets()
    from datasets.augment import augment
    from datasets.scene import SceneParams, render_scene
    from datasets.yolo_pose import PoseLabel

    rng = np.random.default_rng(seed)
    scenes = [
        render_scene(np.random.default_rng([seed, i]), SceneParams(image_wh=(1280, 960))) for i in range(8)
    ]
    inputs = [
        (s.image, [PoseLabel(0, g.box_xyxy, g.keypoints, g.visibility) for g in s.gauges]) for s in scenes
    ]
    augment(*inputs[0], rng)  # warm-up
    t0 = time.perf_counter()
    kept = 0
    for i in range(n):
        img, labels = inputs[i % len(inputs)]
        aug, out = augment(img, labels, rng)
        cv2.imencode(".jpg", aug, [cv2.IMWRITE_JPEG_QUALITY, 95])  # what the export writes
        kept += sum(int(np.sum(lb.visibility > 0)) for lb in out)
    dt = time.perf_counter() - t0
    rate = n / dt
    print("| images | size | seconds | images / s | 11,000 images, one core | 11,000, two cores |")
    print("|---|---|---|---|---|---|")
    one, two = 11000 / rate / 60, 11000 / rate / 120
    print(f"| {n} | 1280 × 960 | {dt:.1f} | {rate:.1f} | {one:.1f} min | {two:.1f} min |")
    print(f"({kept} labelled keypoints kept; target: 11,000 in under 15 minutes on two cores)")
    return 0
