"""The labeler's model, free of any GUI: where a photo pixel lies on viser's image
plane and back, the drafts a tab edits and how they are written to the workspace,
the live reading's text, and the model's proposals.  :mod:`labeler.app` draws and
wires these to viser (as labelme keeps its label model apart from Qt); they are
tested without a browser.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from datasets.store import InstanceWrite, Workspace
from pipeline.reader import read_skeleton
from pipeline.refine import dial_view, refine_skeleton
from pipeline.schema import KEYPOINT_NAMES, GaugeSpec, Skeleton

from . import state as st
from .markup import md_text

RENDER_WIDTH = 2.0
KP_COLOURS = ((66, 135, 245), (250, 200, 30), (235, 64, 52), (40, 200, 200), (220, 60, 220))
MAX_DISPLAY_SIDE = 2048


def pixel_from_ray(origin, direction, image_wh: tuple[int, int]) -> tuple[float, float] | None:
    """Pixel (u, v) where a click ray meets the image plane z = 0, or None if it misses."""
    o, r = np.asarray(origin, float), np.asarray(direction, float)
    if abs(r[2]) < 1e-12:
        return None
    t = -o[2] / r[2]
    if t <= 0:
        return None
    p = o + t * r
    return pixel_from_world(p[0], p[1], image_wh)


def pixel_from_world(x: float, y: float, image_wh: tuple[int, int]) -> tuple[float, float]:
    """Inverse of :func:`world_from_pixel` on the image plane."""
    w, h = image_wh
    rh = RENDER_WIDTH * h / w
    return float((x / RENDER_WIDTH + 0.5) * w), float((y / rh + 0.5) * h)


def page_position(camera, world, viewport_wh: tuple[float, float] | None = None) -> tuple[float, float]:
    """Where a world point appears in the tab's page (OpenCV camera frame): from the
    camera the browser reported (``wxyz``, ``position``, ``fov``, render size), scaled
    to ``viewport_wh`` (CSS px) where given — viser's adaptive pixel ratio renders
    smaller than the page after an interaction.  For browser tests and benchmarks."""
    w, x, y, z = camera.wxyz
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    pc = R.T @ (np.asarray(world, float) - np.asarray(camera.position, float))
    f = camera.image_height / 2 / np.tan(camera.fov / 2)
    sx = sy = 1.0
    if viewport_wh is not None:
        sx, sy = viewport_wh[0] / camera.image_width, viewport_wh[1] / camera.image_height
    u = camera.image_width / 2 + f * pc[0] / pc[2]
    v = camera.image_height / 2 + f * pc[1] / pc[2]
    return u * sx, v * sy


def view_height(position: np.ndarray, look_at: np.ndarray, fov: float) -> float:
    """World height the view spans at the plane it looks at (the photo's)."""
    return 2.0 * float(np.linalg.norm(look_at - position)) * np.tan(fov / 2.0)


def world_from_pixel(
    u: float, v: float, image_wh: tuple[int, int], z: float = 0.0
) -> tuple[float, float, float]:
    w, h = image_wh
    rh = RENDER_WIDTH * h / w
    return ((u / w - 0.5) * RENDER_WIDTH, (v / h - 0.5) * rh, z)


def export_folder(workspace_root: Path, name: str) -> Path:
    """``workspace_root/exports/name``, refusing names that could leave that folder."""
    name = name.strip()
    if not name or name.startswith(".") or any(not (c.isalnum() or c in "-_.") for c in name):
        raise ValueError(f"folder name {name!r}: use letters, digits, '-', '_' and '.' only")
    base = (Path(workspace_root) / "exports").resolve()
    out = (base / name).resolve()
    if out.parent != base:
        raise ValueError(f"folder name {name!r} leaves the exports folder")
    return out


def drafts_from_db(ws: Workspace, image_id: int) -> tuple[tuple[st.GaugeDraft, ...], dict[int, int]]:
    """The image's stored gauges, and the version of each one read (instance id → version)."""
    rows = ws.instances(image_id)
    drafts = tuple(
        st.GaugeDraft(
            keypoints=row.keypoints.copy(),
            instance_id=row.id,
            gauge_type_id=row.gauge_type_id,
            source=row.source,
            author=row.author,
            unverified=frozenset(row.unverified),
            box=tuple(float(v) for v in row.box_xyxy) if row.box_manual else None,
        )
        for row in rows
    )
    return drafts, {row.id: row.version for row in rows}


def save_state(
    ws: Workspace, before: st.ImageState, after: st.ImageState, versions: dict[int, int]
) -> tuple[st.ImageState, dict[int, int]]:
    """Write one edit of a tab: the gauges that ``after`` changed, added or removed
    relative to ``before``, in one transaction, each update and delete naming the
    version this tab read (``versions``, instance id → version).  Gauges the tab
    does not hold are never touched: another tab's new gauge survives.  If a gauge
    changed or vanished meanwhile, :class:`~datasets.store.StaleWriteError` and
    nothing is written.  Returns ``after`` with the instance ids and the new versions.

    A gauge whose row this tab deleted and an undo brought back is stored as a new
    row, and its id is renumbered in the state (undo stacks included)."""
    kept = {g.instance_id for g in after.gauges if g.instance_id in versions}
    deletes = [
        (g.instance_id, versions[g.instance_id])
        for g in before.gauges
        if g.instance_id in versions and g.instance_id not in kept
    ]
    old = {g.instance_id: g for g in before.gauges if g.instance_id is not None}
    writes, slots = [], []
    for i, g in enumerate(after.gauges):
        held = g.instance_id in versions
        if held and old.get(g.instance_id) == g:
            continue
        writes.append(
            InstanceWrite(
                keypoints=g.keypoints,
                gauge_type_id=g.gauge_type_id,
                source=g.source,
                author=g.author,
                unverified=tuple(sorted(g.unverified)),
                instance_id=g.instance_id if held else None,
                expected_version=versions[g.instance_id] if held else None,
                box_xyxy=None if g.box is None else np.array(g.box),
            )
        )
        slots.append(i)
    results = ws.write_instances(after.image_id, writes, deletes)
    gone = {iid for iid, _ in deletes}
    versions = {iid: v for iid, v in versions.items() if iid not in gone}
    state = after
    for i, (iid, version) in zip(slots, results, strict=True):
        old_id = state.gauges[i].instance_id
        if old_id is None:
            gauges = list(state.gauges)
            gauges[i] = replace(gauges[i], instance_id=iid)
            state = replace(state, gauges=tuple(gauges))
        elif old_id != iid:
            state = st.renumber_instance(state, old_id, iid)
        versions[iid] = version
    return state, versions


def live_reading_text(state: st.ImageState, specs: dict[int, GaugeSpec], image: np.ndarray | None) -> str:
    """The active gauge's reading with its own gauge type (none: no value), in markdown."""
    g = state.active_gauge
    if g is None:
        return f"No gauge selected: a click starts one with **{KEYPOINT_NAMES[state.cursor]}**."
    unconfirmed = (
        f"\n\n**Model proposal**: {', '.join(KEYPOINT_NAMES[k] for k in sorted(g.unverified))} not "
        "confirmed (press C or *Confirm proposal*; moving a point confirms it). Unconfirmed "
        "proposals are left out of exports."
        if g.unverified
        else ""
    )
    missing = [n for n, lab in zip(KEYPOINT_NAMES, g.labelled(), strict=True) if not lab]
    if missing:
        return f"Place: **{', '.join(missing)}**" + unconfirmed
    spec = specs.get(g.gauge_type_id) if g.gauge_type_id is not None else None
    if spec is None:
        return "No gauge type: pick one under *Gauge type* to read a value." + unconfirmed
    sk = Skeleton.from_xy(g.keypoints[:, :2], visibility=g.keypoints[:, 2])
    h, w = image.shape[:2] if image is not None else (None, None)
    r = read_skeleton(sk, spec, image=image, find_view=dial_view, image_wh=None if w is None else (w, h))
    if r.ok:
        return (
            f"**{r.value:.4g} {md_text(spec.unit)}** ({r.method.value}, needle {r.needle_source}) — "
            f"{md_text(spec.name)}" + unconfirmed
        )
    return f"Reading unavailable: `{r.reason.value}` — {md_text(r.message)}" + unconfirmed


def prelabel_drafts(
    image: np.ndarray, model, specs: dict[int, GaugeSpec], type_id: int | None = None, crop_model=None
) -> list[st.GaugeDraft]:
    """Proposed gauges for an image: the model's skeletons, or, for a gauge type with
    a registered layout, the skeleton the dial refinement finds from the model's box
    and centre (its marks are usually far better placed; pipeline/refine.py).  The
    type is ``type_id`` when given, else the only registered type with a layout.
    With ``crop_model`` the keypoints come from the second stage (the refinement is
    still seeded by the detector's centre).  Each is a model proposal (source
    ``model``, every keypoint unconfirmed)."""
    if type_id is None:
        with_layout = [tid for tid, sp in specs.items() if sp.layout is not None]
        type_id = with_layout[0] if len(with_layout) == 1 else None
    spec = specs.get(type_id) if type_id is not None else None
    drafts = []
    detections = model.predict(image)
    if crop_model is not None:
        detections = crop_model.refine_detections(image, detections)
    for d in detections:
        xy = d.keypoints_xy
        if spec is not None and spec.layout is not None:
            ref = refine_skeleton(image, d.box_xyxy, d.stage1_keypoints_xy[3], spec)
            if ref.skeleton_xy is not None:
                xy = ref.skeleton_xy
        drafts.append(
            st.GaugeDraft(
                keypoints=np.column_stack([xy, np.full(5, 2.0)]),
                gauge_type_id=type_id,
                source="model",
                unverified=frozenset(range(st.N_KPT)),
            )
        )
    return drafts


VIS_NAMES = {2: "visible", 1: "occluded", 0: "not labelled"}


def next_click_text(s: st.ImageState) -> str:
    """What the next click on the photo does (markdown, the keypoint in bold)."""
    g = s.active_gauge
    if g is None:
        return f"Next click starts a gauge with **{KEYPOINT_NAMES[s.cursor]}**"
    if s.armed:
        return f"Next click moves **{KEYPOINT_NAMES[s.cursor]}**"
    if g.complete:
        return "All five points placed (drag one, or select it, to move it)"
    k = s.cursor if not g.labelled()[s.cursor] else st.next_cursor(g, s.cursor)
    return f"Next click places **{KEYPOINT_NAMES[k]}** ({VIS_NAMES[int(g.keypoints[k, 2])]})"
