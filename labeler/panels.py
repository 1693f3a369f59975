"""Two panels of the labeling app, each owning its widgets and its work: the gauge
types (register a type's scale and layout, click its ticks, render onboarding
clones) and the training-set export.  Built by :class:`labeler.app.ClientSession`
inside its folds; long work runs in a worker thread with a progress bar.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from datasets.clone import FaceError, make_clone_set
from datasets.export import export_workspace
from datasets.store import Workspace
from pipeline.errors import GaugeError
from pipeline.layout import HOUSING_MARGIN
from pipeline.schema import Tick

from .markup import md_text
from .model import export_folder, world_from_pixel
from .registry import (
    RegistryError,
    estimate_type_layout,
    estimated_layout_to_register,
    format_ticks,
    layout_text,
    parse_ticks,
    proposal_keypoints,
    proposal_text,
    save_type,
    spec_from_form,
    tick_position,
)

if TYPE_CHECKING:
    from .app import ClientSession


def run_in_background(root: Path, work, bar, info, done, *, failed: str) -> None:
    """Run ``work(ws)`` in a worker thread with its own connection to the workspace at
    ``root`` (SQLite objects stay in the thread that made them); its returned text,
    or the error, goes to ``info``; ``bar`` ends at 100 %; ``done()`` at the end."""

    def run() -> None:
        try:
            with Workspace(root, create=False) as ws:
                info.content = work(ws)
            bar.value = 100.0
        except Exception as e:  # shown to the person; the app keeps running
            info.content = f"**{failed}:** {md_text(e)}"
        finally:
            done()

    threading.Thread(target=run, daemon=True).start()


class TypePanel:
    """The "Gauge types" fold: the form of one type, ticks clicked on the photo, the
    layout estimated from labelled skeletons, and clones for onboarding."""

    def __init__(self, session: ClientSession, gui) -> None:
        self.session = session
        self.busy = False
        self.tick_armed = False
        self._estimate = None
        self._from_numerals = None
        """The layout *Suggest from photo* proposed, registered while the sweep is left as filled."""
        self._numeral_nodes: list = []
        self.reg_pick = gui.add_dropdown(
            "Type to edit", options=("(new)", *session._type_options()[1:]), initial_value="(new)"
        )
        self.reg_pick.on_update(lambda _: self.fill_form())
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
        gui.add_button("Click a tick on the image").on_click(lambda _: self.arm_tick())
        gui.add_button("Estimate layout from labelled skeletons").on_click(lambda _: self.estimate_layout())
        gui.add_button("Suggest from photo").on_click(lambda _: self.suggest())
        gui.add_button("Save type").on_click(lambda _: self.save())
        self.reg_info = gui.add_markdown("")
        self.clone_n = gui.add_number("Clones to render", initial_value=300, min=10, max=20000, step=10)
        gui.add_button("Make training data from this type").on_click(lambda _: self.make_clones())
        self.clone_bar = gui.add_progress_bar(0.0, visible=False)
        self.clone_info = gui.add_markdown("")
        self.clone_preview = gui.add_image(np.full((8, 8, 3), 255, np.uint8), label="clones", visible=False)

    def _done(self) -> None:
        self.busy = False

    def arm_tick(self) -> None:
        g = self.session.state.active_gauge if self.session.state is not None else None
        if g is None or not g.labelled()[:4].all():
            self.reg_info.content = (
                "Label start, mid, end and center of a gauge first: ticks are placed on its scale."
            )
            return
        self.tick_armed = True
        self.reg_info.content = "Click the tick mark on the image."

    def place_tick(self, px: tuple[float, float]) -> None:

        self.tick_armed = False
        g = self.session.state.active_gauge
        specs = self.session.app.ws.gauge_types()
        tid = self.type_id()
        spec = specs.get(tid) if tid is not None else None
        try:
            if g is None or spec is None:
                raise RegistryError("ticks: pick the gauge type in 'Edit' and a labelled gauge first")
            pos = tick_position(g.keypoints, spec, px, self.session.image)
            current = list(parse_ticks(self.reg_ticks.value) or ())
        except RegistryError as e:
            self.reg_info.content = f"**{md_text(e)}**"
            return

        current = sorted(
            [*current, Tick(position=round(pos, 4), value=float(self.reg_tick_value.value))],
            key=lambda t: t.position,
        )
        self.reg_ticks.value = format_ticks(tuple(current))
        self.reg_info.content = (
            f"tick at position {pos:.4f} = {self.reg_tick_value.value:g}; Save type to keep it"
        )

    def type_id(self) -> int | None:
        v = self.reg_pick.value
        return None if v == "(new)" else int(v.split(":")[0])

    def fill_form(self) -> None:
        tid = self.type_id()
        self._estimate = self._from_numerals = None
        self.reg_use_est.value = False
        if tid is None:  # "(new)": an empty form, not the last type's values
            self.reg_name.value, self.reg_unit.value = "", ""
            self.reg_min.value, self.reg_max.value = 0.0, 10.0
            self.reg_dir.value, self.reg_sweep.value, self.reg_ticks.value = "clockwise", 270.0, ""
            self.reg_info.content = "new type: fill in the form and save"
            return
        spec = self.session.app.ws.gauge_types()[tid]
        self.reg_name.value, self.reg_unit.value = spec.name, spec.unit
        self.reg_min.value, self.reg_max.value = spec.min_value, spec.max_value
        self.reg_dir.value = spec.direction.value
        self.reg_sweep.value = round(spec.layout.sweep_deg, 2) if spec.layout else 0.0

        self.reg_ticks.value = format_ticks(spec.ticks)
        self.reg_info.content = f"layout: {md_text(spec.layout)}" if spec.layout else "no layout registered"

    def suggest(self) -> None:
        """Fill the form from the numerals on the current photo (the active gauge, else
        the models' best gauge), in a worker thread; the numerals read are drawn on the
        photo, those the proposed scale uses in their own colour."""
        sess = self.session
        if sess.image is None or self.busy:
            return
        self.busy = True
        self.reg_info.content = "reading the dial's numerals …"
        g = sess.state.active_gauge if sess.state is not None else None

        def run() -> None:
            try:
                found = proposal_keypoints(
                    None if g is None else g.keypoints, sess.image, sess.app.model(), sess.app.crop_model()
                )
                if found is None:
                    self.reg_info.content = "**No gauge:** label its start, mid, end and center first."
                    return
                proposal = sess.app.dial_ocr().propose(sess.image, *found)
                self._show(proposal)
            except GaugeError as e:  # rapidocr missing, a model file that does not load
                self.reg_info.content = f"**Cannot read numerals:** {md_text(e)}"
            finally:
                self._done()

        threading.Thread(target=run, daemon=True).start()

    def _show(self, p) -> None:
        self.clear_numerals()
        sess = self.session
        for i, n in enumerate(p.numerals):
            self._numeral_nodes.append(
                sess.client.scene.add_label(
                    f"/numerals/{i}",
                    n.text if n.used else f"{n.text} (not used)",
                    position=world_from_pixel(*n.xy, sess.image_wh, z=-0.004),
                    font_screen_scale=1.0 if n.used else 0.7,
                )
            )
        if p.ok:
            self.reg_min.value, self.reg_max.value = float(p.min_value), float(p.max_value)
            if p.unit:
                self.reg_unit.value = p.unit
            self.reg_dir.value = p.direction.value
            self.reg_sweep.value = round(p.layout.sweep_deg, 2)
            self.reg_use_est.value = False
            self._from_numerals = p.layout
        self.reg_info.content = proposal_text(p)

    def clear_numerals(self) -> None:
        """Remove the numerals a suggestion drew on the photo."""
        for node in self._numeral_nodes:
            node.remove()
        self._numeral_nodes = []

    def estimate_layout(self) -> None:

        tid = self.type_id()
        if tid is None:
            self.reg_info.content = "Save the type first, then label a few gauges of it."
            return
        try:
            self._estimate = estimate_type_layout(self.session.app.ws, tid)
        except RegistryError as e:
            self.reg_info.content = f"**{md_text(e)}**"
            return
        self.reg_info.content = layout_text(self._estimate)

    def save(self) -> None:

        try:
            layout = estimated_layout_to_register(self._estimate) if self.reg_use_est.value else None
            numerals = self._from_numerals
            as_filled = numerals is not None and float(self.reg_sweep.value) == round(numerals.sweep_deg, 2)
            if layout is None and as_filled:
                layout = numerals  # as proposed (the sweep left as filled), and it says so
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
            tid = save_type(self.session.app.ws, spec, self.type_id())
        except RegistryError as e:
            self.session.client.add_notification("Not saved", str(e), auto_close_seconds=6.0)
            self.reg_info.content = f"**{md_text(e)}**"
            return
        options = ("(new)", *self.session._type_options()[1:])
        self.reg_pick.options = options
        self.reg_pick.value = next(o for o in options if o.startswith(f"{tid}:"))
        self.session._refresh_filter_options()
        self.reg_info.content = f"saved: {md_text(spec.name)}"
        with self.session.lock:
            self.session._redraw()

    def make_clones(self) -> None:
        """Clone scenes of the type picked in 'Edit' from its labelled photos, in a worker
        thread with a progress bar; a preview of source photo, clean face and clones."""

        tid = self.type_id()
        if tid is None:
            self.clone_info.content = "Pick the gauge type in 'Edit' first (and label a photo of it)."
            return
        if self.busy:
            return
        name = self.session.app.ws.gauge_types()[tid].name
        safe = "".join(c if c.isalnum() or c in "-_" else "-" for c in name).strip("-") or str(tid)
        out = export_folder(self.session.app.ws.root, f"clones-{safe}")
        n = int(self.clone_n.value)
        self.busy = True
        self.clone_bar.value, self.clone_bar.visible = 0.0, True
        self.clone_info.content = f"rendering {n} clones of **{md_text(name)}** …"

        def progress(done: int, total: int, _t0: float, what: str) -> None:
            self.clone_bar.value = 100.0 * done / max(total, 1)
            self.clone_info.content = f"{md_text(what)}: {done} / {total}"

        def work(ws: Workspace) -> str:
            try:
                rep = make_clone_set(ws, out, type_ids=[tid], n=n, progress=progress)
            except FaceError as e:
                return f"**No training data:** {md_text(e)}"
            grid = cv2.imread(str(out / "preview.jpg"))
            if grid is not None:
                self.clone_preview.image = grid[:, :, ::-1]
                self.clone_preview.visible = True
            failed = "".join(f"\n\nno face from image {i}: {md_text(why)}" for i, _, why in rep.failed)
            return (
                f"wrote {md_text(out)} ({', '.join(f'{k} {v}' for k, v in rep.counts.items())}); fine-tune "
                f"with gauge train {md_text(out / 'data.yaml')} \\-\\-weights "
                "static/models/gauge\\-pose.pt" + failed
            )

        run_in_background(
            self.session.app.ws.root, work, self.clone_bar, self.clone_info, self._done, failed="Failed"
        )


class ExportPanel:
    """The "Export training set" fold: YOLO-pose or COCO, augmented copies, split, box margin."""

    def __init__(self, session: ClientSession, gui) -> None:
        self.session = session
        self.busy = False
        self.ex_name = gui.add_text("Folder name (in exports/)", initial_value="dataset")
        self.ex_format = gui.add_dropdown("Format", options=("yolo-pose", "coco"), initial_value="yolo-pose")
        self.ex_augment = gui.add_number(
            "Augmented copies per image", initial_value=0, min=0, max=100, step=1
        )
        self.ex_split = gui.add_text("Split train,val,test", initial_value="0.7,0.15,0.15")
        self.ex_margin = gui.add_number(
            "Housing margin of the boxes", initial_value=HOUSING_MARGIN, min=0.0, max=2.0, step=0.05
        )
        gui.add_button("Export").on_click(lambda _: self.export())
        self.ex_bar = gui.add_progress_bar(0.0, visible=False)
        self.ex_info = gui.add_markdown("")

    def _done(self) -> None:
        self.busy = False

    def export(self) -> None:
        """Export the workspace's labels (with augmentation) in a worker thread, with a
        progress bar; the folder is created under the workspace's ``exports/``."""

        if self.busy:
            return
        try:
            out = export_folder(self.session.app.ws.root, self.ex_name.value)
            fractions = tuple(float(v) for v in self.ex_split.value.split(","))
            if len(fractions) != 3:
                raise ValueError
        except ValueError as e:
            msg = str(e) or f"split must be three fractions like 0.7,0.15,0.15, got {self.ex_split.value!r}"
            self.ex_info.content = f"**Not exported:** {md_text(msg)}"
            return
        self.busy = True
        self.ex_bar.value, self.ex_bar.visible = 0.0, True
        self.ex_info.content = f"exporting to {md_text(out)} …"
        fmt, n_aug, margin = self.ex_format.value, int(self.ex_augment.value), float(self.ex_margin.value)

        def progress(done: int, total: int, elapsed: str) -> None:
            self.ex_bar.value = 100.0 * done / max(total, 1)
            self.ex_info.content = f"exporting to {md_text(out)}: {done} / {total} images ({elapsed})"

        def work(ws: Workspace) -> str:
            counts = export_workspace(
                ws, out, fmt=fmt, augment_n=n_aug, split=fractions, progress=progress, box_margin=margin
            )
            return f"exported to {md_text(out)}: " + ", ".join(f"{k} {v}" for k, v in counts.items())

        run_in_background(
            self.session.app.ws.root, work, self.ex_bar, self.ex_info, self._done, failed="Export failed"
        )
