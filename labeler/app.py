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

from datasets.store import StaleWriteError, Workspace
from pipeline.config import DEFAULT_CROP_MODEL, DEFAULT_MODEL
from pipeline.detector import CropKeypointModel, PoseModel
from pipeline.schema import KEYPOINT_NAMES

from . import image_list
from . import state as st
from .access import LOOPBACK_HOSTS, close_connection, gate_connection
from .label_scene import LabelScene
from .markup import md_text
from .model import (
    MAX_DISPLAY_SIDE,
    RENDER_WIDTH,
    drafts_from_db,
    live_reading_text,
    next_click_text,
    pixel_from_ray,
    pixel_from_world,
    prelabel_drafts,
    save_state,
)
from .panels import ExportPanel, TypePanel
from .photo_view import PhotoView
from .review_view import ReviewView

PICK_IMAGE = "(pick an image)"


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
        self.versions: dict[int, int] = {}
        """Instance id → the version of it this tab read or wrote (see :func:`save_state`)."""
        self.type_default: int | None = None
        """The gauge type new gauges get: the one last picked (shown while no gauge is active)."""
        self.image: np.ndarray | None = None
        self.image_wh = (1, 1)
        self.image_handle = None
        client.scene.set_up_direction("-y")
        # A flat photo needs no shadows: their maps cost the browser more than the photo
        # itself (software WebGL, gauge bench click).
        client.scene.configure_default_lights(enabled=True, cast_shadow=False)
        client.scene.configure_environment_map(None)
        self.marks = LabelScene(self)
        self.mode = "Label"
        self._build_panel(client.gui)
        self.review = ReviewView(self)
        self._bind_hotkeys(client.gui)
        # Left-drag never orbits: on the photo it pans, beside it it draws a box to zoom to.
        self.view = PhotoView(self)
        self.open_image(0)

    def _build_panel(self, gui) -> None:
        """Label mode's control panel, fold by fold."""
        modes = gui.add_button_group("Mode", options=("Label", "Review"))
        modes.on_click(lambda e: self.set_mode(e.target.value))
        self.title = gui.add_markdown("")
        self._label_gui: list = [self.title]
        with self._fold("Image"):
            row = gui.add_button_group("Go", options=("Previous", "Next", "Next unlabelled"))
            row.on_click(lambda e: self.go(e.target.value))
            self.list_filter = gui.add_dropdown(
                "Show images", options=image_list.FILTERS, initial_value="all"
            )
            self.list_filter.on_update(lambda _: self._refresh_image_list())
            self.image_list = gui.add_dropdown("Jump to", options=(PICK_IMAGE,), initial_value=PICK_IMAGE)
            self.image_list.on_update(lambda _: self._jump())
            self._refresh_filter_options()
            self._refresh_image_list()
        with self._fold("Keypoints"):
            self.cursor = gui.add_dropdown("Next click places", options=KEYPOINT_NAMES, initial_value="start")
            self.cursor.on_update(
                lambda _: self._do(lambda s: st.set_cursor(s, KEYPOINT_NAMES.index(self.cursor.value)))
            )
            self.vis = gui.add_button_group(
                "Visibility of it", options=("visible", "occluded", "not labelled")
            )
            self.vis.on_click(lambda e: self._set_vis(e.target.value))
            confirm = gui.add_button("Confirm proposal (C)")
            confirm.on_click(lambda _: self._do(st.confirm))
        with self._fold("Gauges"):
            self.gauge_pick = gui.add_dropdown("Active gauge", options=("none",), initial_value="none")
            self.gauge_pick.on_update(lambda _: self._pick_gauge())
            self.type_pick = gui.add_dropdown(
                "Gauge type", options=self._type_options(), initial_value="(none)"
            )
            self.type_pick.on_update(lambda _: self._set_type())
            ops = gui.add_button_group("Edit", options=("New gauge", "Delete gauge", "Copy previous image"))
            ops.on_click(lambda e: self._gauge_op(e.target.value))
            box_ops = gui.add_button_group("Box", options=("Draw box", "Derive box"))
            box_ops.on_click(lambda e: self._box_op(e.target.value))
            view = gui.add_button_group("View", options=("Fit image", "Zoom to gauge"))
            view.on_click(lambda e: self.view.show(e.target.value))
            # Markers small enough to leave the needle and numerals readable; the lines
            # can be hidden altogether.
            self.marker_size = gui.add_slider("Marker size", min=0.3, max=2.0, step=0.1, initial_value=1.0)
            self.show_lines = gui.add_checkbox("Skeleton lines", initial_value=True)
            for control in (self.marker_size, self.show_lines):
                control.on_update(lambda _: self._redraw_locked())
            pre = gui.add_button("Pre-label with the model")
            pre.on_click(lambda _: self._prelabel())
        with self._fold("Gauge types", expand=False):
            self.types = TypePanel(self, gui)
        with self._fold("Export training set", expand=False):
            self.export_panel = ExportPanel(self, gui)
        self.reading = gui.add_markdown("")
        self._label_gui.append(self.reading)

    def _bind_hotkeys(self, gui) -> None:
        # Hotkeys act in their own mode only.  A, W, S, D, Q, E and the arrows move
        # viser's camera, so review accepts with C (as Label mode confirms).
        for label, key, fn in (
            ("Undo", "Z", st.undo),
            ("Redo", "Y", st.redo),
        ):
            cmd = gui.add_command(label, hotkey=key, modifier="cmd/ctrl")
            cmd.on_trigger(lambda _e, fn=fn: self._in_mode("Label", lambda: self._do(fn, stamp=False)))
        label_keys = [
            *(
                (f"Place {name} next", str(k + 1), lambda k=k: self._do(lambda s: st.set_cursor(s, k)))
                for k, name in enumerate(KEYPOINT_NAMES)
            ),
            ("Next image", "N", lambda: self.go("Next")),
            ("Previous image", "P", lambda: self.go("Previous")),
            ("Next unlabelled image", "U", lambda: self.go("Next unlabelled")),
            ("New gauge", "G", lambda: self._gauge_op("New gauge")),
            ("Mark next point occluded", "O", lambda: self._set_vis("occluded")),
            ("Delete selected point", "X", lambda: self._set_vis("not labelled")),
            ("Confirm model proposal", "C", lambda: self._do(st.confirm)),
        ]
        review_keys = [
            ("Review: accept", "C", lambda: self.review.act("Accept")),
            ("Review: reject", "R", lambda: self.review.act("Reject")),
            ("Review: next reading", "J", lambda: self.review.step(1)),
            ("Review: previous reading", "K", lambda: self.review.step(-1)),
        ]
        for mode, keys in (("Label", label_keys), ("Review", review_keys)):
            for label, key, fn in keys:
                cmd = gui.add_command(label, hotkey=key)
                cmd.on_trigger(lambda _e, mode=mode, fn=fn: self._in_mode(mode, fn))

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
        self.marks.clear()
        self.types.clear_numerals()
        if self.image_handle is not None:
            self.image_handle.remove()
            self.image_handle = None

    def _type_options(self) -> tuple[str, ...]:
        return ("(none)", *[f"{i}: {s.name}" for i, s in self.app.ws.gauge_types().items()])

    def _in_mode(self, mode: str, fn) -> None:
        """Run a hotkey's action only in its own mode."""
        if self.mode == mode:
            fn()

    def _do(self, fn, *, stamp: bool = True) -> bool:
        """Apply a state function, save what it changed and redraw; True if anything
        changed.  ``stamp``: the changed gauges are the current author's (not for
        undo and redo, which restore records as they were).  A write that another
        tab made stale is refused: the image is reloaded with a notice."""
        with self.lock:
            if self.state is None or self._redrawing:
                return False
            new = fn(self.state)
            if new is self.state:
                return False
            if new.gauges != self.state.gauges:
                if stamp:
                    new = st.stamp_author(new, self.state, self.app.author)
                try:
                    new, self.versions = save_state(self.app.ws, self.state, new, self.versions)
                except StaleWriteError:
                    self.reload_gauges(
                        "Not saved: another tab changed this image meanwhile. Its gauges are shown now."
                    )
                    return False
                self.app.gauges_changed(self, new.image_id)
            self.state = new
            self._redraw()
            return True

    def reload_gauges(self, notice: str | None = None) -> None:
        """Show the image's gauges as stored (after another tab's edit, or a refused
        write), keeping the active gauge and cursor where they still exist; the undo
        history is dropped (it was made against the old gauges)."""
        with self.lock:
            if self.state is None or self.mode != "Label":
                return
            gauges, self.versions = drafts_from_db(self.app.ws, self.state.image_id)
            active = self.state.active if self.state.active < len(gauges) else len(gauges) - 1
            cursor = self.state.cursor
            if active >= 0 and gauges[active].labelled()[cursor]:
                cursor = st.next_cursor(gauges[active], cursor)
            self.state = st.ImageState(
                image_id=self.state.image_id, gauges=gauges, active=active, cursor=cursor
            )
            self._redraw()
        if notice:
            self.client.add_notification("Image reloaded", notice, auto_close_seconds=6.0)

    def open_image(self, index: int) -> None:
        if not self.image_ids:
            self.title.content = "This workspace has no images yet: `gauge import WORKSPACE PHOTOS...`"
            return
        self.index = index % len(self.image_ids)
        image_id = self.image_ids[self.index]
        self.image = self.app.ws.load(image_id)
        self.types.clear_numerals()
        h, w = self.image.shape[:2]
        self.image_wh = (w, h)
        gauges, self.versions = drafts_from_db(self.app.ws, image_id)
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
        self.image_handle.on_drag("left")(self.view.on_pan)
        self.view.face_on()
        name = Path(self.app.ws.image(image_id).original_path).name
        self.title.content = (
            f"**Image {self.index + 1} / {len(self.image_ids)}** — {md_text(name)} (id {image_id}), {w} × {h}"
        )
        self._redraw()

    def _refresh_filter_options(self) -> None:
        """*Show images* offers the fixed filters and every registered gauge type."""
        types = self.app.ws.gauge_types()
        self.list_filter.options = image_list.filter_options({i: spec.name for i, spec in types.items()})

    def _refresh_image_list(self) -> None:
        """The *Jump to* list: the images the *Show images* filter keeps, by original
        name, under a "(pick an image)" entry that does nothing (so that setting the
        list from here never moves the tab to another image)."""
        ws = self.app.ws
        rows = {im.id: im for im in ws.images()}
        images = [rows[i] for i in self.image_ids]
        keep = image_list.shown(images, ws.instances(), self.list_filter.value)
        self.image_list.options = (PICK_IMAGE, *(image_list.label(i, images[i]) for i in keep))
        self.image_list.value = PICK_IMAGE

    def _jump(self) -> None:
        if self.image_list.value == PICK_IMAGE:
            return
        index = int(self.image_list.value.split(":")[0]) - 1
        if index != self.index:
            with self.lock:
                self.open_image(index)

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

    def _on_click(self, event) -> None:
        px = pixel_from_ray(event.ray_origin, event.ray_direction, self.image_wh)
        if px is None:
            return
        if self.mode == "Review":
            self.review.click(px)
            return
        if self.types.tick_armed:
            self.types.place_tick(px)
            return
        if not self._do(lambda s: st.place(s, px[0], px[1], gauge_type_id=self.type_default)):
            self.client.add_notification(
                "Nothing placed",
                "All five points of this gauge are placed. Drag a point to move it, or select it "
                "(click it, or press its number 1-5) and click its new place; G starts a new gauge.",
                auto_close_seconds=5.0,
            )

    def _on_drag(self, gauge: int, k: int, event) -> None:
        if event.phase != "end" and event.phase != "update":
            return
        p = event.end_position
        w, h = self.image_wh
        u, v = pixel_from_world(p[0], p[1], self.image_wh)
        if not (0 <= u <= w and 0 <= v <= h):
            return
        if event.phase == "update":
            self.marks.move_marker(gauge, k, u, v)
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
        """The picked type becomes the active gauge's (saved at once) and the one new
        gauges get; the dropdown always shows what is stored."""
        if self._redrawing:
            return
        value = self.type_pick.value
        tid = None if value == "(none)" else int(value.split(":")[0])
        self.type_default = tid

        def apply(s: st.ImageState) -> st.ImageState:
            g = s.active_gauge
            if g is None or g.gauge_type_id == tid:
                return s
            gauges = tuple(
                replace(gg, gauge_type_id=tid) if i == s.active else gg for i, gg in enumerate(s.gauges)
            )
            return st.edit(s, gauges, active=s.active, cursor=s.cursor)

        if not self._do(apply):
            with self.lock:
                self._redraw()

    # -- registry -------------------------------------------------------------------------------
    def _box_op(self, op: str) -> None:
        """Draw box: the next drag (on the photo or beside it) is the active gauge's box,
        kept as drawn (exports keep it); Derive box: back to the box from its keypoints."""
        if self.state is None or self.state.active_gauge is None:
            self.client.add_notification("No gauge", "Select or start a gauge first.", auto_close_seconds=3.0)
            return
        if op == "Draw box":
            self.view.box_armed = True
            self.client.add_notification(
                "Draw the box", "Drag a box round the gauge's housing.", auto_close_seconds=4.0
            )
        else:
            self.view.box_armed = False
            self._do(lambda s: st.set_box(s, None))

    def _gauge_op(self, op: str) -> None:
        if op == "New gauge":
            self._do(lambda s: st.new_gauge(s, gauge_type_id=self.type_default))
        elif op == "Delete gauge":
            self._do(lambda s: st.delete_gauge(s, s.active) if s.active >= 0 else s)
        elif op == "Copy previous image" and self.index > 0:
            prev, _ = drafts_from_db(self.app.ws, self.image_ids[self.index - 1])
            self._do(lambda s: st.copy_previous(s, prev))

    def _prelabel(self) -> None:
        model = self.app.model()
        if model is None or self.image is None:
            self.client.add_notification("No model", "No ONNX model is available.", auto_close_seconds=4.0)
            return
        value = self.type_pick.value
        picked = None if value == "(none)" else int(value.split(":")[0])
        drafts = prelabel_drafts(self.image, model, self.app.ws.gauge_types(), picked, self.app.crop_model())

        def add(s: st.ImageState) -> st.ImageState:
            gauges = (*s.gauges, *drafts)
            return st.edit(s, gauges, active=len(gauges) - 1 if drafts else s.active, cursor=s.cursor)

        self._do(add)
        self.client.add_notification(
            "Pre-labelled", f"{len(drafts)} gauge(s) proposed: check each point.", auto_close_seconds=4.0
        )

    # -- drawing --------------------------------------------------------------------------------
    def _redraw_locked(self) -> None:
        with self.lock:
            self._redraw()

    def _redraw(self) -> None:
        self._redrawing = True
        try:
            self._draw()
        finally:
            self._redrawing = False
            self.redraws += 1

    def _draw(self) -> None:
        """The photo's markers (:class:`LabelScene`) and the panel, from the state."""
        s = self.state
        if s is None:
            return
        nxt = next_click_text(s)
        self.marks.draw(s, nxt.replace("**", ""))
        options = ("none",) + tuple(f"gauge {i + 1}" for i in range(len(s.gauges)))
        self.gauge_pick.options = options
        self.gauge_pick.value = options[s.active + 1] if s.active >= 0 else "none"
        self.cursor.value = KEYPOINT_NAMES[s.cursor]
        g = s.active_gauge
        # The dropdown shows the active gauge's stored type, or (no active gauge) the
        # type a new gauge gets: never a leftover of another image.
        self.type_pick.options = self._type_options()
        shown = g.gauge_type_id if g is not None else self.type_default
        match = [o for o in self.type_pick.options if shown is not None and o.startswith(f"{shown}:")]
        self.type_pick.value = match[0] if match else "(none)"
        self.reading.content = nxt + "\n\n" + live_reading_text(s, self.app.ws.gauge_types(), self.image)


