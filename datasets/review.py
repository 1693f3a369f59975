"""Flagging readings for review (pure rules; thresholds from the workspace settings).

A reading is flagged, with every reason that applies, when:

- ``unavailable``: it has no value;
- ``low_confidence`` / ``low_quality``: its confidence or quality score is under
  the threshold;
- ``aruco_disagrees``: keypoint and ArUco rectification differ by more than
  ``max_aruco_difference`` normalized (the seed paper's 0.02);
- ``jump``: it differs from the previous ok reading of the same inspection point
  (or gauge type) by more than ``max_jump`` normalized.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class FlagSettings(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    min_confidence: float = Field(0.5, ge=0, le=1)
    min_quality: float = Field(0.3, ge=0, le=1)
    max_aruco_difference: float = Field(0.02, ge=0)
    max_jump: float = Field(0.2, ge=0)

    @classmethod
    def from_workspace(cls, ws) -> FlagSettings:
        return cls.model_validate(ws.setting("flags", {}) or {})


def flag_reading(reading: dict, *, previous_normalized: float | None, settings: FlagSettings) -> list[str]:
    """Flag reasons for one reading in its public JSON form (see pipeline.report)."""
    flags = []
    if reading.get("status") != "ok":
        flags.append("unavailable")
        return flags
    conf = reading.get("confidence")
    if conf is not None and conf < settings.min_confidence:
        flags.append("low_confidence")
    quality = reading.get("quality")
    if quality is not None and quality < settings.min_quality:
        flags.append("low_quality")
    aruco = reading.get("aruco") or {}
    diff = aruco.get("normalized_difference")
    if diff is not None and diff > settings.max_aruco_difference:
        flags.append("aruco_disagrees")
    norm = reading.get("normalized")
    if (
        previous_normalized is not None
        and norm is not None
        and abs(norm - previous_normalized) > settings.max_jump
    ):
        flags.append("jump")
    return flags
