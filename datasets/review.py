"""Flagging readings for review (pure rules; thresholds from the workspace settings).

A reading is flagged, with every reason that applies, when:

- ``unavailable``: it has no value;
- ``preview_model``: it comes from a model marked preview (too weak to trust
  unreviewed: see its model card);
- ``low_confidence`` / ``low_quality``: its confidence or quality score is under
  the threshold;
- ``aruco_disagrees``: keypoint and ArUco rectification differ by more than
  ``max_aruco_difference`` normalized (the seed paper's 0.02);
- ``jump``: it differs from the previous ok reading of the same inspection point
  by more than ``max_jump`` normalized (no point: no comparison).

The queue's default order, ``priority``, puts first what needs a person most
(:data:`FLAG_PRIORITY`): unavailable, then ArUco disagreement, low confidence,
jump, low quality; a reading flagged only because its model is a preview comes
last.

The review queue is the flagged readings nobody has decided on; a decision
(accept, correct, manual value, reject) is stored with who and when, and the
latest one decides the reading's final value (:class:`ReviewItem`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from pipeline.refine import dial_view
from pipeline.schema import KEYPOINT_NAMES, GaugeSpec, Skeleton

from .readings import Decision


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
    if "preview_model" in (reading.get("flags") or ()):
        flags.append("preview_model")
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


# -- the review queue and decisions ------------------------------------------------------------

ACTIONS = ("accept", "correct", "manual", "reject", "retype")
"""accept: the model's reading stands; correct: keypoints were corrected and the engine
read them again (the corrected skeleton becomes a training label); manual: a person
typed the value; reject: no value (e.g. not a gauge, unreadable); retype: the gauge is
of another registered type, and the engine read its keypoints again with that type's
scale (the reading, and its gauge instance, move to the type)."""
SORTS = ("priority", "newest", "oldest", "confidence", "flags")
FLAG_PRIORITY = ("unavailable", "aruco_disagrees", "low_confidence", "jump", "low_quality", "preview_model")
"""Flags by how much a reading carrying them needs a person, most first."""


def priority(flags: tuple[str, ...] | list[str]) -> int:
    """Rank of a reading's most urgent flag in :data:`FLAG_PRIORITY` (lower first)."""
    ranks = [FLAG_PRIORITY.index(f) for f in flags if f in FLAG_PRIORITY]
    return min(ranks, default=len(FLAG_PRIORITY))


class ReviewError(ValueError):
    """A review action that cannot be done (unknown reading, bad action or value)."""


@dataclass(frozen=True)
class ReviewItem:
    reading_id: int
    image_id: int
    image_file: str
    """The stored file (named by content hash, in the workspace's images/)."""
    image_time: str
    """When the photo was taken (EXIF), else when it was imported."""
    status: str
    reason: str | None
    value: float | None
    unit: str
    confidence: float | None
    method: str | None
    flags: tuple[str, ...]
    gauge_type_id: int | None
    gauge_type: str | None
    point_id: int | None
    point: str | None
    reading: dict
    """The stored public JSON of the model's reading."""
    decision: Decision | None
    """The latest decision, if any (earlier ones stay in the database)."""
    time_source: str = "import"
    """``exif`` (capture time) or ``import``."""
    original_file: str = ""
    """The photo's own file name when it was imported (what people know it by)."""

    @property
    def keypoints(self) -> np.ndarray | None:
        """(5, 3) skeleton to review: the corrected one if any, else the model's."""
        if self.decision is not None and self.decision.keypoints is not None:
            return self.decision.keypoints
        kp = self.reading.get("keypoints")
        if not kp:
            return None
        xy = np.array([kp[name] for name in KEYPOINT_NAMES], dtype=np.float64)
        if not np.all(np.isfinite(xy)):
            return None
        return np.column_stack([xy, np.full(5, 2.0)])

    @property
    def final_status(self) -> str:
        """``ok``, ``unavailable`` or ``rejected`` after review."""
        d = self.decision
        if d is None or d.action == "accept":
            return self.status
        if d.action == "reject":
            return "rejected"
        return "ok" if d.value is not None else "unavailable"

    @property
    def final_value(self) -> float | None:
        d = self.decision
        if d is None or d.action == "accept":
            return self.value if self.status == "ok" else None
        return d.value

    @property
    def source(self) -> str:
        """Where the final value comes from: model, accepted, corrected, manual, rejected, retyped."""
        return (
            "model"
            if self.decision is None
            else {
                "accept": "accepted",
                "correct": "corrected",
                "manual": "manual",
                "reject": "rejected",
                "retype": "retyped",
            }[self.decision.action]
        )


