"""The labeling app (viser): click the five keypoints of each gauge, see the live reading.

Run: ``gauge app [WORKSPACE] [--host 127.0.0.1] [--port 8080]``.

Each browser tab is its own session (its own image, cursor and undo history);
the workspace database is the truth, written after every change, so a reload, a
second tab or a killed server loses nothing.  The image is shown face-on on the
plane z = 0; a click's ray is intersected with that plane to get the pixel
(``../shared/notes/viser.md``).  Hotkeys avoid W/A/S/D/Q/E and the arrows, which
move viser's camera.
"""

from __future__ import annotations

import threading
from dataclasses import replace
from pathlib import Path

import numpy as np

from datasets.review import spec_for_type
from datasets.store import Workspace, WorkspaceError
from pipeline.reader import read_skeleton
from pipeline.schema import KEYPOINT_NAMES, GaugeSpec, Skeleton

from . import state as st

RENDER_WIDTH = 2.0
FOV_DEG = 20.0
KP_COLOURS = ((66, 135, 245), (250, 200, 30), (235, 64, 52), (40, 200, 200), (220, 60, 220))
VIS_NAMES = {2: "visible", 1: "occluded", 0: "not labelled"}
MAX_DISPLAY_SIDE = 2048
GUI_FREE_FRACTION = 0.72
"""Share of the view's width left of the control panel (viser's large control width)."""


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


def drafts_from_db(ws: Workspace, image_id: int) -> tuple[st.GaugeDraft, ...]:
    return tuple(
        st.GaugeDraft(keypoints=row.keypoints.copy(), instance_id=row.id, gauge_type_id=row.gauge_type_id)
        for row in ws.instances(image_id)
    )


def save_state(ws: Workspace, state: st.ImageState, *, author: str = "") -> st.ImageState:
    """Write the image's gauges to the database: insert new ones, update the others,
    delete those no longer in the state.  Returns the state with instance ids."""
    ids: list[int | None] = []
    for g in state.gauges:
        try:
            ids.append(
                ws.save_instance(
                    state.image_id,
                    g.keypoints,
                    instance_id=g.instance_id,
                    gauge_type_id=g.gauge_type_id,
                    author=author,
                )
            )
        except WorkspaceError:  # deleted meanwhile in another tab: keep this one as new
            ids.append(
                ws.save_instance(state.image_id, g.keypoints, gauge_type_id=g.gauge_type_id, author=author)
            )
    keep = set(ids)
    for row in ws.instances(state.image_id):
        if row.id not in keep:
            ws.delete_instance(row.id)
    return st.with_instance_ids(state, ids)


def live_reading_text(state: st.ImageState, specs: dict[int, GaugeSpec], image: np.ndarray | None) -> str:
    g = state.active_gauge
    if g is None:
        return "No gauge selected: click to place **start**."
    missing = [n for n, lab in zip(KEYPOINT_NAMES, g.labelled(), strict=True) if not lab]
    if missing:
        return f"Place: **{', '.join(missing)}**"
    spec = spec_for_type(specs, g.gauge_type_id)
    sk = Skeleton.from_xy(g.keypoints[:, :2], visibility=g.keypoints[:, 2])
    h, w = image.shape[:2] if image is not None else (None, None)
    r = read_skeleton(sk, spec, image=image, image_wh=None if w is None else (w, h))
    if r.ok:
        return f"**{r.value:.4g} {spec.unit}** ({r.method.value}, needle {r.needle_source}) — {spec.name}"
    return f"Reading unavailable: `{r.reason.value}` — {r.message}"


