"""What Label mode draws over the photo: the keypoint markers (draggable), the
skeleton lines, the gauge's box and the "next click" label.  The panel's own
widgets are the session's (:mod:`labeler.app`); the texts come from the GUI-free
model (:func:`labeler.model.next_click_text`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from pipeline.layout import derive_box
from pipeline.schema import KEYPOINT_NAMES

from . import state as st
from .model import KP_COLOURS, RENDER_WIDTH, world_from_pixel

if TYPE_CHECKING:
    from .app import ClientSession

MARKER_RADIUS = 0.005
"""Keypoint marker radius as a share of the photo's width, at marker size 1 (was 0.008,
which hid thin needles and numerals)."""
LINE_THICKNESS = 1.5
"""Skeleton line thickness, screen pixels."""
INACTIVE = (160, 160, 160)
"""Colour of the markers and lines of the gauges not being edited."""


class LabelScene:
    """The scene nodes of one tab's labels (``sess.marks``)."""

    def __init__(self, sess: ClientSession) -> None:
        self.s = sess
        self.point_handles: list = []
        """One per gauge and keypoint (None where not labelled), gauge-major."""
        self.skeleton_handle = None
        self.box_handle = None
        self.next_handle = None
        self.next_text = ""
        """What the next click does, as the label on the photo says it."""

    def clear(self) -> None:
        for hnd in [*self.point_handles, self.skeleton_handle, self.box_handle, self.next_handle]:
            if hnd is not None:
                hnd.remove()
        self.point_handles = []
        self.skeleton_handle = self.box_handle = self.next_handle = None

    def move_marker(self, gauge: int, k: int, u: float, v: float) -> None:
        """Show keypoint ``k`` of ``gauge`` at pixel (u, v) while it is dragged."""
        handle = self.point_handles[gauge * st.N_KPT + k]
        if handle is not None:
            handle.position = world_from_pixel(u, v, self.s.image_wh, z=-0.002)

    def draw(self, s: st.ImageState, next_text: str) -> None:
        """Everything over the photo for state ``s``, ``next_text`` at its corner."""
        self.clear()
        segs, cols = [], []
        for gi, g in enumerate(s.gauges):
            self._draw_points(s, gi)
            c = g.keypoints[3]
            for k in (0, 1, 2, 4):
                if c[2] > 0 and g.keypoints[k, 2] > 0:
                    segs.append(
                        [
                            world_from_pixel(*c[:2], self.s.image_wh, -0.001),
                            world_from_pixel(*g.keypoints[k, :2], self.s.image_wh, -0.001),
                        ]
                    )
                    cols.append([KP_COLOURS[k] if gi == s.active else INACTIVE] * 2)
        self._draw_box(s.active_gauge)
        scene = self.s.client.scene
        if segs and self.s.show_lines.value:
            self.skeleton_handle = scene.add_line_segments(
                "/skeleton",
                np.array(segs),
                np.array(cols, np.uint8),
                thickness=LINE_THICKNESS,
                thickness_units="screen",
            )
        # At the photo's top-right corner (viser's notices take the top-left of the view).
        self.next_text = next_text
        self.next_handle = scene.add_label(
            "/next_click",
            next_text,
            position=world_from_pixel(self.s.image_wh[0] - 8.0, 8.0, self.s.image_wh, z=-0.003),
            anchor="top-right",
        )

    def _draw_points(self, s: st.ImageState, gi: int) -> None:
        """Gauge ``gi``'s markers: its keypoint colours when active (paler and "?" for
        an unconfirmed model proposal, larger for the point the next click moves)."""
        scene, sess = self.s.client.scene, self.s
        g, active = s.gauges[gi], gi == s.active
        radius = MARKER_RADIUS * RENDER_WIDTH * float(sess.marker_size.value)
        for k in range(st.N_KPT):
            x, y, v = g.keypoints[k]
            if v <= 0:
                self.point_handles.append(None)
                continue
            colour = KP_COLOURS[k] if active else INACTIVE
            unconfirmed = k in g.unverified
            if unconfirmed:
                colour = tuple(int(c + (255 - c) * 0.55) for c in colour)
            armed = active and s.armed and k == s.cursor
            size = (1.0 if v == 2 else 0.7) * (1.8 if armed else 1.0)
            hnd = scene.add_icosphere(
                f"/gauges/{gi}/kp{k}",
                radius=radius * size,
                color=colour,
                position=world_from_pixel(x, y, sess.image_wh, z=-0.002),
            )
            hnd.on_drag("left")(lambda e, gi=gi, k=k: sess._on_drag(gi, k, e))
            hnd.on_click(lambda e, gi=gi, k=k: sess._do(lambda s2: st.select(s2, gi, k)))
            if active:
                text = KEYPOINT_NAMES[k] + ("" if v == 2 else " (occl.)") + (" ?" if unconfirmed else "")
                if armed:
                    text += " → click its new place"
                scene.add_label(f"/gauges/{gi}/kp{k}/label", text)
            self.point_handles.append(hnd)

    def _draw_box(self, g: st.GaugeDraft | None) -> None:
        """The box the export writes: drawn by hand (solid white), or derived (grey)."""
        if g is None or not (g.box is not None or g.labelled()[:4].all()):
            return
        wh = self.s.image_wh
        x0, y0, x1, y1 = g.box if g.box is not None else derive_box(g.keypoints, wh)
        corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        segs = [
            [world_from_pixel(*corners[i], wh, -0.001), world_from_pixel(*corners[(i + 1) % 4], wh, -0.001)]
            for i in range(4)
        ]
        colour = (255, 255, 255) if g.box is not None else (150, 150, 150)
        self.box_handle = self.s.client.scene.add_line_segments(
            "/gauge_box",
            np.array(segs),
            np.array([[colour, colour]] * 4, np.uint8),
            thickness=1.0,
            thickness_units="screen",
        )