def reading_items(
    ws,
    *,
    flagged_only: bool = False,
    flag: str | None = None,
    gauge_type_id: int | None = None,
    point_id: int | None = None,
    reading_id: int | None = None,
    include_reviewed: bool = True,
    sort: str = "oldest",
) -> list[ReviewItem]:
    """Stored readings with their latest decision, filtered and sorted."""
    if sort not in SORTS:
        raise ReviewError(f"sort must be one of {SORTS}, got {sort!r}")
    types = {tid: spec.name for tid, spec in ws.gauge_types().items()}
    points = {p.id: p.name for p in ws.inspection_points()}
    latest = ws.readings.latest_decisions(reading_id)
    items = []
    for r in ws.readings.stored(gauge_type_id=gauge_type_id, point_id=point_id, reading_id=reading_id):
        flags = r.flags
        if (flagged_only or flag) and not flags:
            continue
        if flag is not None and flag not in flags:
            continue
        decision = latest.get(r.id)
        if not include_reviewed and decision is not None:
            continue
        js = r.record
        items.append(
            ReviewItem(
                reading_id=r.id,
                image_id=r.image_id,
                image_file=r.image_file,
                original_file=Path(r.original_path or r.image_file).name,
                image_time=r.image_time,
                time_source="exif" if r.captured else "import",
                status=r.status,
                reason=r.reason,
                value=r.value,
                unit=js.get("unit") or "",
                confidence=r.confidence,
                method=r.method,
                flags=flags,
                gauge_type_id=r.gauge_type_id,
                gauge_type=types.get(r.gauge_type_id),
                point_id=r.point_id,
                point=points.get(r.point_id),
                reading=js,
                decision=decision,
            )
        )
    if sort == "newest":
        items.reverse()
    elif sort == "confidence":
        items.sort(key=lambda it: (it.confidence if it.confidence is not None else -1.0, it.reading_id))
    elif sort == "flags":
        items.sort(key=lambda it: (-len(it.flags), it.reading_id))
    elif sort == "priority":
        items.sort(
            key=lambda it: (
                priority(it.flags),
                it.confidence if it.confidence is not None else -1.0,
                it.reading_id,
            )
        )
    return items


def review_queue(ws, **filters) -> list[ReviewItem]:
    """Flagged readings nobody has decided on yet (see :func:`reading_items`)."""
    return reading_items(ws, flagged_only=True, include_reviewed=False, **filters)


def item(ws, reading_id: int) -> ReviewItem:
    found = reading_items(ws, reading_id=reading_id)
    if not found:
        raise ReviewError(f"no reading with id {reading_id}")
    return found[0]


def spec_for_type(specs: dict[int, GaugeSpec], type_id: int | None) -> GaugeSpec:
    """The registered spec of ``type_id``, else the first registered one, else a default."""
    spec = specs.get(type_id) if type_id is not None else None
    return spec or next(iter(specs.values()), GaugeSpec())


