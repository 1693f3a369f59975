"""The public JSON form of a reading (``gauge read --json``, stored readings).

A public contract other tools parse: fields are added, never renamed or dropped
(the list is in :mod:`labeler.cli`).
"""

from __future__ import annotations

import math
from typing import Any

from .schema import Reading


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
    }
    if reading.skeleton is not None:
        out["keypoints"] = {
            k: [_finite_or_none(x), _finite_or_none(y)] for k, (x, y) in reading.skeleton.as_dict().items()
        }
    out.update(extra)
    return out