def prelabel_drafts(
    image: np.ndarray, model, specs: dict[int, GaugeSpec], type_id: int | None = None
) -> list[st.GaugeDraft]:
    """Proposed gauges for an image: the model's skeletons, or, for a gauge type with
    a registered layout, the skeleton the dial refinement finds from the model's box
    and centre (its marks are usually far better placed; pipeline/refine.py).  The
    type is ``type_id`` when given, else the only registered type with a layout."""
    from pipeline.refine import refine_skeleton

    if type_id is None:
        with_layout = [tid for tid, sp in specs.items() if sp.layout is not None]
        type_id = with_layout[0] if len(with_layout) == 1 else None
    spec = specs.get(type_id) if type_id is not None else None
    drafts = []
    for d in model.predict(image):
        xy = d.keypoints_xy
        if spec is not None and spec.layout is not None:
            ref = refine_skeleton(image, d.box_xyxy, d.keypoints_xy[3], spec)
            if ref.skeleton_xy is not None:
                xy = ref.skeleton_xy
        drafts.append(st.GaugeDraft(keypoints=np.column_stack([xy, np.full(5, 2.0)]), gauge_type_id=type_id))
    return drafts


class ClientSession:
    """One browser tab."""

    def __init__(self, app: LabelerApp, client) -> None:
        self.app, self.client = app, client
        # Re-entrant: setting a widget's value in _redraw fires its on_update in this
        # thread; _redrawing makes those echoes no-ops.
        self.lock = threading.RLock()
        self._redrawing = False
        self.redraws = 0
        self.image_ids = [im.id for im in app.ws.images()]
        self.index = 0
        self.state = st.ImageState(image_id=self.image_ids[0]) if self.image_ids else None
        self.image: np.ndarray | None = None
        self.image_wh = (1, 1)
        self.image_handle = None
        self.point_handles: list = []
        client.scene.set_up_direction("-y")
        gui = client.gui
        self.mode = "Label"
        modes = gui.add_button_group("Mode", options=("Label", "Review"))
        modes.on_click(lambda e: self.set_mode(e.target.value))
        self.title = gui.add_markdown("")
        self._label_gui: list = [self.title]
        with self._fold("Image"):
            row = gui.add_button_group("Go", options=("Previous", "Next", "Next unlabelled"))
            row.on_click(lambda e: self.go(e.target.value))
        with self._fold("Keypoints"):
            self.cursor = gui.add_dropdown("Next click places", options=KEYPOINT_NAMES, initial_value="start")
            self.cursor.on_update(
                lambda _: self._do(lambda s: st.set_cursor(s, KEYPOINT_NAMES.index(self.cursor.value)))
            )
            self.vis = gui.add_button_group(
                "Visibility of it", options=("visible", "occluded", "not labelled")
            )
            self.vis.on_click(lambda e: self._set_vis(e.target.value))
        with self._fold("Gauges"):
            self.gauge_pick = gui.add_dropdown("Active gauge", options=("none",), initial_value="none")
            self.gauge_pick.on_update(lambda _: self._pick_gauge())
            self.type_pick = gui.add_dropdown(
                "Gauge type", options=self._type_options(), initial_value="(none)"
            )
            self.type_pick.on_update(lambda _: self._set_type())
            ops = gui.add_button_group("Edit", options=("New gauge", "Delete gauge", "Copy previous image"))
            ops.on_click(lambda e: self._gauge_op(e.target.value))
            view = gui.add_button_group("View", options=("Fit image", "Zoom to gauge"))
            view.on_click(lambda e: self._view(e.target.value))
            pre = gui.add_button("Pre-label with the model")
            pre.on_click(lambda _: self._prelabel())
        with self._fold("Gauge types", expand=False):
            self.reg_pick = gui.add_dropdown(
                "Edit", options=("(new)", *self._type_options()[1:]), initial_value="(new)"
            )
            self.reg_pick.on_update(lambda _: self._fill_type_form())
            self.reg_name = gui.add_text("Name", initial_value="")
            self.reg_unit = gui.add_text("Unit", initial_value="")
            self.reg_min = gui.add_number("Min", initial_value=0.0)
            self.reg_max = gui.add_number("Max", initial_value=10.0)
            self.reg_dir = gui.add_dropdown(
                "Direction", options=("clockwise", "counter-clockwise"), initial_value="clockwise"
            )
            self.reg_sweep = gui.add_number("Sweep (deg, 0: none)", initial_value=270.0, min=0.0, max=359.0)
            self.reg_use_est = gui.add_checkbox("Use the estimated layout", initial_value=False)
            self.reg_ticks = gui.add_text("Ticks (position=value, ...)", initial_value="")
            self.reg_tick_value = gui.add_number("Value of the next clicked tick", initial_value=0.0)
            tick_btn = gui.add_button("Click a tick on the image")
            tick_btn.on_click(lambda _: self._arm_tick())
            est = gui.add_button("Estimate layout from labelled skeletons")
            est.on_click(lambda _: self._estimate_layout())
            save = gui.add_button("Save type")
            save.on_click(lambda _: self._save_type())
            self.reg_info = gui.add_markdown("")
            self.clone_n = gui.add_number("Clones to render", initial_value=300, min=10, max=20000, step=10)
            clone_btn = gui.add_button("Make training data from this type")
            clone_btn.on_click(lambda _: self._make_clones())
            self.clone_bar = gui.add_progress_bar(0.0, visible=False)
            self.clone_info = gui.add_markdown("")
            self.clone_preview = gui.add_image(
                np.full((8, 8, 3), 255, np.uint8), label="clones", visible=False
            )
        self._cloning = False
        self._estimate = None
        self._tick_armed = False
        with self._fold("Export training set", expand=False):
            self.ex_name = gui.add_text("Folder name (in exports/)", initial_value="dataset")
            self.ex_format = gui.add_dropdown(
                "Format", options=("yolo-pose", "coco"), initial_value="yolo-pose"
            )
            self.ex_augment = gui.add_number(
                "Augmented copies per image", initial_value=0, min=0, max=100, step=1
            )
            self.ex_split = gui.add_text("Split train,val,test", initial_value="0.7,0.15,0.15")
            ex_btn = gui.add_button("Export")
            ex_btn.on_click(lambda _: self._export())
            self.ex_bar = gui.add_progress_bar(0.0, visible=False)
            self.ex_info = gui.add_markdown("")
        self._exporting = False
        self.reading = gui.add_markdown("")
        self._label_gui.append(self.reading)
        from .review_view import ReviewView

        self.review = ReviewView(self)
        for label, key, fn in (
            ("Undo", "Z", st.undo),
            ("Redo", "Y", st.redo),
        ):
            cmd = gui.add_command(label, hotkey=key, modifier="cmd/ctrl")
            cmd.on_trigger(lambda _e, fn=fn: self._do(fn))
        for k, name in enumerate(KEYPOINT_NAMES):
            cmd = gui.add_command(f"Place {name} next", hotkey=str(k + 1))
            cmd.on_trigger(lambda _e, k=k: self._do(lambda s: st.set_cursor(s, k)))
        for label, key in (("Next image", "N"), ("Previous image", "P"), ("Next unlabelled image", "U")):
            cmd = gui.add_command(label, hotkey=key)
            target = {"N": "Next", "P": "Previous", "U": "Next unlabelled"}[key]
            cmd.on_trigger(lambda _e, t=target: self.go(t))
        cmd = gui.add_command("New gauge", hotkey="G")
        cmd.on_trigger(lambda _e: self._gauge_op("New gauge"))
        cmd = gui.add_command("Mark next point occluded", hotkey="O")
        cmd.on_trigger(lambda _e: self._set_vis("occluded"))
        cmd = gui.add_command("Delete selected point", hotkey="X")
        cmd.on_trigger(lambda _e: self._set_vis("not labelled"))
        self.skeleton_handle = None
        self._camera_fixed = False
        client.camera.on_update(self._first_camera_report)
        self.open_image(0)

    # -- helpers --------------------------------------------------------------------------------
    def _fold(self, label: str, expand: bool = True):
        f = self.client.gui.add_folder(label, expand_by_default=expand)
        self._label_gui.append(f)
        return f

    def set_mode(self, mode: str) -> None:
        """Switch between labeling and review (each draws its own scene)."""
        with self.lock:
            if mode == self.mode:
                return
            self.mode = mode
            for h in self._label_gui:
                h.visible = mode == "Label"
            if mode == "Review":
                self._clear_label_scene()
                self.review.show()
            else:
                self.review.hide()
                self.open_image(self.index)

    def _clear_label_scene(self) -> None:
        for hnd in self.point_handles:
            if hnd is not None:
                hnd.remove()
        self.point_handles = []
        for attr in ("image_handle", "skeleton_handle"):
            hnd = getattr(self, attr)
            if hnd is not None:
                hnd.remove()
                setattr(self, attr, None)

    def _type_options(self) -> tuple[str, ...]:
        return ("(none)", *[f"{i}: {s.name}" for i, s in self.app.ws.gauge_types().items()])

    def _do(self, fn) -> None:
        with self.lock:
            if self.state is None or self._redrawing:
                return
            new = fn(self.state)
            if new is self.state:
                return
            changed = new.gauges != self.state.gauges
            self.state = save_state(self.app.ws, new, author=self.app.author) if changed else new
            self._redraw()

    def open_image(self, index: int) -> None:
        if not self.image_ids:
            self.title.content = "This workspace has no images yet: `gauge import WORKSPACE PHOTOS...`"
            return
        self.index = index % len(self.image_ids)
        image_id = self.image_ids[self.index]
        self.image = self.app.ws.load(image_id)
        h, w = self.image.shape[:2]
        self.image_wh = (w, h)
        gauges = drafts_from_db(self.app.ws, image_id)
        self.state = st.ImageState(
            image_id=image_id,
            gauges=gauges,
            active=0 if gauges else -1,
            cursor=0 if not gauges else st.next_cursor(gauges[0], st.N_KPT - 1),
        )
        display = self.image
        scale = max(w, h) / MAX_DISPLAY_SIDE
        if scale > 1:
            import cv2

            display = cv2.resize(self.image, (int(w / scale), int(h / scale)), interpolation=cv2.INTER_AREA)
        rh = RENDER_WIDTH * h / w
        rgb = display[:, :, ::-1]
        if self.image_handle is not None:
            self.image_handle.remove()
        self.image_handle = self.client.scene.add_image(
            "/image", rgb, render_width=RENDER_WIDTH, render_height=rh, format="jpeg"
        )
        self.image_handle.on_click(self._on_click)
        self._face_on_camera()
        self.title.content = f"**Image {self.index + 1} / {len(self.image_ids)}** — id {image_id}, {w} × {h}"
        self._redraw()

    def _face_on_camera(self, box_xyxy: np.ndarray | None = None) -> None:
        """Look at the image plane face-on with a narrow field of view (nearly
        orthographic), framing the whole image or ``box_xyxy`` (pixels)."""
        w, h = self.image_wh
        box = np.array([0.0, 0.0, w, h]) if box_xyxy is None else np.asarray(box_xyxy, float)
        cx, cy, _ = world_from_pixel((box[0] + box[2]) / 2, (box[1] + box[3]) / 2, self.image_wh)
        cam = self.client.camera
        try:
            aspect = float(cam.aspect)
        except Exception:  # no report from the browser yet
            aspect = 1.5
        # The control panel covers about the right quarter of the view: fit the box in
        # the rest and shift it left of the panel.
        free = GUI_FREE_FRACTION
        box_w = (box[2] - box[0]) / w * RENDER_WIDTH
        box_h = (box[3] - box[1]) / w * RENDER_WIDTH
        half_h = max(box_h / 2, box_w / 2 / (aspect * free))
        d = (half_h * 1.15) / np.tan(np.radians(FOV_DEG / 2))
        cx += (1 - free) / 2 * 2 * half_h * 1.15 * aspect
        # Order matters: position moves look_at, and up last keeps the view unrolled.
        cam.fov = np.radians(FOV_DEG)
        cam.position = (cx, cy, -d)
        cam.look_at = (cx, cy, 0.0)
        cam.up_direction = (0.0, -1.0, 0.0)

    def _view(self, what: str) -> None:
        g = self.state.active_gauge if self.state is not None else None
        if what == "Zoom to gauge" and g is not None and g.labelled().any():
            pts = g.keypoints[g.labelled(), :2]
            pad = max(20.0, 0.35 * float(np.ptp(pts, axis=0).max()))
            self._face_on_camera(np.array([*(pts.min(0) - pad), *(pts.max(0) + pad)]))
        else:
            self._face_on_camera()

    def _first_camera_report(self, _camera) -> None:
        # The browser reports its own initial camera once it is up; that report can
        # overwrite the pose set at connect time, so set it again once.
        if not self._camera_fixed:
            self._camera_fixed = True
            if self.mode == "Review":
                self.review.frame()
            else:
                self._face_on_camera()

    def go(self, where: str) -> None:
        with self.lock:
            if where == "Previous":
                self.open_image(self.index - 1)
            elif where == "Next":
                self.open_image(self.index + 1)
            else:
                labelled = {row.image_id for row in self.app.ws.instances()}
                for step in range(1, len(self.image_ids) + 1):
                    j = (self.index + step) % len(self.image_ids)
                    if self.image_ids[j] not in labelled:
                        self.open_image(j)
                        return
                self.client.add_notification(
                    "All labelled", "Every image has at least one gauge.", auto_close_seconds=3.0
                )

    def _arm_tick(self) -> None:
        g = self.state.active_gauge if self.state is not None else None
        if g is None or not g.labelled()[:4].all():
            self.reg_info.content = (
                "Label start, mid, end and center of a gauge first: ticks are placed on its scale."
            )
            return
        self._tick_armed = True
        self.reg_info.content = "Click the tick mark on the image."

    def _place_tick(self, px: tuple[float, float]) -> None:
        from .registry import RegistryError, format_ticks, parse_ticks, tick_position

        self._tick_armed = False
        g = self.state.active_gauge
        specs = self.app.ws.gauge_types()
        tid = self._reg_type_id()
        spec = specs.get(tid) if tid is not None else None
        try:
            if g is None or spec is None:
                raise RegistryError("ticks: pick the gauge type in 'Edit' and a labelled gauge first")
            pos = tick_position(g.keypoints, spec, px, self.image)
            current = list(parse_ticks(self.reg_ticks.value) or ())
        except RegistryError as e:
            self.reg_info.content = f"**{e}**"
            return
        from pipeline.schema import Tick

        current = sorted(
            [*current, Tick(position=round(pos, 4), value=float(self.reg_tick_value.value))],
            key=lambda t: t.position,
        )
        self.reg_ticks.value = format_ticks(tuple(current))
        self.reg_info.content = (
            f"tick at position {pos:.4f} = {self.reg_tick_value.value:g}; Save type to keep it"
        )

    def _on_click(self, event) -> None:
        px = pixel_from_ray(event.ray_origin, event.ray_direction, self.image_wh)
        if px is None:
            return
        if self.mode == "Review":
            self.review.click(px)
            return
        if self._tick_armed:
            self._place_tick(px)
            return
        self._do(lambda s: st.place(s, px[0], px[1]))

    def _on_drag(self, gauge: int, k: int, event) -> None:
        if event.phase != "end" and event.phase != "update":
            return
        p = event.end_position
        w, h = self.image_wh
        u, v = pixel_from_world(p[0], p[1], self.image_wh)
        if not (0 <= u <= w and 0 <= v <= h):
            return
        if event.phase == "update":
            handle = self.point_handles[gauge * st.N_KPT + k]
            if handle is not None:
                handle.position = world_from_pixel(u, v, self.image_wh, z=-0.002)
            return
        self._do(lambda s: st.move(s, gauge, k, u, v))

    def _set_vis(self, name: str) -> None:
        v = {"visible": 2, "occluded": 1, "not labelled": 0}[name]
        self._do(lambda s: st.set_visibility(s, s.cursor, v))

    def _pick_gauge(self) -> None:
        value = self.gauge_pick.value
        if value == "none" or self.state is None or self._redrawing:
            return
        i = int(value.split()[1]) - 1
        if i != self.state.active and i < len(self.state.gauges):
            self._do(lambda s: st.select(s, i))

    def _set_type(self) -> None:
        value = self.type_pick.value
        tid = None if value == "(none)" else int(value.split(":")[0])

        def apply(s: st.ImageState) -> st.ImageState:
            g = s.active_gauge
            if g is None or g.gauge_type_id == tid:
                return s
            gauges = tuple(
                replace(gg, gauge_type_id=tid) if i == s.active else gg for i, gg in enumerate(s.gauges)
            )
            return st.edit(s, gauges, active=s.active, cursor=s.cursor)

        self._do(apply)

    # -- registry -------------------------------------------------------------------------------
    def _reg_type_id(self) -> int | None:
        v = self.reg_pick.value
        return None if v == "(new)" else int(v.split(":")[0])

    def _fill_type_form(self) -> None:
        tid = self._reg_type_id()
        self._estimate = None
        self.reg_use_est.value = False
        if tid is None:
            return
        spec = self.app.ws.gauge_types()[tid]
        self.reg_name.value, self.reg_unit.value = spec.name, spec.unit
        self.reg_min.value, self.reg_max.value = spec.min_value, spec.max_value
        self.reg_dir.value = spec.direction.value
        self.reg_sweep.value = round(spec.layout.sweep_deg, 2) if spec.layout else 0.0
        from .registry import format_ticks

        self.reg_ticks.value = format_ticks(spec.ticks)
        self.reg_info.content = f"layout: {spec.layout}" if spec.layout else "no layout registered"

    def _estimate_layout(self) -> None:
        from .registry import RegistryError, estimate_type_layout, layout_text

        tid = self._reg_type_id()
        if tid is None:
            self.reg_info.content = "Save the type first, then label a few gauges of it."
            return
        try:
            self._estimate = estimate_type_layout(self.app.ws, tid)
        except RegistryError as e:
            self.reg_info.content = f"**{e}**"
            return
        self.reg_info.content = layout_text(self._estimate)

    def _save_type(self) -> None:
        from .registry import RegistryError, parse_ticks, save_type, spec_from_form

        layout = self._estimate.layout if (self.reg_use_est.value and self._estimate is not None) else None
        try:
            ticks = parse_ticks(self.reg_ticks.value)
            spec = spec_from_form(
                ticks=ticks,
                name=self.reg_name.value,
                unit=self.reg_unit.value,
                min_value=float(self.reg_min.value),
                max_value=float(self.reg_max.value),
                direction=self.reg_dir.value,
                sweep_deg=float(self.reg_sweep.value) or None,
                layout=layout,
            )
            tid = save_type(self.app.ws, spec, self._reg_type_id())
        except RegistryError as e:
            self.client.add_notification("Not saved", str(e), auto_close_seconds=6.0)
            self.reg_info.content = f"**{e}**"
            return
        options = ("(new)", *self._type_options()[1:])
        self.reg_pick.options = options
        self.reg_pick.value = next(o for o in options if o.startswith(f"{tid}:"))
        self.reg_info.content = f"saved: {spec.name}"
        with self.lock:
            self._redraw()

    def _gauge_op(self, op: str) -> None:
        if op == "New gauge":
            self._do(st.new_gauge)
        elif op == "Delete gauge":
            self._do(lambda s: st.delete_gauge(s, s.active) if s.active >= 0 else s)
        elif op == "Copy previous image" and self.index > 0:
            prev = drafts_from_db(self.app.ws, self.image_ids[self.index - 1])
            self._do(lambda s: st.copy_previous(s, prev))

    def _export(self) -> None:
        """Export the workspace's labels (with augmentation) in a worker thread, with a
        progress bar; the folder is created under the workspace's ``exports/``."""
        from datasets.export import export_workspace

        if self._exporting:
            return
        try:
            out = export_folder(self.app.ws.root, self.ex_name.value)
            fractions = tuple(float(v) for v in self.ex_split.value.split(","))
            if len(fractions) != 3:
                raise ValueError
        except ValueError as e:
            msg = str(e) or f"split must be three fractions like 0.7,0.15,0.15, got {self.ex_split.value!r}"
            self.ex_info.content = f"**Not exported:** {msg}"
            return
        self._exporting = True
        self.ex_bar.value, self.ex_bar.visible = 0.0, True
        self.ex_info.content = f"exporting to `{out}` …"
        fmt, n_aug = self.ex_format.value, int(self.ex_augment.value)

        def progress(done: int, total: int, elapsed: str) -> None:
            self.ex_bar.value = 100.0 * done / max(total, 1)
            self.ex_info.content = f"exporting to `{out}`: {done} / {total} images ({elapsed})"

        def work(ws: Workspace) -> str:
            counts = export_workspace(ws, out, fmt=fmt, augment_n=n_aug, split=fractions, progress=progress)
            return f"exported to `{out}`: " + ", ".join(f"{k} {v}" for k, v in counts.items())

        self._background(work, self.ex_bar, self.ex_info, "_exporting", failed="Export failed")

    def _make_clones(self) -> None:
        """Clone scenes of the type picked in 'Edit' from its labelled photos, in a worker
        thread with a progress bar; a preview of source photo, clean face and clones."""
        from datasets.clone import FaceError, make_clone_set

        tid = self._reg_type_id()
        if tid is None:
            self.clone_info.content = "Pick the gauge type in 'Edit' first (and label a photo of it)."
            return
        if self._cloning:
            return
        name = self.app.ws.gauge_types()[tid].name
        safe = "".join(c if c.isalnum() or c in "-_" else "-" for c in name).strip("-") or str(tid)
        out = export_folder(self.app.ws.root, f"clones-{safe}")
        n = int(self.clone_n.value)
        self._cloning = True
        self.clone_bar.value, self.clone_bar.visible = 0.0, True
        self.clone_info.content = f"rendering {n} clones of **{name}** …"

        def progress(done: int, total: int, _t0: float, what: str) -> None:
            self.clone_bar.value = 100.0 * done / max(total, 1)
            self.clone_info.content = f"{what}: {done} / {total}"

        def work(ws: Workspace) -> str:
            try:
                rep = make_clone_set(ws, out, type_ids=[tid], n=n, progress=progress)
            except FaceError as e:
                return f"**No training data:** {e}"
            import cv2

            grid = cv2.imread(str(out / "preview.jpg"))
            if grid is not None:
                self.clone_preview.image = grid[:, :, ::-1]
                self.clone_preview.visible = True
            failed = "".join(f"\n\nno face from image {i}: {why}" for i, _, why in rep.failed)
            return (
                f"wrote `{out}` ({', '.join(f'{k} {v}' for k, v in rep.counts.items())}); fine-tune with "
                f"`gauge train {out / 'data.yaml'} --weights static/models/gauge-pose.pt`" + failed
            )

        self._background(work, self.clone_bar, self.clone_info, "_cloning", failed="Failed")

    def _background(self, work, bar, info, busy_attr: str, *, failed: str) -> None:
        """Run ``work(ws)`` in a worker thread with its own workspace connection (SQLite
        objects stay in the thread that made them); its returned text, or the error,
        goes to ``info``; ``bar`` ends at 100 %; ``busy_attr`` is cleared at the end."""

        def run() -> None:
            try:
                with Workspace(self.app.ws.root, create=False) as ws:
                    info.content = work(ws)
                bar.value = 100.0
            except Exception as e:  # shown to the person; the app keeps running
                info.content = f"**{failed}:** {e}"
            finally:
                setattr(self, busy_attr, False)

        threading.Thread(target=run, daemon=True).start()

    def _prelabel(self) -> None:
        model = self.app.model()
        if model is None or self.image is None:
            self.client.add_notification("No model", "No ONNX model is available.", auto_close_seconds=4.0)
            return
        value = self.type_pick.value
        picked = None if value == "(none)" else int(value.split(":")[0])
        drafts = prelabel_drafts(self.image, model, self.app.ws.gauge_types(), picked)

        def add(s: st.ImageState) -> st.ImageState:
            gauges = (*s.gauges, *drafts)
            return st.edit(s, gauges, active=len(gauges) - 1 if drafts else s.active, cursor=s.cursor)

        self._do(add)
        self.client.add_notification(
            "Pre-labelled", f"{len(drafts)} gauge(s) proposed: check each point.", auto_close_seconds=4.0
        )

    # -- drawing --------------------------------------------------------------------------------
    def _redraw(self) -> None:
        self._redrawing = True
        try:
            self._draw()
        finally:
            self._redrawing = False
            self.redraws += 1

    def _draw(self) -> None:
        s = self.state
        if s is None:
            return
        scene = self.client.scene
        for hnd in self.point_handles:
            if hnd is not None:
                hnd.remove()
        self.point_handles = []
        if self.skeleton_handle is not None:
            self.skeleton_handle.remove()
            self.skeleton_handle = None
        radius = 0.008 * RENDER_WIDTH
        segs, cols = [], []
        for gi, g in enumerate(s.gauges):
            active = gi == s.active
            for k in range(st.N_KPT):
                x, y, v = g.keypoints[k]
                if v <= 0:
                    self.point_handles.append(None)
                    continue
                colour = KP_COLOURS[k] if active else (160, 160, 160)
                hnd = scene.add_icosphere(
                    f"/gauges/{gi}/kp{k}",
                    radius=radius * (1.0 if v == 2 else 0.7),
                    color=colour,
                    position=world_from_pixel(x, y, self.image_wh, z=-0.002),
                )
                hnd.on_drag("left")(lambda e, gi=gi, k=k: self._on_drag(gi, k, e))
                hnd.on_click(lambda e, gi=gi, k=k: self._do(lambda s2: st.select(s2, gi, k)))
                if active:
                    scene.add_label(
                        f"/gauges/{gi}/kp{k}/label", KEYPOINT_NAMES[k] + ("" if v == 2 else " (occl.)")
                    )
                self.point_handles.append(hnd)
            c = g.keypoints[3]
            for k in (0, 1, 2, 4):
                if c[2] > 0 and g.keypoints[k, 2] > 0:
                    segs.append(
                        [
                            world_from_pixel(*c[:2], self.image_wh, -0.001),
                            world_from_pixel(*g.keypoints[k, :2], self.image_wh, -0.001),
                        ]
                    )
                    cols.append([KP_COLOURS[k] if active else (160, 160, 160)] * 2)
        if segs:
            self.skeleton_handle = scene.add_line_segments(
                "/skeleton", np.array(segs), np.array(cols, np.uint8), thickness=3.0, thickness_units="screen"
            )
        options = ("none",) + tuple(f"gauge {i + 1}" for i in range(len(s.gauges)))
        self.gauge_pick.options = options
        self.gauge_pick.value = options[s.active + 1] if s.active >= 0 else "none"
        self.cursor.value = KEYPOINT_NAMES[s.cursor]
        g = s.active_gauge
        self.type_pick.options = self._type_options()
        if g is not None and g.gauge_type_id is not None:
            match = [o for o in self.type_pick.options if o.startswith(f"{g.gauge_type_id}:")]
            self.type_pick.value = match[0] if match else "(none)"
        vis = "–" if g is None else VIS_NAMES[int(g.keypoints[s.cursor, 2])]
        self.reading.content = f"Next click: **{KEYPOINT_NAMES[s.cursor]}** ({vis})\n\n" + live_reading_text(
            s, self.app.ws.gauge_types(), self.image
        )


class LabelerApp:
    def __init__(
        self,
        workspace: Path,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        model_path: Path | None = None,
        author: str = "",
    ) -> None:
        import viser

        self.ws = Workspace(workspace)
        self.author = author
        self._model_path = model_path
        self._model = None
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.gui.configure_theme(control_width="large")
        self.sessions: dict[int, ClientSession] = {}
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(lambda c: self.sessions.pop(c.client_id, None))

    def _connect(self, client) -> None:
        self.sessions[client.client_id] = ClientSession(self, client)

    def model(self):
        if self._model is None:
            from pipeline.cli import DEFAULT_MODEL
            from pipeline.detector import PoseModel

            path = self._model_path or DEFAULT_MODEL
            if not Path(path).is_file():
                return None
            self._model = PoseModel(path)
        return self._model

    @property
    def port(self) -> int:
        return self.server.get_port()

    def stop(self) -> None:
        self.server.stop()
        self.ws.close()
