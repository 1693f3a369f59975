"""Boundary types of the reading engine (pydantic v2, frozen, ``extra="forbid"``).

Conventions used everywhere in this package:

- image pixels, x right, y down; points are ``(x, y)``;
- a **dial angle** is in degrees, 0 at twelve o'clock, growing clockwise as seen
  in the image (so 90 is three o'clock).  A point at dial angle ``a`` and radius
  ``r`` from the centre sits at ``(cx + r sin a, cy - r cos a)``;
- the five keypoints, in model order: ``start`` (scale minimum mark), ``mid`` (the
  mark halfway along the scale), ``end`` (scale maximum mark), ``center`` (needle
  pivot) and ``tip`` (needle tip).  ``start``, ``mid`` and ``end`` lie on the tick
  arc, so they are at one radius on the frontal face.
"""

from __future__ import annotations

import math
from enum import IntEnum, StrEnum
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

KEYPOINT_NAMES: tuple[str, ...] = ("start", "mid", "end", "center", "tip")
"""Model order of the five keypoints."""

FLIP_IDX: tuple[int, ...] = (2, 1, 0, 3, 4)
"""Keypoint permutation for a mirrored image (start and end swap; the direction flips)."""


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class Visibility(IntEnum):
    """Visibility flag of a keypoint, with the YOLO-pose / COCO numbering."""

    NOT_LABELLED = 0
    OCCLUDED = 1
    VISIBLE = 2


class Direction(StrEnum):
    CLOCKWISE = "clockwise"
    COUNTER_CLOCKWISE = "counter-clockwise"


class Keypoint(_Frozen):
    """One keypoint in image pixels.  NaN / inf are accepted here and rejected by the reader."""

    x: float
    y: float
    visibility: Visibility = Visibility.VISIBLE
    confidence: Annotated[float, Field(ge=0.0, le=1.0)] | None = None

    @property
    def labelled(self) -> bool:
        return self.visibility != Visibility.NOT_LABELLED


class Skeleton(_Frozen):
    """The five keypoints of one gauge."""

    start: Keypoint
    mid: Keypoint
    end: Keypoint
    center: Keypoint
    tip: Keypoint

    def points(self) -> tuple[Keypoint, ...]:
        return (self.start, self.mid, self.end, self.center, self.tip)

    def xy(self) -> np.ndarray:
        """(5, 2) float64 array in :data:`KEYPOINT_NAMES` order."""
        return np.array([[p.x, p.y] for p in self.points()], dtype=np.float64)

    def as_dict(self) -> dict[str, list[float]]:
        """``{name: [x, y]}``, the CLI's ``keypoints`` field."""
        return {n: [p.x, p.y] for n, p in zip(KEYPOINT_NAMES, self.points(), strict=True)}

    @classmethod
    def from_xy(
        cls,
        xy: np.ndarray | list,
        *,
        visibility: list[int] | np.ndarray | None = None,
        confidence: list[float] | np.ndarray | None = None,
    ) -> Skeleton:
        """Build from a (5, 2) array; ``visibility`` and ``confidence`` are length-5 sequences."""
        arr = np.asarray(xy, dtype=np.float64)
        if arr.shape != (5, 2):
            raise ValueError(f"skeleton needs shape (5, 2), got {arr.shape}")
        vis = [Visibility.VISIBLE] * 5 if visibility is None else [Visibility(int(v)) for v in visibility]
        conf: list[float | None] = (
            [None] * 5 if confidence is None else [float(min(max(c, 0.0), 1.0)) for c in confidence]
        )
        kw = {
            name: Keypoint(x=float(arr[i, 0]), y=float(arr[i, 1]), visibility=vis[i], confidence=conf[i])
            for i, name in enumerate(KEYPOINT_NAMES)
        }
        return cls(**kw)

    @classmethod
    def from_dict(cls, points: dict[str, list[float] | tuple[float, ...]]) -> Skeleton:
        """From ``{name: [x, y]}`` or ``{name: [x, y, visibility]}``; a missing name is not labelled."""
        unknown = set(points) - set(KEYPOINT_NAMES)
        if unknown:
            raise ValueError(f"unknown keypoint names {sorted(unknown)}; expected {list(KEYPOINT_NAMES)}")
        kw = {}
        for name in KEYPOINT_NAMES:
            if name not in points or points[name] is None:
                kw[name] = Keypoint(x=math.nan, y=math.nan, visibility=Visibility.NOT_LABELLED)
                continue
            value = list(points[name])
            if len(value) not in (2, 3):
                raise ValueError(f"keypoint {name!r} must be [x, y] or [x, y, v], got {value}")
            vis = Visibility(int(value[2])) if len(value) == 3 else Visibility.VISIBLE
            kw[name] = Keypoint(x=float(value[0]), y=float(value[1]), visibility=vis)
        return cls(**kw)


