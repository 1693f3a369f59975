"""Gauge-type registry helpers for the app (pure: no UI).

A gauge type is created from the form's fields; invalid entries raise
:class:`RegistryError` naming the field.  Its dial layout can be estimated from
the labelled skeletons of that type (:func:`pipeline.layout.estimate_layout`, the
affine ellipse fit, robust median over images) and is shown with its spread so
the person can judge it.
"""

from __future__ import annotations

import numpy as np
from pydantic import ValidationError

from datasets.store import Workspace, WorkspaceError
from pipeline.errors import GaugeError, GeometryError
from pipeline.layout import LayoutEstimate, estimate_layout
from pipeline.schema import DialLayout, Direction, GaugeSpec


class RegistryError(GaugeError):
    """An entry the registry refuses; the message names the field."""


def spec_from_form(
    *,
    name: str,
    unit: str,
    min_value: float,
    max_value: float,
    direction: str,
    sweep_deg: float | None,
    layout: DialLayout | None = None,
) -> GaugeSpec:
    """A validated GaugeSpec from the form; ``sweep_deg`` registers a symmetric layout
    unless an estimated ``layout`` is given."""
    if not name.strip():
        raise RegistryError("name: a gauge type needs a name")
    try:
        d = Direction(direction)
        lay = layout if layout is not None else (DialLayout.symmetric(sweep_deg, d) if sweep_deg else None)
        return GaugeSpec(
            id=name.strip(),
            name=name.strip(),
            unit=unit.strip(),
            min_value=min_value,
            max_value=max_value,
            direction=d,
            layout=lay,
        )
    except ValidationError as e:
        err = e.errors()[0]
        field = ".".join(str(p) for p in err["loc"]) or "spec"
        raise RegistryError(f"{field}: {err['msg']}") from e
    except ValueError as e:
        raise RegistryError(f"sweep: {e}") from e


def save_type(ws: Workspace, spec: GaugeSpec, type_id: int | None = None) -> int:
    try:
        if type_id is None:
            return ws.add_gauge_type(spec)
        ws.update_gauge_type(type_id, spec)
        return type_id
    except WorkspaceError as e:
        raise RegistryError(str(e)) from e


def estimate_type_layout(ws: Workspace, type_id: int) -> LayoutEstimate:
    """The layout of a gauge type from all its fully labelled skeletons."""
    skeletons = [
        inst.keypoints[:4, :2]
        for inst in ws.instances()
        if inst.gauge_type_id == type_id and np.all(inst.keypoints[:4, 2] > 0)
    ]
    if not skeletons:
        raise RegistryError("layout: no fully labelled skeleton of this type yet")
    try:
        return estimate_layout(skeletons, assume="affine")
    except GeometryError as e:
        raise RegistryError(f"layout: {e}") from e


def layout_text(est: LayoutEstimate) -> str:
    lay = est.layout
    s, m, e = est.spread_deg
    return (
        f"start **{lay.start_deg:.1f}°** (± {s:.1f}), mid **{lay.mid_deg:.1f}°** (± {m:.1f}), "
        f"end **{lay.end_deg:.1f}°** (± {e:.1f}); sweep {lay.sweep_deg:.1f}°, {lay.direction.value}; "
        f"from {est.n_used} skeleton(s), {est.n_rejected} rejected. Spread is the median absolute "
        "deviation; the estimate assumes an affine view, so frontal or telephoto photos are best."
    )