class LabelerApp:
    """The app's server: one :class:`ClientSession` per accepted browser tab.

    Security: the server binds 127.0.0.1 unless told otherwise, and refuses every
    WebSocket whose Origin is not the app's own page (:mod:`labeler.access`),
    so a web page elsewhere cannot drive it.  On another address (``--host
    0.0.0.0``) the app has no login: each launch makes a secret ``token``, printed by
    ``gauge app``, that a tab must enter before it sees anything."""

    def __init__(
        self,
        workspace: Path,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        model_path: Path | None = None,
        author: str = "",
        create: bool = True,
        require_token: bool | None = None,
    ) -> None:
        """``require_token``: ask each tab for the launch's access token (default: on
        any bind that is not loopback)."""
        import secrets

        import viser

        self.ws = Workspace(workspace, create=create)
        self.author = author
        self.host = host
        if require_token is None:
            require_token = host not in LOOPBACK_HOSTS
        self.token = secrets.token_urlsafe(16) if require_token else None
        self._model_path = model_path
        self._model = None
        self._crop_model = None
        self._dial_ocr = None
        self.refused: list[str] = []
        """Why each refused connection was refused (also printed)."""
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.gui.configure_theme(control_width="large")
        self.sessions: dict[int, ClientSession] = {}
        self._sessions_lock = threading.Lock()
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    def _connect(self, client) -> None:
        """Let the tab in (after its token, where one is asked for) or refuse it."""
        gate_connection(self, client)

    def _close(self, client, why: str) -> None:
        close_connection(self, client, why)

    def _start_session(self, client) -> None:
        sess = ClientSession(self, client)
        with self._sessions_lock:
            self.sessions[client.client_id] = sess

    def _disconnect(self, client) -> None:
        with self._sessions_lock:
            self.sessions.pop(client.client_id, None)

    def gauges_changed(self, source: ClientSession, image_id: int) -> None:
        """After a tab saved an edit: every other tab on that image shows the stored
        gauges again (in its own thread: no tab's lock is held while another's is taken)."""
        with self._sessions_lock:
            others = [
                s
                for s in self.sessions.values()
                if s is not source and s.state is not None and s.state.image_id == image_id
            ]
        for other in others:
            threading.Thread(target=other.reload_gauges, daemon=True).start()

    def model(self):
        if self._model is None:
            path = self._model_path or DEFAULT_MODEL
            if not Path(path).is_file():
                return None
            self._model = PoseModel(path)
        return self._model

    def crop_model(self):
        """The bundled second-stage crop keypoint model, or None where none is installed."""
        if self._crop_model is None:
            if not DEFAULT_CROP_MODEL.is_file():
                return None
            self._crop_model = CropKeypointModel(DEFAULT_CROP_MODEL)
        return self._crop_model

    def dial_ocr(self):
        """The numeral reader (rapidocr's bundled models), made on first use; raises
        ModelFileError where rapidocr is not installed."""
        with self._sessions_lock:
            if self._dial_ocr is None:
                from pipeline.numerals import DialOcr

                self._dial_ocr = DialOcr()
            return self._dial_ocr

    @property
    def port(self) -> int:
        return self.server.get_port()

    def stop(self) -> None:
        self.server.stop()
        self.ws.close()