class DialLayout(_Frozen):
    """Dial angles (degrees, see module docstring) of the scale start, mid and end marks
    on the frontal face.  The scale runs from ``start`` through ``mid`` to ``end``.

    >>> DialLayout.symmetric(270).sweep_deg
    270.0
    """

    start_deg: Annotated[float, Field(ge=-360.0, le=360.0)]
    mid_deg: Annotated[float, Field(ge=-360.0, le=360.0)]
    end_deg: Annotated[float, Field(ge=-360.0, le=360.0)]
    source: Literal["numerals"] | None = None
    """Where the layout came from: ``numerals`` when the dial's printed numbers gave
    it (:mod:`pipeline.numerals`: ``gauge scale``, the app's *Suggest from photo*);
    None when it was typed or estimated from labelled skeletons."""

    @model_validator(mode="after")
    def _distinct(self) -> DialLayout:
        s, m, e = (a % 360.0 for a in (self.start_deg, self.mid_deg, self.end_deg))
        for name_a, a, name_b, b in (
            ("start_deg", s, "mid_deg", m),
            ("mid_deg", m, "end_deg", e),
            ("start_deg", s, "end_deg", e),
        ):
            if min((a - b) % 360.0, (b - a) % 360.0) < 1.0:
                raise ValueError(f"{name_a} and {name_b} must be at least 1° apart, got {a:.2f} and {b:.2f}")
        return self

    @property
    def direction(self) -> Direction:
        """Clockwise when ``mid`` lies on the clockwise arc from ``start`` to ``end``."""
        d_mid = (self.mid_deg - self.start_deg) % 360.0
        d_end = (self.end_deg - self.start_deg) % 360.0
        return Direction.CLOCKWISE if d_mid < d_end else Direction.COUNTER_CLOCKWISE

    @property
    def sweep_deg(self) -> float:
        """Angle covered by the scale, from start through mid to end (0–360)."""
        d_end = (self.end_deg - self.start_deg) % 360.0
        return d_end if self.direction == Direction.CLOCKWISE else 360.0 - d_end

    @classmethod
    def symmetric(cls, sweep_deg: float, direction: Direction | str = Direction.CLOCKWISE) -> DialLayout:
        """Start and end ``sweep_deg`` apart, symmetric about twelve o'clock, mid at the top."""
        if not 2.0 <= sweep_deg < 360.0:
            raise ValueError(f"sweep_deg must be in [2, 360), got {sweep_deg}")
        half = sweep_deg / 2.0
        if Direction(direction) == Direction.CLOCKWISE:
            return cls(start_deg=-half, mid_deg=0.0, end_deg=half)
        return cls(start_deg=half, mid_deg=0.0, end_deg=-half)


class Tick(_Frozen):
    """One tick of a non-linear scale: ``position`` along the scale (0 = start mark,
    1 = end mark, as a fraction of the sweep angle) and the printed ``value`` there."""

    position: Annotated[float, Field(ge=0.0, le=1.0)]
    value: float

    @field_validator("value")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not math.isfinite(v):
            raise ValueError(f"tick value must be finite, got {v}")
        return v


class GaugeSpec(_Frozen):
    """A registered gauge type: what its scale says and, when known, where its marks sit."""

    id: str | None = None
    name: str = "gauge"
    unit: str = ""
    min_value: float = 0.0
    max_value: float = 1.0
    direction: Direction = Direction.CLOCKWISE
    layout: DialLayout | None = None
    ticks: tuple[Tick, ...] | None = None
    marker_id: int | None = Field(default=None, ge=0)
    """An ArUco marker id that names this gauge (type or inspection point) in a photo."""

    @field_validator("min_value", "max_value")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not math.isfinite(v):
            raise ValueError(f"must be finite, got {v}")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> GaugeSpec:
        if not self.min_value < self.max_value:
            raise ValueError(f"min_value must be < max_value, got {self.min_value} >= {self.max_value}")
        if self.layout is not None and self.layout.direction != self.direction:
            raise ValueError(
                f"direction is {self.direction.value!r} but layout runs {self.layout.direction.value!r} "
                f"(start {self.layout.start_deg}, mid {self.layout.mid_deg}, end {self.layout.end_deg})"
            )
        if self.ticks is not None:
            table = self.tick_table()
            pos, val = table[:, 0], table[:, 1]
            if np.any(np.diff(pos) <= 0):
                raise ValueError(f"ticks: positions must be strictly increasing, got {pos.tolist()}")
            if np.any(np.diff(val) <= 0):
                raise ValueError(
                    f"ticks: values must increase strictly from min_value at position 0 to "
                    f"max_value at position 1, got {val.tolist()}"
                )
        return self

    def tick_table(self) -> np.ndarray:
        """(N, 2) array of (position, value), with (0, min) and (1, max) added when absent."""
        rows = [(t.position, t.value) for t in (self.ticks or ())]
        if not rows or rows[0][0] > 0.0:
            rows.insert(0, (0.0, self.min_value))
        if rows[-1][0] < 1.0:
            rows.append((1.0, self.max_value))
        return np.array(rows, dtype=np.float64)


