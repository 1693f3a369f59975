"""The public JSON record of a reading: one object per gauge, the same in a
``gauge read --json`` line and in a stored reading's ``reading_json``.

A public contract other tools parse: fields are added, never renamed or dropped.
Every record carries :data:`FIELDS`; a gauge the detector found also
:data:`DETECTION_FIELDS` (``detector_keypoints`` only with a second stage), and
one read with ``--aruco`` (or from a workspace) ``aruco``; one read with ``--scale
auto`` ``scale_proposal`` (``gauge scale``'s record of the scale its numerals
propose: :meth:`pipeline.numerals.ScaleProposal.to_json`; flag ``auto_scale`` where
the reading used it).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from .schema import Reading

if TYPE_CHECKING:
    from .inference import GaugeResult

FIELDS = (
    "image",
    "id",
    "gauge_index",
    "status",
    "reason",
    "message",
    "value",
    "normalized",
    "position",
    "unit",
    "confidence",
    "quality",
    "method",
    "requested_method",
    "keypoints",
    "rectified_keypoints",
    "homography",
    "needle_angle_deg",
    "needle_source",
    "flags",
    "spec",
    "spread_fs",
    "risk",
    "image_size",
)
"""Fields of every record (``image_size`` [w, h] null where no image was read)."""
DETECTION_FIELDS = ("box_xyxy", "model_keypoints", "class_name", "time_ms")
"""Fields of a record of a detected gauge, besides :data:`FIELDS`."""


def _finite_or_none(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def reading_to_json(reading: Reading, **extra: Any) -> dict[str, Any]:
    """The public JSON object for one reading (see the module docstring)."""
    rect = reading.rectified_skeleton
    out: dict[str, Any] = {
        "image": None,
        "id": None,
        "gauge_index": None,
        "status": reading.status.value,
        "reason": None if reading.reason is None else reading.reason.value,
        "message": reading.message,
        "value": _finite_or_none(reading.value),
        "normalized": _finite_or_none(reading.normalized),
        "position": _finite_or_none(reading.position),
        "unit": reading.unit,
        "confidence": reading.confidence,
        "quality": reading.quality,
        "method": None if reading.method is None else reading.method.value,
        "requested_method": reading.requested_method.value,
        "keypoints": None,
        "rectified_keypoints": None if rect is None else rect.as_dict(),
        "homography": None if reading.homography is None else [list(r) for r in reading.homography],
        "needle_angle_deg": reading.needle_angle_deg,
        "needle_source": reading.needle_source,
        "flags": list(reading.flags),
        "spec": reading.spec_id,
        "spread_fs": _finite_or_none(reading.spread_fs),
        "risk": _finite_or_none(reading.risk),
        "image_size": None,
    }
    if reading.skeleton is not None:
        out["keypoints"] = {
            k: [_finite_or_none(x), _finite_or_none(y)] for k, (x, y) in reading.skeleton.as_dict().items()
        }
    out.update(extra)
    return out


def result_to_json(
    result: GaugeResult,
    *,
    image: str,
    gauge_index: int,
    image_wh: tuple[int, int],
    reading: Reading | None = None,
    aruco: bool = True,
) -> dict[str, Any]:
    """The record of one gauge :func:`pipeline.inference.read_image` found: the
    reading (``reading``, where the caller amended it, else the result's) with the
    detection's box, keypoints, class and time, and the ArUco reading (``aruco``:
    the field is written, null where none was made)."""
    extra: dict[str, Any] = {
        "image": image,
        "gauge_index": gauge_index,
        "image_size": [int(image_wh[0]), int(image_wh[1])],
        "box_xyxy": [float(v) for v in result.detection.box_xyxy],
        **result.detection.reading_fields(),
        "class_name": result.detection.class_name,
        "time_ms": round(result.time_ms, 2),
    }
    if aruco or result.aruco is not None:
        extra["aruco"] = None if result.aruco is None else result.aruco.to_json()
    return reading_to_json(result.reading if reading is None else reading, **extra)
