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
from pipeline.refine import dial_view
from pipeline.schema import DialLayout, Direction, GaugeSpec, Tick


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
    ticks: tuple[Tick, ...] | None = None,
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
            ticks=ticks,
        )
    except ValidationError as e:
        err = e.errors()[0]
        field = ".".join(str(p) for p in err["loc"]) or "spec"
        raise RegistryError(f"{field}: {err['msg']}") from e
    except ValueError as e:
        raise RegistryError(f"sweep: {e}") from e


def parse_ticks(text: str) -> tuple[Tick, ...] | None:
    """``"0.25=5, 0.5=20"`` (position along the scale = printed value) -> ticks."""
    items = [t.strip() for t in text.replace(";", ",").split(",") if t.strip()]
    if not items:
        return None
    out = []
    for item in items:
        try:
            pos, val = item.split("=")
            out.append(Tick(position=float(pos), value=float(val)))
        except (ValueError, ValidationError) as e:
            raise RegistryError(f"ticks: {item!r} is not 'position=value' with position in [0, 1]") from e
    return tuple(out)


def format_ticks(ticks: tuple[Tick, ...] | None) -> str:
    return ", ".join(f"{t.position:.4g}={t.value:g}" for t in ticks or ())


def tick_position(
    keypoints: np.ndarray, spec: GaugeSpec, xy: tuple[float, float], image: np.ndarray | None = None
) -> float:
    """Position along the scale (0–1) of an image point, through the engine: the point is
    read as if it were the needle tip of the labelled skeleton ``keypoints`` (5, 3).
    ``image``: the photo, for the view a layout of about 180° needs (not the needle)."""
    from pipeline.reader import ValidityParams, read_skeleton
    from pipeline.schema import Skeleton

    kp = np.asarray(keypoints, float).copy()
    kp[4, :2] = xy
    unit_spec = spec.model_copy(update={"ticks": None, "min_value": 0.0, "max_value": 1.0})
    lenient = ValidityParams(tip_radius_range=(0.0, 100.0), end_stop_tolerance=0.0, refine_needle=False)
    r = read_skeleton(
        Skeleton.from_xy(kp[:, :2]), unit_spec, params=lenient, image=image, find_view=dial_view
    )
    if not r.ok or r.position is None:
        raise RegistryError(f"ticks: cannot place that point on the scale ({r.reason.value}: {r.message})")
    return float(r.position)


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
    """The estimate in words, with how far to trust it (markdown)."""
    lay = est.layout
    u = est.uncertainty_deg
    text = (
        f"start **{lay.start_deg:.1f}°**, mid **{lay.mid_deg:.1f}°**, end **{lay.end_deg:.1f}°** "
        f"(each ± {u:.1f}°); sweep {lay.sweep_deg:.1f}°, {lay.direction.value}; from {est.n_used} "
        f"skeleton(s), {est.n_rejected} rejected. The ± combines click noise with the perspective "
        "error that an oblique view can leave (camera as close as three dial radii) and the spread "
        "between photos."
    )
    if est.needs_another_view:
        text += (
            f"\n\n**Needs another photo**: ± {u:.1f}° is too loose to register (a view "
            f"{max(est.tilt_deg or (0.0,)):.0f}° from face-on cannot fix the layout). Label a photo taken "
            "nearer face-on, or type the sweep."
        )
    return text


def estimated_layout_to_register(est: LayoutEstimate | None) -> DialLayout | None:
    """The layout to save from an estimate, refusing one that needs another photo."""
    if est is None:
        return None
    if est.needs_another_view:
        raise RegistryError(
            f"layout: the estimate is ± {est.uncertainty_deg:.1f}°, too loose to register; label a photo "
            "nearer face-on, or untick 'Use the estimated layout' and type the sweep"
        )
    return est.layout


def proposal_keypoints(gauge_keypoints: np.ndarray | None, image: np.ndarray, detector, crop):
    """(box xyxy, keypoints (5, 2)) that *Suggest from photo* reads the numerals about:
    the active gauge's own points where start, mid, end and centre are labelled
    (``gauge_keypoints`` (5, 3), its box derived from them), else the models' most
    confident gauge on ``image``; None where neither gives one."""
    from pipeline.layout import derive_box

    if gauge_keypoints is not None and np.all(gauge_keypoints[:4, 2] > 0):
        h, w = image.shape[:2]
        return derive_box(gauge_keypoints, (w, h)), gauge_keypoints[:, :2].astype(float)
    if detector is None:
        return None
    dets = detector.predict(image)
    if crop is not None:
        dets = crop.refine_detections(image, dets)
    if not dets:
        return None
    best = max(dets, key=lambda d: d.score)
    return best.box_xyxy, best.keypoints_xy


def proposal_text(p) -> str:
    """What the app says of a :class:`pipeline.numerals.ScaleProposal`."""
    from .markup import md_text

    if not p.ok:
        return f"**No scale proposed:** {md_text(p.reason)}"
    used = sum(n.used for n in p.numerals)
    lay = p.layout
    return (
        f"From {used} of {len(p.numerals)} numerals read: **{p.min_value:g} to {p.max_value:g}** "
        f"{p.unit or '(unit not read)'}, {p.direction.value}, sweep {lay.sweep_deg:.1f}° "
        f"(confidence {p.confidence:.2f}). The numerals used are drawn on the photo: check and "
        "edit the form, then *Save type* (the layout is registered as found from numerals)."
    )