class Status(StrEnum):
    OK = "ok"
    UNAVAILABLE = "unavailable"


class Reason(StrEnum):
    """Machine-readable reason codes of an unavailable reading (public: never rename)."""

    NO_GAUGE = "no_gauge"
    BAD_IMAGE = "bad_image"
    BAD_INPUT = "bad_input"
    INVALID_COORDINATES = "invalid_coordinates"
    INCOMPLETE_SKELETON = "incomplete_skeleton"
    LOW_CONFIDENCE = "low_confidence"
    POINT_OUTSIDE_IMAGE = "point_outside_image"
    ZERO_RADIUS = "zero_radius"
    TIP_ON_CENTER = "tip_on_center"
    RADIUS_RATIO = "radius_ratio"
    TIP_RADIUS = "tip_radius"
    VIRTUAL_POINT_OUTSIDE = "virtual_point_outside"
    DEGENERATE_GEOMETRY = "degenerate_geometry"
    DEGENERATE_LAYOUT = "degenerate_layout"
    LAYOUT_UNKNOWN = "layout_unknown"
    DIRECTION_MISMATCH = "direction_mismatch"
    OUT_OF_SCALE = "out_of_scale"
    NO_MARKER = "no_marker"
    TIP_ON_TAIL = "tip_on_tail"
    NEEDLE_NOT_CONFIRMED = "needle_not_confirmed"
    DIAL_NOT_FOUND = "dial_not_found"
    """The dial refinement (pipeline.refine) could not find the registered scale."""
    INCONSISTENT = "inconsistent"
    """The crop model reads the gauge differently under small turns, scalings and
    shifts of its crop (``Reading.spread_fs`` over ``ValidityParams.max_spread_fs``),
    or most perturbed crops give no reading: it has not learnt this gauge."""
    LOW_TRUST = "low_trust"
    """The reliability gate (pipeline.trust) puts the chance that this reading is off
    above ``ValidityParams.max_risk`` (``Reading.risk``)."""


class Method(StrEnum):
    """Rectification methods.  ``auto`` picks layout, else virtual points, else raw."""

    AUTO = "auto"
    LAYOUT = "layout"
    VIRTUAL_POINTS = "virtual_points"
    VIRTUAL_POINTS_SWEEP = "virtual_points_sweep"
    RAW = "raw"
    ARUCO = "aruco"


class Reading(_Frozen):
    """The outcome for one gauge.  ``status == "ok"`` is the only case with a value."""

    status: Status
    reason: Reason | None = None
    message: str = ""
    value: float | None = None
    normalized: float | None = Field(
        default=None, description="(value - min) / (max - min), in [0, 1] when ok"
    )
    position: float | None = Field(
        default=None, description="needle position as a fraction of the sweep angle"
    )
    unit: str = ""
    confidence: float | None = Field(
        default=None, description="lowest model confidence of the detection and its keypoints"
    )
    quality: float | None = Field(default=None, description="geometric consistency, 0 (bad) – 1")
    method: Method | None = None
    requested_method: Method = Method.AUTO
    skeleton: Skeleton | None = None
    rectified_skeleton: Skeleton | None = None
    homography: tuple[tuple[float, float, float], ...] | None = Field(
        default=None, description="3x3, source pixels -> rectified frame pixels"
    )
    needle_angle_deg: float | None = None
    needle_source: Literal["keypoint", "refined"] | None = None
    flags: tuple[str, ...] = ()
    spec_id: str | None = None
    spread_fs: float | None = Field(
        default=None,
        description="largest deviation of the readings of the crop model's perturbed crops from "
        "their median, % of the sweep (self-consistency; None without a crop model)",
    )
    risk: float | None = Field(
        default=None,
        description="the reliability gate's estimate (pipeline.trust) of the chance that this reading is "
        "off by more than its wrong_fs (3 % of the sweep); None where it does not apply",
    )

    @property
    def ok(self) -> bool:
        return self.status == Status.OK

    def homography_array(self) -> np.ndarray | None:
        return None if self.homography is None else np.array(self.homography, dtype=np.float64)


def unavailable(reason: Reason, message: str, **fields) -> Reading:
    """An unavailable reading with its reason; ``fields`` fill in what is known."""
    return Reading(status=Status.UNAVAILABLE, reason=reason, message=message, **fields)
