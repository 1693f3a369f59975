"""The review tab of the app: a queue of flagged readings and three panels side by side.

Left, the raw photo with the skeleton (click or drag a point to correct it; the
reading is recomputed at once); middle, the dial rectified from the keypoints;
right, the dial rectified through the ArUco marker, or a "no marker" panel.
Decisions (accept, correct, manual value, reject) go to the workspace with who
and when (:mod:`datasets.review`); a corrected skeleton becomes a training label.
The raw photo sits where the labeling view puts it, so the same click-ray mapping
holds; the rectified panels are placed to its right.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

from datasets.history import history, to_csv, to_json, trend_plot
from datasets.review import SORTS, ReviewError, decide, reading_items, reread, spec_for_type
from pipeline.aruco import read_with_marker
from pipeline.rectify import FRAME_CENTER_PX, FRAME_RADIUS_PX, FRAME_SIZE_PX, warp_to_frame
from pipeline.schema import KEYPOINT_NAMES, GaugeSpec, Reading, Skeleton

from .markup import md_text
from .model import KP_COLOURS, MAX_DISPLAY_SIDE, RENDER_WIDTH, pixel_from_world, world_from_pixel

if TYPE_CHECKING:
    from .app import ClientSession

FLAG_NAMES = ("unavailable", "preview_model", "low_confidence", "low_quality", "aruco_disagrees", "jump")
PANEL_GAP = 0.05
"""World units between panels (the raw image is RENDER_WIDTH wide)."""


def reading_line(r: Reading, unit: str) -> str:
    """A reading in words (plain text: escape it for markdown)."""
    if r.ok:
        return f"{r.value:.4g} {unit} ({r.method.value})"
    return f"unavailable: {r.reason.value}"


def _message_panel(text: str, size: int = FRAME_SIZE_PX) -> np.ndarray:
    img = np.full((size, size, 3), 235, np.uint8)
    y = size // 2 - 10
    for line in text.split("\n"):
        (tw, _), _ = cv2.getTextSize(line, cv2.FONT_HERSHEY_SIMPLEX, 0.7, 2)
        cv2.putText(
            img, line, ((size - tw) // 2, y), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (60, 60, 60), 2, cv2.LINE_AA
        )
        y += 32
    return img


def _banner(img: np.ndarray, text: str, *, ok: bool) -> np.ndarray:
    """A copy of ``img`` with ``text`` on a white strip along its top."""
    out = img.copy()
    scale = max(out.shape[1] / 450, 0.8)
    cv2.rectangle(out, (0, 0), (out.shape[1], int(34 * scale)), (255, 255, 255), -1)
    colour = (40, 160, 40) if ok else (40, 40, 220)
    org = (int(8 * scale), int(24 * scale))
    thick = max(1, int(2 * scale))
    cv2.putText(out, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.6 * scale, colour, thick, cv2.LINE_AA)
    return out


def rectified_panel(image: np.ndarray, r: Reading, title: str, unit: str) -> np.ndarray:
    """The dial warped to the frontal frame with the needle and the reading drawn on it."""
    if r.homography is None:
        return _message_panel(f"{title}\nnot rectified:\n{r.reason.value if r.reason else '?'}")
    frame = warp_to_frame(image, np.asarray(r.homography))
    c = tuple(int(v) for v in FRAME_CENTER_PX)
    cv2.circle(frame, c, int(FRAME_RADIUS_PX), (255, 200, 0), 1, cv2.LINE_AA)
    if r.needle_angle_deg is not None:
        a = np.radians(r.needle_angle_deg)
        tip = (int(c[0] + FRAME_RADIUS_PX * np.sin(a)), int(c[1] - FRAME_RADIUS_PX * np.cos(a)))
        cv2.line(frame, c, tip, (255, 0, 255), 2, cv2.LINE_AA)
    return _banner(frame, f"{title}: {reading_line(r, unit)}", ok=r.ok)


class ReviewView:
    """The review tab of one browser session (its scene nodes live under /review)."""

    def __init__(self, session: ClientSession) -> None:
        self.s = session
        self.ws = session.app.ws
        gui = session.client.gui
        self.items: list = []
        self.current = None
        self.kp: np.ndarray | None = None
        self.image: np.ndarray | None = None
        self.handles: list = []
        """The draggable keypoints, by index (None where not labelled)."""
        self.nodes: dict = {}
        """Scene nodes under /review by name: raw, kp, aruco, skeleton."""
        self.folders = []
        with self._folder("Review queue"):
            self.summary = gui.add_markdown("")
            self.flag = gui.add_dropdown("Flag", options=("all", *FLAG_NAMES), initial_value="all")
            self.type = gui.add_dropdown("Gauge type", options=self._type_options(), initial_value="all")
            self.sort = gui.add_dropdown("Sort", options=SORTS, initial_value="priority")
            self.show_done = gui.add_checkbox("Include reviewed", initial_value=False)
            for h in (self.flag, self.type, self.sort, self.show_done):
                h.on_update(lambda _: self.refresh())
            self.pick = gui.add_dropdown("Reading", options=("none",), initial_value="none")
            self.pick.on_update(lambda _: self._picked())
            nav = gui.add_button_group("Go", options=("Previous", "Next"))
            nav.on_click(lambda e: self.step(-1 if e.target.value == "Previous" else 1))
        with self._folder("Decision"):
            self.panels_md = gui.add_markdown("")
            self.click_moves = gui.add_dropdown("Click moves", options=KEYPOINT_NAMES, initial_value="tip")
            acts = gui.add_button_group("Action", options=("Accept", "Reject", "Reset keypoints"))
            acts.on_click(lambda e: self.act(e.target.value))
            self.manual = gui.add_number("Manual value", initial_value=0.0)
            man = gui.add_button("Save manual value")
            man.on_click(lambda _: self.act("Manual"))
            # A reading read with the wrong type: move it (and its gauge) to another one.
            self.move_to = gui.add_dropdown("Move to type", options=self._type_options()[1:] or ("-",))
            move = gui.add_button("Move reading to this type")
            move.on_click(lambda _: self.act("Retype"))
        with self._folder("History", expand=False):
            self.hist_of = gui.add_dropdown(
                "Of", options=self._history_options(), initial_value="all readings"
            )
            self.hist_of.on_update(lambda _: self.draw_history())
            self.hist_img = gui.add_image(np.full((10, 10, 3), 255, np.uint8), label="trend")
            wide = gui.add_button("Show the trend full width")
            wide.on_click(lambda _: self.show_trend())
            dl = gui.add_button_group("Download", options=("CSV", "JSON"))
            dl.on_click(lambda e: self.download(e.target.value))
        self.set_visible(False)

    def _folder(self, label: str, expand: bool = True):
        f = self.s.client.gui.add_folder(label, expand_by_default=expand)
        self.folders.append(f)
        return f

    def set_visible(self, on: bool) -> None:
        for f in self.folders:
            f.visible = on

    def _type_options(self) -> tuple[str, ...]:
        return ("all", *[f"{i}: {s.name}" for i, s in self.ws.gauge_types().items()])

    def _history_options(self) -> tuple[str, ...]:
        types = [f"type {i}: {s.name}" for i, s in self.ws.gauge_types().items()]
        points = [f"point {p.id}: {p.name}" for p in self.ws.inspection_points()]
        return ("all readings", *types, *points)

    # -- queue --------------------------------------------------------------------------------------
    def refresh(self, keep: int | None = None) -> None:
        """Reload the queue with the filters; select ``keep`` (a reading id) if still there."""
        with self.s.lock:
            if self.s._redrawing:
                return
            tv = self.type.value
            self.items = reading_items(
                self.ws,
                flagged_only=True,
                flag=None if self.flag.value == "all" else self.flag.value,
                gauge_type_id=None if tv == "all" else int(tv.split(":")[0]),
                include_reviewed=bool(self.show_done.value),
                sort=self.sort.value,
            )
            n_all = len(reading_items(self.ws, flagged_only=True, include_reviewed=False))
            self.summary.content = f"**{n_all}** flagged readings to review; **{len(self.items)}** shown."
            ids = [it.reading_id for it in self.items]
            idx = ids.index(keep) if keep in ids else 0
            self._open(idx if self.items else None)

    def _label(self, it) -> str:
        done = f" [{it.decision.action}]" if it.decision else ""
        return f"#{it.reading_id} {it.original_file[:32]} — {', '.join(it.flags)}{done}"

    def _open(self, idx: int | None) -> None:
        self.s._redrawing = True
        try:
            if idx is None:
                self.pick.options = ("none",)
                self.pick.value = "none"
            else:
                opts = tuple(self._label(it) for it in self.items)
                self.pick.options = opts
                self.pick.value = opts[idx]
        finally:
            self.s._redrawing = False
        if idx is None:
            self.current, self.kp, self.image = None, None, None
            self.clear_scene()
            self.panels_md.content = "Nothing to review with these filters."
            return
        self.current = self.items[idx]
        self.image = self.ws.load(self.current.image_id)
        kp = self.current.keypoints
        self.kp = None if kp is None else kp.copy()
        self.draw(frame=True)

    def _picked(self) -> None:
        with self.s.lock:
            if self.s._redrawing or not self.items:
                return
            opts = list(self.pick.options)
            if self.pick.value in opts:
                self._open(opts.index(self.pick.value))

    def step(self, d: int) -> None:
        with self.s.lock:
            if not self.items or self.current is None:
                return
            ids = [it.reading_id for it in self.items]
            self._open((ids.index(self.current.reading_id) + d) % len(ids))

    # -- actions --------------------------------------------------------------------------------------
    def _spec(self) -> GaugeSpec:
        return spec_for_type(self.ws.gauge_types(), self.current.gauge_type_id)

    def _corrected(self) -> bool:
        orig = self.current.keypoints
        return self.kp is not None and (orig is None or not np.allclose(orig, self.kp))

    def act(self, what: str) -> None:
        with self.s.lock:
            if self.current is None:
                return
            rid = self.current.reading_id
            author = self.s.app.author
            try:
                if what == "Reset keypoints":
                    kp = self.current.keypoints
                    self.kp = None if kp is None else kp.copy()
                    self.draw()
                    return
                if what == "Accept":
                    if self._corrected():
                        d = decide(self.ws, rid, "correct", keypoints=self.kp, author=author)
                    else:
                        d = decide(self.ws, rid, "accept", author=author)
                elif what == "Reject":
                    d = decide(self.ws, rid, "reject", author=author)
                elif what == "Retype":
                    if self.move_to.value == "-":
                        raise ReviewError("move: no gauge type is registered")
                    tid = int(self.move_to.value.split(":")[0])
                    d = decide(self.ws, rid, "retype", gauge_type_id=tid, keypoints=self.kp, author=author)
                else:
                    d = decide(self.ws, rid, "manual", value=float(self.manual.value), author=author)
            except ReviewError as e:
                self.s.client.add_notification("Not saved", str(e), auto_close_seconds=5.0)
                return
            shown = "" if d.value is None else f" = {d.value:.4g}"
            self.s.client.add_notification(
                "Saved", f"reading #{rid}: {d.action}{shown}", auto_close_seconds=3.0
            )
            # Move on to the next reading still to review.
            ids = [it.reading_id for it in self.items]
            nxt = ids[ids.index(rid) + 1] if rid in ids and ids.index(rid) + 1 < len(ids) else None
            self.refresh(keep=nxt if not self.show_done.value else rid)

    def click(self, px: tuple[float, float]) -> None:
        with self.s.lock:
            if self.kp is None and self.current is not None:
                self.kp = np.zeros((5, 3))
            if self.kp is None:
                return
            k = KEYPOINT_NAMES.index(self.click_moves.value)
            self.kp[k] = (px[0], px[1], 2.0)
            self.draw()

    def drag(self, k: int, event) -> None:

        if event.phase not in ("update", "end") or self.kp is None:
            return
        p = event.end_position
        w, h = self.s.image_wh
        u, v = pixel_from_world(p[0], p[1], self.s.image_wh)
        if not (0 <= u <= w and 0 <= v <= h):
            return
        if event.phase == "update":
            if k < len(self.handles) and self.handles[k] is not None:
                self.handles[k].position = world_from_pixel(u, v, self.s.image_wh, z=-0.002)
            return
        with self.s.lock:
            self.kp[k] = (u, v, max(self.kp[k, 2], 1.0))
            self.draw()

    # -- drawing ----------------------------------------------------------------------------------------
    def clear_scene(self) -> None:
        for h in [*self.handles, *self.nodes.values()]:
            if h is not None:
                h.remove()
        self.handles = []
        self.nodes = {}

    def _set(self, name: str, handle) -> None:
        # A node added under an existing name replaces it; only a node that is gone
        # for good (no skeleton to draw) is removed.
        old = self.nodes.get(name)
        if handle is None and old is not None:
            old.remove()
        self.nodes[name] = handle

    @staticmethod
    def _stored(it) -> str:
        """The model's stored reading of ``it`` in words."""
        if it.status == "ok" and it.value is not None:
            return f"{it.value:.4g} {it.unit} ({it.method})"
        return f"unavailable: {it.reason}"

    def _show_photo(self, it, img: np.ndarray) -> None:
        """The raw photo with the model's reading on it, at the origin where clicks map
        to pixels; uploaded when a reading is opened, not on every edit."""

        h, w = img.shape[:2]
        scale = min(1.0, MAX_DISPLAY_SIDE / max(w, h))
        disp = (
            img if scale == 1.0 else cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        )
        disp = _banner(disp, f"model: {self._stored(it)}", ok=it.status == "ok")
        raw = self.s.client.scene.add_image(
            "/review/raw",
            disp[:, :, ::-1],
            render_width=RENDER_WIDTH,
            render_height=RENDER_WIDTH * h / w,
            format="jpeg",
        )
        raw.on_click(self.s._on_click)
        raw.on_drag("left")(self.s.view.on_pan)
        self._set("raw", raw)

    def draw(self, *, frame: bool = False) -> None:
        """Redraw the panels and skeleton for the current points; ``frame``: a reading
        was just opened, so also upload its photo and frame the view."""

        it, img = self.current, self.image
        if it is None or img is None:
            return
        h, w = img.shape[:2]
        self.s.image_wh = (w, h)
        spec = self._spec()
        if self.kp is not None and np.all(self.kp[:, 2] > 0):
            r_kp = reread(self.ws, it, self.kp, image=img)
            r_raw = reread(self.ws, it, self.kp, image=img, method="raw")
            sk = Skeleton.from_xy(self.kp[:, :2], visibility=self.kp[:, 2])
            r_ar = read_with_marker(img, sk, spec, keypoint_reading=r_kp)
        else:
            r_kp = r_ar = r_raw = None
        if frame:
            self._show_photo(it, img)
        self._draw_panels(img, r_kp, r_ar, spec.unit)
        self._draw_points((w, h))
        self.panels_md.content = self._panel_text(it, spec, r_kp, r_raw, r_ar)
        if frame:
            self.frame()
        self.s.redraws += 1

    def _draw_panels(self, img: np.ndarray, r_kp, r_ar, unit: str) -> None:
        """The keypoint- and ArUco-rectified panels, each as tall as the photo, stacked
        to its right (the three fill the view's height rather than a strip across it)."""
        h, w = img.shape[:2]
        side = RENDER_WIDTH * h / w
        x = RENDER_WIDTH / 2 + PANEL_GAP + side / 2
        kp_img = (
            rectified_panel(img, r_kp, "keypoints", unit)
            if r_kp is not None
            else _message_panel("keypoints\nplace all five points")
        )
        if r_ar is None:
            ar_img = _message_panel("ArUco\nplace all five points")
        elif r_ar.marker is None:
            ar_img = _message_panel("ArUco\nno marker in this photo")
        else:
            ar_img = rectified_panel(img, r_ar.reading, f"ArUco #{r_ar.marker.id}", unit)
        for name, pimg, py in (
            ("kp", kp_img, -(side + PANEL_GAP) / 2),
            ("aruco", ar_img, (side + PANEL_GAP) / 2),
        ):
            hnd = self.s.client.scene.add_image(
                f"/review/{name}",
                pimg[:, :, ::-1].copy(),
                render_width=side,
                render_height=side,
                format="jpeg",
                position=(x, py, 0.0),
            )
            hnd.on_drag("left")(self.s.view.on_pan)
            self._set(name, hnd)

    def _draw_points(self, wh: tuple[int, int]) -> None:
        """The correction's draggable keypoints and skeleton over the photo."""
        scene = self.s.client.scene
        for hnd in self.handles:
            if hnd is not None:
                hnd.remove()
        self.handles = []
        segs, cols = [], []
        if self.kp is not None:
            for k in range(5):
                xk, yk, v = self.kp[k]
                if v <= 0:
                    self.handles.append(None)
                    continue
                hnd = scene.add_icosphere(
                    f"/review/kp{k}",
                    radius=0.008 * RENDER_WIDTH,
                    color=KP_COLOURS[k],
                    position=world_from_pixel(xk, yk, wh, z=-0.002),
                )
                hnd.on_drag("left")(lambda e, k=k: self.drag(k, e))
                self.handles.append(hnd)
                if k != 3 and self.kp[3, 2] > 0:
                    segs.append(
                        [world_from_pixel(*self.kp[3, :2], wh, -0.001), world_from_pixel(xk, yk, wh, -0.001)]
                    )
                    cols.append([KP_COLOURS[k]] * 2)
        self._set(
            "skeleton",
            scene.add_line_segments(
                "/review/skeleton",
                np.array(segs),
                np.array(cols, np.uint8),
                thickness=3.0,
                thickness_units="screen",
            )
            if segs
            else None,
        )

    def _panel_text(self, it, spec, r_kp, r_raw, r_ar) -> str:
        """The three panels' readings side by side, and the stored reading and decision."""
        kp_line = "place all five points" if r_kp is None else md_text(reading_line(r_kp, spec.unit))
        raw_line = "place all five points" if r_raw is None else md_text(reading_line(r_raw, spec.unit))
        fs = spec.max_value - spec.min_value

        def vs_kp(r) -> str:
            """The difference from the keypoint-rectified reading, in % of full scale."""
            if r is None or r_kp is None or not (r.ok and r_kp.ok):
                return "–"
            return f"{(r.value - r_kp.value) / fs * 100:+.2f} % FS"

        if r_ar is None:
            ar_line = "—"
        elif r_ar.marker is None:
            ar_line = "no marker"
        else:
            ar_line = md_text(reading_line(r_ar.reading, spec.unit))
            if r_ar.normalized_difference is not None:
                ar_line += f", differs by {r_ar.normalized_difference:.3f} normalized"
        edited = " (corrected, not saved yet)" if self._corrected() else ""
        decision = (
            ""
            if it.decision is None
            else f"\n\nDecided: **{it.decision.action}** by {md_text(it.decision.author or '?')} "
            f"at {it.decision.created_at}"
        )
        return (
            f"**Reading #{it.reading_id}** — {md_text(it.original_file)}, {md_text(spec.name)}; "
            f"flags: {', '.join(it.flags) or 'none'}\n\n"
            f"| panel | method | reading | vs keypoint-rectified |\n|---|---|---|---|\n"
            f"| raw | raw: angles in the image{edited} | {raw_line} | {vs_kp(r_raw)} |\n"
            f"| keypoint-rectified | {r_kp.method.value if r_kp is not None and r_kp.method else '–'}"
            f"{edited} | {kp_line} | – |\n"
            f"| ArUco-rectified | marker homography | {ar_line} | "
            f"{vs_kp(None if r_ar is None else r_ar.reading)} |\n\n"
            f"Stored reading (the model's): {md_text(self._stored(it))}" + decision
        )

    def frame(self) -> None:
        """Frame the photo and the two panels stacked beside it."""
        if self.image is None:
            return
        x0, y0, x1, y1 = self._extent()
        self.s.view.face_on(np.array([x0, y0, x1, y1]), fill=1.03)

    def _extent(self) -> tuple[float, float, float, float]:
        """The photo and its panels, in the photo's pixel coordinates (beyond the photo
        where the panels are)."""

        h, w = self.image.shape[:2]
        rh = RENDER_WIDTH * h / w
        ppw = w / RENDER_WIDTH  # pixels per world unit
        width = RENDER_WIDTH + PANEL_GAP + rh
        half_height = rh + PANEL_GAP / 2
        return 0.0, h / 2 - half_height * ppw, width * ppw, h / 2 + half_height * ppw

    # -- history ------------------------------------------------------------------------------------------
    def _history_rows(self) -> tuple[list[dict], str, tuple[float, float] | None]:
        v = self.hist_of.value
        if v.startswith("type "):
            tid = int(v.split()[1].rstrip(":"))
            spec = self.ws.gauge_types().get(tid)
            rng = None if spec is None else (spec.min_value, spec.max_value)
            return history(self.ws, gauge_type_id=tid), v.split(": ", 1)[1], rng
        if v.startswith("point "):
            pid = int(v.split()[1].rstrip(":"))
            return history(self.ws, point_id=pid), v.split(": ", 1)[1], None
        return history(self.ws), "all readings", None

    def draw_history(self) -> None:
        rows, title, rng = self._history_rows()
        self.hist_img.image = trend_plot(rows, title=title, value_range=rng)[:, :, ::-1]

    def show_trend(self) -> None:
        """The trend plot as wide as the three panels, under them in the view, framed."""

        with self.s.lock:
            rows, title, rng = self._history_rows()
            if self.image is None:
                return
            h, w = self.image.shape[:2]
            ppw = w / RENDER_WIDTH
            x0, _, x1, y1 = self._extent()
            total = (x1 - x0) / ppw
            plot = trend_plot(rows, title=title, value_range=rng, wh=(1800, 520))
            height = total * plot.shape[0] / plot.shape[1]
            top = (y1 - h / 2) / ppw + PANEL_GAP  # world y of the plot's top edge: below the panels
            hnd = self.s.client.scene.add_image(
                "/review/trend",
                plot[:, :, ::-1].copy(),
                render_width=total,
                render_height=height,
                format="png",
                position=(total / 2 - RENDER_WIDTH / 2, top + height / 2, 0.0),
            )
            hnd.on_drag("left")(self.s.view.on_pan)
            self._set("trend", hnd)
            y_top = h / 2 + top * ppw
            self.s.view.face_on(np.array([x0, y_top, x1, y_top + height * ppw]), fill=1.02)

    def download(self, fmt: str) -> None:
        rows, title, _ = self._history_rows()
        safe = "".join(c if c.isalnum() else "-" for c in title).strip("-") or "readings"
        if fmt == "CSV":
            self.s.client.send_file_download(f"{safe}.csv", to_csv(rows).encode())
        else:
            self.s.client.send_file_download(f"{safe}.json", to_json(rows).encode())

    def show(self) -> None:
        self.set_visible(True)
        self.type.options = self._type_options()
        self.hist_of.options = self._history_options()
        keep = None if self.current is None else self.current.reading_id
        self.refresh(keep=keep)
        self.draw_history()
        if self.current is not None:
            self.frame()

    def hide(self) -> None:
        self.set_visible(False)
        self.clear_scene()
