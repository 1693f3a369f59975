"""Real gauge photos with needle polygons (../shared/data/real-needles) as pose labels.

Each label line there is a YOLO-seg polygon of class ``needle``.  Along the
polygon's main axis, the narrow end is the tip (the labels follow the thin end,
not a thick counterweight) and the wide end the hub: the tip keypoint is the
polygon's extreme point at the narrow end, the centre the mean of the points
near the wide end.  Scale start, mid and end are not labelled (v = 0), and the
gauge box is estimated as a square of 2.7 needle lengths about the centre,
clipped to the image, because the sources have no gauge boxes.

Sources and licences (keep this attribution with anything trained on them):

- "Pressure Gauges" v2, Roboflow Universe, workspace amecproject, project
  pressure-gauges, CC BY 4.0;
- "labell" v5, Roboflow Universe, workspace hey-crpq7, project labell-zli58, MIT.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import AnnotationFileError

from .yolo_pose import PoseLabel

SOURCES = {
    "pressure-gauges-v2": "Pressure Gauges v2, Roboflow Universe (amecproject/pressure-gauges), CC BY 4.0",
    "labell-v5": "labell v5, Roboflow Universe (hey-crpq7/labell-zli58), MIT",
}
BOX_HALF_NEEDLES = 1.35


@dataclass(frozen=True)
class NeedleSample:
    image_path: Path
    labels: list[PoseLabel]
    polygons: list[np.ndarray]
    """Each label's needle polygon (N, 2) in pixels, as the source drew it."""
    image_wh: tuple[int, int] = (416, 416)
    """The photo's width and height, pixels."""


def needle_box(centre: np.ndarray, tip: np.ndarray, image_wh: tuple[int, int]) -> np.ndarray:
    """The gauge box (xyxy) the sources lack: a square of ``2 * BOX_HALF_NEEDLES``
    needle lengths about the centre, clipped to the image."""
    w, h = image_wh
    half = BOX_HALF_NEEDLES * float(np.linalg.norm(tip - centre))
    box = np.array([centre[0] - half, centre[1] - half, centre[0] + half, centre[1] + half])
    return np.clip(box, [0, 0, 0, 0], [w, h, w, h])


def needle_keypoints(polygon_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(center, tip) pixels from a needle polygon (N, 2).  Raises AnnotationFileError
    for a polygon with fewer than 3 distinct points or no length."""
    pts = np.unique(np.round(polygon_xy, 6), axis=0)
    if len(pts) < 3:
        raise AnnotationFileError(f"needle polygon has {len(pts)} distinct points, need >= 3")
    mean = pts.mean(0)
    _, _, vt = np.linalg.svd(pts - mean)
    axis, normal = vt[0], vt[1]
    t = (pts - mean) @ axis
    length = float(t.max() - t.min())
    if length <= 1e-6:
        raise AnnotationFileError("needle polygon has no length")
    ends = []
    for sign in (1.0, -1.0):
        near = sign * t >= sign * (t.max() if sign > 0 else t.min()) - 0.25 * length
        width = float(np.ptp((pts[near] - mean) @ normal)) if near.sum() > 1 else 0.0
        extreme = pts[np.argmax(sign * t)]
        ends.append((width, pts[near].mean(0), extreme))
    (w_a, mean_a, ext_a), (w_b, mean_b, ext_b) = ends
    if w_a >= w_b:
        return mean_a, ext_b
    return mean_b, ext_a


def pivot_from_marks(image: np.ndarray, label: PoseLabel) -> np.ndarray | None:
    """The needle's pivot where the dial's scale marks' lines meet, seeded by the
    label's box and centre, or None when the marks do not fix it or the point is
    not plausibly on the needle's axis behind its labelled base.

    The needle polygons end where the needle leaves the hub, so the centre taken
    at their wide end (:func:`needle_keypoints`) is short of the pivot: on the
    Pressure Gauges v2 train split the marks' centre lies a median 13 % of the
    polygon's length further back along the needle (quartiles 7-17 %), 4 % across
    it (datasets/README.md)."""
    from pipeline.refine import marks_centre

    c, t = label.keypoints[3], label.keypoints[4]
    length = float(np.linalg.norm(t - c))
    if length <= 0:
        return None
    found = marks_centre(image, label.box_xyxy, c)
    if found is None:
        return None
    u = (t - c) / length
    d = found[0] - c
    along, across = float(d @ u) / length, abs(float(d @ np.array([-u[1], u[0]]))) / length
    if not (-0.4 <= along <= 0.15 and across <= 0.08):
        return None
    return found[0]


PIVOT_BEHIND_BASE = {"pressure-gauges-v2": 0.125}
"""Per source, how far behind the polygon's centre the pivot lies, in needle
lengths along the needle: the median over its train split where the marks fix
it (185 of 861 needles; quartiles 0.08-0.18).  For a source not listed, a centre
the marks do not fix is written as not labelled."""


def with_marks_pivots(
    image: np.ndarray, labels: list[PoseLabel], source: str | None = None
) -> tuple[list[PoseLabel], int]:
    """``labels`` with each centre moved to :func:`pivot_from_marks` where that is
    found (box recentred on it); else moved back by the ``source``'s measured
    :data:`PIVOT_BEHIND_BASE`, or, for another source, marked not labelled (v = 0:
    the loss ignores it rather than learn the polygon's short centre).  Also
    returns how many the marks moved."""
    out, moved = [], 0
    for lbl in labels:
        pivot = pivot_from_marks(image, lbl)
        kp, vis = lbl.keypoints.copy(), lbl.visibility.copy()
        box = lbl.box_xyxy
        if pivot is None and source in PIVOT_BEHIND_BASE:
            c, t = kp[3], kp[4]
            pivot = c - PIVOT_BEHIND_BASE[source] * (t - c)
        elif pivot is not None:
            moved += 1
        if pivot is None:
            vis[3] = 0
        else:
            kp[3] = pivot
            box = needle_box(pivot, kp[4], (image.shape[1], image.shape[0]))
        out.append(PoseLabel(class_id=lbl.class_id, box_xyxy=box, keypoints=kp, visibility=vis))
    return out, moved


def load_split(root: Path, split: str) -> list[NeedleSample]:
    """All images of ``root/split`` with their pose labels (pixels, 416 × 416 images)."""
    import cv2

    out = []
    for img_path in sorted((root / split / "images").glob("*.jpg")):
        lbl = root / split / "labels" / (img_path.stem + ".txt")
        if not lbl.is_file():
            continue
        img = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
        if img is None:
            continue
        h, w = img.shape[:2]
        labels, polygons = [], []
        for lineno, line in enumerate(lbl.read_text().splitlines(), 1):
            vals = line.split()
            if len(vals) < 7 or (len(vals) - 1) % 2:
                raise AnnotationFileError(
                    f"{lbl}:{lineno}: expected 'cls x1 y1 x2 y2 ...', got {len(vals)} columns"
                )
            poly = np.array(vals[1:], float).reshape(-1, 2) * [w, h]
            center, tip = needle_keypoints(poly)
            polygons.append(poly)
            box = needle_box(center, tip, (w, h))
            kpts = np.zeros((5, 2))
            kpts[3], kpts[4] = center, tip
            labels.append(
                PoseLabel(class_id=0, box_xyxy=box, keypoints=kpts, visibility=np.array([0, 0, 0, 2, 2]))
            )
        if labels:
            out.append(NeedleSample(image_path=img_path, labels=labels, polygons=polygons, image_wh=(w, h)))
    return out
