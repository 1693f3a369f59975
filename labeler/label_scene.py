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
    """The scene nodes of one tab's labels (``sess.marks``).

    A redraw updates the nodes already in the browser (a marker's position, colour
    or size, a label's text, the lines' points) and adds or removes only what
    changed: re-creating every node on each click cost the browser most of the
    click-to-marker time (``gauge bench click``)."""

    def __init__(self, sess: ClientSession) -> None:
        self.s = sess
        self.point_handles: list = []
        """One per gauge and keypoint (None where not labelled), gauge-major."""
        self.skeleton_handle = None
        self.box_handle = None
        self.next_handle = None
        self.next_text = ""
        """What the next click does, as the label on the photo says it."""
        self._nodes: dict[str, tuple[str, object, dict]] = {}
        """Scene name -> (kind, handle, the properties it was last given)."""
        self._wanted: set[str] = set()

    def clear(self) -> None:
        for name in sorted(self._nodes, key=len):
            if name in self._nodes:
                self._remove(name)
        self.point_handles = []
        self.skeleton_handle = self.box_handle = self.next_handle = None

    def _remove(self, name: str) -> None:
        """Remove node ``name`` and forget its children (the browser drops them with it)."""
        _, handle, _ = self._nodes.pop(name)
        handle.remove()
        for child in [n for n in self._nodes if n.startswith(name + "/")]:
            del self._nodes[child]

    def _put(self, kind: str, name: str, on_new=None, **props):
        """The node ``name`` of ``kind`` (a ``scene.add_<kind>``) with ``props``: the one
        in the browser with only its changed properties sent, else a new one (then
        ``on_new(handle)`` binds its callbacks)."""
        self._wanted.add(name)
        old = self._nodes.get(name)
        if old is not None and old[0] == kind:
            _, handle, given = old
            for key, value in props.items():
                if not _same(given.get(key), value):
                    setattr(handle, key, value)
            self._nodes[name] = (kind, handle, props)
            return handle
        if old is not None:
            self._remove(name)
        handle = getattr(self.s.client.scene, f"add_{kind}")(name, **props)
        if on_new is not None:
            on_new(handle)
        self._nodes[name] = (kind, handle, props)
        return handle

    def move_marker(self, gauge: int, k: int, u: float, v: float) -> None:
        """Show keypoint ``k`` of ``gauge`` at pixel (u, v) while it is dragged."""
        handle = self.point_handles[gauge * st.N_KPT + k]
        if handle is not None:
            handle.position = world_from_pixel(u, v, self.s.image_wh, z=-0.002)
            kind, _, given = self._nodes[handle.name]
            self._nodes[handle.name] = (kind, handle, {**given, "position": handle.position})

    def draw(self, s: st.ImageState, next_text: str) -> None:
        """Everything over the photo for state ``s``, ``next_text`` at its corner."""
        self._wanted = set()
        self.point_handles = []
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
        self.box_handle = self._draw_box(s.active_gauge)
        self.skeleton_handle = None
        if segs and self.s.show_lines.value:
            self.skeleton_handle = self._put(
                "line_segments",
                "/skeleton",
                points=np.array(segs, np.float32),
                colors=np.array(cols, np.uint8),
                thickness=LINE_THICKNESS,
                thickness_units="screen",
            )
        # At the photo's top-right corner (viser's notices take the top-left of the view).
        self.next_text = next_text
        self.next_handle = self._put(
            "label",
            "/next_click",
            text=next_text,
            position=world_from_pixel(self.s.image_wh[0] - 8.0, 8.0, self.s.image_wh, z=-0.003),
            anchor="top-right",
        )
        for name in sorted(set(self._nodes) - self._wanted, key=len):
            if name in self._nodes:
                self._remove(name)

    def _draw_points(self, s: st.ImageState, gi: int) -> None:
        """Gauge ``gi``'s markers: its keypoint colours when active (paler and "?" for
        an unconfirmed model proposal, larger for the point the next click moves)."""
        sess = self.s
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

            def bind(hnd, gi=gi, k=k):
                hnd.on_drag("left")(lambda e: sess._on_drag(gi, k, e))
                hnd.on_click(lambda e: sess._do(lambda s2: st.select(s2, gi, k)))

            name = f"/gauges/{gi}/kp{k}"
            hnd = self._put(
                "icosphere",
                name,
                on_new=bind,
                radius=radius * size,
                color=tuple(int(c) for c in colour),
                position=tuple(float(p) for p in world_from_pixel(x, y, sess.image_wh, z=-0.002)),
            )
            if active:
                text = KEYPOINT_NAMES[k] + ("" if v == 2 else " (occl.)") + (" ?" if unconfirmed else "")
                if armed:
                    text += " → click its new place"
                self._put("label", f"{name}/label", text=text)
            self.point_handles.append(hnd)

    def _draw_box(self, g: st.GaugeDraft | None):
        """The box the export writes: drawn by hand (solid white), or derived (grey)."""
        if g is None or not (g.box is not None or g.labelled()[:4].all()):
            return None
        wh = self.s.image_wh
        x0, y0, x1, y1 = g.box if g.box is not None else derive_box(g.keypoints, wh)
        corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        segs = [
            [world_from_pixel(*corners[i], wh, -0.001), world_from_pixel(*corners[(i + 1) % 4], wh, -0.001)]
            for i in range(4)
        ]
        colour = (255, 255, 255) if g.box is not None else (150, 150, 150)
        return self._put(
            "line_segments",
            "/gauge_box",
            points=np.array(segs, np.float32),
            colors=np.array([[colour, colour]] * 4, np.uint8),
            thickness=1.0,
            thickness_units="screen",
        )


def _same(a, b) -> bool:
    """Whether two node properties are equal (arrays and tuples by value)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return a is not None and b is not None and np.shape(a) == np.shape(b) and np.array_equal(a, b)
    return a == b
