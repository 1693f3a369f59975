"""The YOLO-pose label format (one owner): pure parse / format of label lines.

A line is ``cls cx cy w h  x1 y1 v1 … x5 y5 v5``, all coordinates normalised to
0–1 by the image width and height.  ``v`` is 0 (not labelled), 1 (labelled,
occluded) or 2 (labelled, visible); Ultralytics trains every point with v ≠ 0
and ignores the others, which are written as ``0 0 0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import AnnotationFileError

NKPT = 5
COLUMNS = 5 + 3 * NKPT


@dataclass(frozen=True)
class PoseLabel:
    class_id: int
    box_xyxy: np.ndarray
    """(4,) image pixels."""
    keypoints: np.ndarray
    """(5, 2) image pixels (meaningless where visibility is 0)."""
    visibility: np.ndarray
    """(5,) int: 0, 1 or 2."""


def format_pose_line(label: PoseLabel, image_wh: tuple[int, int]) -> str:
    """One label line; boxes are clipped to the image, hidden points written as 0 0 0."""
    w, h = image_wh
    x0, y0, x1, y1 = np.clip(label.box_xyxy, [0, 0, 0, 0], [w, h, w, h])
    vals = [(x0 + x1) / 2 / w, (y0 + y1) / 2 / h, (x1 - x0) / w, (y1 - y0) / h]
    parts = [str(int(label.class_id))] + [f"{v:.6f}" for v in vals]
    for (x, y), v in zip(label.keypoints, label.visibility, strict=True):
        if int(v) == 0 or not (0 <= x <= w and 0 <= y <= h):
            parts += ["0", "0", "0"]
        else:
            parts += [f"{x / w:.6f}", f"{y / h:.6f}", str(int(v))]
    return " ".join(parts)


def parse_pose_line(
    line: str, image_wh: tuple[int, int], *, source: str = "<label>", lineno: int = 1
) -> PoseLabel:
    """Parse one line; raises AnnotationFileError naming ``source:lineno`` and the problem."""
    where = f"{source}:{lineno}"
    parts = line.split()
    if len(parts) != COLUMNS:
        raise AnnotationFileError(
            f"{where}: expected {COLUMNS} columns (cls, box, 5 x [x y v]), got {len(parts)}"
        )
    try:
        cls = int(parts[0])
        nums = [float(p) for p in parts[1:]]
    except ValueError as e:
        raise AnnotationFileError(f"{where}: not a number: {e}") from e
    if cls < 0:
        raise AnnotationFileError(f"{where}: class id must be >= 0, got {cls}")
    bad = [i for i, v in enumerate(nums) if not math.isfinite(v)]
    if bad:
        raise AnnotationFileError(f"{where}: non-finite value in column {bad[0] + 2}")
    coords = nums[:4] + [v for k, v in enumerate(nums[4:]) if k % 3 != 2]
    if any(v < -1e-6 or v > 1 + 1e-6 for v in coords):
        raise AnnotationFileError(
            f"{where}: normalised coordinates must lie in [0, 1] (a point outside the image)"
        )
    vis = np.array([nums[4 + 3 * k + 2] for k in range(NKPT)])
    if not np.all(np.isin(vis, [0, 1, 2])):
        raise AnnotationFileError(f"{where}: visibility must be 0, 1 or 2, got {vis.tolist()}")
    w, h = image_wh
    cx, cy, bw, bh = nums[:4]
    box = np.array([(cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h])
    kp = np.array([[nums[4 + 3 * k] * w, nums[4 + 3 * k + 1] * h] for k in range(NKPT)])
    return PoseLabel(class_id=cls, box_xyxy=box, keypoints=kp, visibility=vis.astype(int))


def read_label_file(path: str | Path, image_wh: tuple[int, int]) -> list[PoseLabel]:
    """All labels of a file (blank lines skipped); errors name the file and line."""
    p = Path(path)
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise AnnotationFileError(f"failed to read {str(p)!r}: {e}") from e
    return [
        parse_pose_line(line, image_wh, source=str(p), lineno=i)
        for i, line in enumerate(text.splitlines(), 1)
        if line.strip()
    ]
