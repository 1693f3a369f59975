"""From needle angle to scale value.  numpy only.

The scale is the arc from the start mark through the mid mark to the end mark.
Of the two arcs between start and end, the one holding ``mid`` is the scale, and
that also decides the direction (clockwise or counter-clockwise).  Angles are
circular: a 300° sweep that crosses twelve o'clock needs no special case.

A needle outside the scale arc is given a signed position beyond 0 or 1 on the
side it is nearer to (``-0.02`` is just below the start mark, ``1.03`` just past
the end stop).  What the reader does with that is documented in
:mod:`pipeline.reader`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import cw_delta_deg
from .schema import Direction, GaugeSpec


@dataclass(frozen=True)
class ScalePosition:
    position: float
    """Needle position as a fraction of the sweep (0 at start, 1 at end; outside when off the arc)."""
    direction: Direction
    sweep_deg: float
    needle_deg: float
    """Angle of the needle from the start mark along the scale direction, degrees."""


def scale_position(start_deg: float, mid_deg: float, end_deg: float, needle_deg: float) -> ScalePosition:
    """Position of the needle along the scale, from dial angles of the marks and needle.

    >>> scale_position(225, 0, 135, 0).position
    0.5
    >>> scale_position(135, 0, 225, 90).direction.value   # mid on the counter-clockwise arc
    'counter-clockwise'
    """
    d_mid = float(cw_delta_deg(start_deg, mid_deg))
    d_end = float(cw_delta_deg(start_deg, end_deg))
    d_needle = float(cw_delta_deg(start_deg, needle_deg))
    if d_mid < d_end:
        direction, sweep, along = Direction.CLOCKWISE, d_end, d_needle
    else:
        direction, sweep = Direction.COUNTER_CLOCKWISE, 360.0 - d_end
        along = (360.0 - d_needle) % 360.0
    if sweep <= 0.0:
        return ScalePosition(float("nan"), direction, sweep, along)
    if along <= sweep:
        position = along / sweep
    else:
        past_end = along - sweep
        before_start = 360.0 - along
        position = 1.0 + past_end / sweep if past_end <= before_start else -before_start / sweep
    return ScalePosition(position, direction, sweep, along)


def position_to_value(position: float | np.ndarray, spec: GaugeSpec) -> np.ndarray | float:
    """Scale value at ``position`` (fraction of the sweep): linear from min to max, or
    piecewise linear through the spec's tick table.  Positions outside [0, 1] are
    extrapolated along the first / last segment.

    >>> position_to_value(0.25, GaugeSpec(min_value=0, max_value=10))
    2.5
    """
    table = spec.tick_table()
    p = np.asarray(position, dtype=np.float64)
    out = np.interp(p, table[:, 0], table[:, 1])
    lo = p < table[0, 0]
    hi = p > table[-1, 0]
    if np.any(lo):
        slope = (table[1, 1] - table[0, 1]) / (table[1, 0] - table[0, 0])
        out = np.where(lo, table[0, 1] + (p - table[0, 0]) * slope, out)
    if np.any(hi):
        slope = (table[-1, 1] - table[-2, 1]) / (table[-1, 0] - table[-2, 0])
        out = np.where(hi, table[-1, 1] + (p - table[-1, 0]) * slope, out)
    return float(out) if out.ndim == 0 else out


def value_to_position(value: float | np.ndarray, spec: GaugeSpec) -> np.ndarray | float:
    """Inverse of :func:`position_to_value` inside [min, max] (tick values are monotonic)."""
    table = spec.tick_table()
    out = np.interp(np.asarray(value, dtype=np.float64), table[:, 1], table[:, 0])
    return float(out) if out.ndim == 0 else out


def normalize_value(value: float, spec: GaugeSpec) -> float:
    """(value - min) / (max - min)."""
    return (value - spec.min_value) / (spec.max_value - spec.min_value)
