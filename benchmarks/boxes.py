"""``gauge bench boxes``: gauge boxes derived from the five labelled keypoints against
the synthetic renderer's true boxes (housing included), for the export's boxes.

Rows: the labelled points' bounds grown by 0.35 of their side (the old derivation),
and the tick arc's ellipse (:func:`pipeline.layout.derive_box`) grown by several
housing margins.  Fully visible gauges of fresh scenes, both style families.
"""

from __future__ import annotations

import numpy as np

from benchmarks.model import box_iou
from pipeline.layout import derive_box, points_box


def main(*, n: int = 80, seed: int = 4242) -> int:
    from datasets.scene import SceneParams, render_scene

    margins = (0.1, 0.2, 0.3, 0.4)
    rows: dict[str, list[tuple[float, float, float]]] = {"points": [], **{f"{m}": [] for m in margins}}
    for i in range(n):
        for family in ("train", "heldout"):
            sc = render_scene(np.random.default_rng([seed, i]), SceneParams(family=family))
            h, w = sc.image.shape[:2]
            for g in sc.gauges:
                if not np.all(g.visibility > 0):
                    continue
                kp = np.column_stack([g.keypoints, np.full(5, 2.0)])
                tilt = g.camera["tilt_deg"]
                for name, box in (
                    ("points", points_box(kp, (w, h))),
                    *((f"{m}", derive_box(kp, (w, h), housing=m)) for m in margins),
                ):
                    rows[name].append((box_iou(box, g.box_xyxy), float(np.abs(box - g.box_xyxy).max()), tilt))
    total = len(rows["points"])
    print(f"{total} fully visible gauges, {2 * n} scenes (seeds [{seed}, 0..{n - 1}], both families)")
    print("| box | IoU median | IoU p10 | worst corner px median | p90 | IoU median, tilt > 40° |")
    print("|---|---|---|---|---|---|")
    for name, r in rows.items():
        a = np.array(r)
        label = "labelled points' bounds + 0.35 side" if name == "points" else f"tick-arc ellipse + {name}"
        steep = a[a[:, 2] > 40, 0]
        print(
            f"| {label} | {np.median(a[:, 0]):.3f} | {np.percentile(a[:, 0], 10):.3f} "
            f"| {np.median(a[:, 1]):.1f} | {np.percentile(a[:, 1], 90):.1f} | {np.median(steep):.3f} |"
        )
    return 0