def reread(
    ws,
    it: ReviewItem,
    keypoints: np.ndarray,
    *,
    image: np.ndarray | None = None,
    method: str = "auto",
    gauge_type_id: int | None = None,
):
    """The engine's reading of corrected ``keypoints`` (5, 3) on the item's image with its
    gauge type, or ``gauge_type_id``'s (``method``: ``auto``, or ``raw`` for the angles
    in the image unrectified)."""
    from pipeline.reader import read_skeleton

    spec = spec_for_type(ws.gauge_types(), it.gauge_type_id if gauge_type_id is None else gauge_type_id)
    img = ws.load(it.image_id) if image is None else image
    kp = np.asarray(keypoints, np.float64).reshape(5, 3)
    sk = Skeleton.from_xy(kp[:, :2], visibility=kp[:, 2])
    h, w = img.shape[:2]
    return read_skeleton(sk, spec, image=img, find_view=dial_view, image_wh=(w, h), method=method)


def decide(
    ws,
    reading_id: int,
    action: str,
    *,
    author: str = "",
    value: float | None = None,
    keypoints: np.ndarray | None = None,
    gauge_type_id: int | None = None,
) -> Decision:
    """Store a review decision with who and when.  ``correct`` needs ``keypoints``: the
    engine reads them again for the value (a skeleton that is still unavailable is
    refused with its reason), and they are saved as a gauge instance of the image
    (source ``review``), so the next training export carries them.
    ``manual`` needs a finite ``value``.  ``retype`` needs ``gauge_type_id``, a
    registered type other than the reading's: the reviewed keypoints (``keypoints``,
    else the corrected or the model's) are read again with its scale — the value, or
    unavailable with its reason — and the reading and its gauge instance move to it."""
    if action not in ACTIONS:
        raise ReviewError(f"action must be one of {ACTIONS}, got {action!r}")
    it = item(ws, reading_id)
    kp_json = None
    instance_id = None
    moved = (None, None)
    if action == "retype":
        types = ws.gauge_types()
        if gauge_type_id not in types:
            raise ReviewError(f"retype: no registered gauge type with id {gauge_type_id}")
        if gauge_type_id == it.gauge_type_id:
            raise ReviewError(f"retype: the reading is already of type {types[gauge_type_id].name!r}")
        kp = it.keypoints if keypoints is None else np.asarray(keypoints, np.float64).reshape(5, 3)
        if kp is None or not np.all(np.isfinite(kp)):
            raise ReviewError("retype: the reading has no keypoints to read again")
        r = reread(ws, it, kp, gauge_type_id=gauge_type_id)
        value = r.value if r.ok else None
        kp_json = json.dumps([[float(x), float(y), int(v)] for x, y, v in kp])
        moved = (it.gauge_type_id, gauge_type_id)
    elif action == "manual":
        if value is None or not math.isfinite(value):
            raise ReviewError("manual: type a finite value")
    elif action == "correct":
        if keypoints is None:
            raise ReviewError("correct: no corrected keypoints")
        kp = np.asarray(keypoints, np.float64).reshape(5, 3)
        if not np.all(np.isfinite(kp)):
            raise ReviewError("correct: keypoints must be finite")
        r = reread(ws, it, kp)
        if not r.ok:
            # Stored as "correct" it would claim a value that does not exist.
            raise ReviewError(
                f"correct: the corrected skeleton still reads as unavailable ({r.reason.value}: "
                f"{r.message}); move the points, reject the reading, or save a manual value"
            )
        value = r.value
        kp_json = json.dumps([[float(x), float(y), int(v)] for x, y, v in kp])
        previous = ws.readings.instance_of(reading_id)
        if previous is not None and previous not in {row.id for row in ws.instances(it.image_id)}:
            previous = None
        instance_id = ws.save_instance(
            it.image_id,
            kp,
            instance_id=previous,
            gauge_type_id=it.gauge_type_id,
            source="review",
            author=author,
        )
    else:
        value = None
    return ws.readings.add_decision(
        reading_id,
        action,
        value=value,
        keypoints_json=kp_json,
        author=author,
        moved=moved,
        instance_id=instance_id,
    )
