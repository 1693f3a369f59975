"""The photo's view in one tab: face-on framing, left-drag pan, box zoom.

viser's camera orbits on a left-drag; here it never does.  A drag that starts on
the photo (or a review panel) pans it, one that starts beside it draws a box to
zoom to (or, armed by "Draw box", the gauge's box).  The camera stays face-on with
a narrow field of view, nearly orthographic (``../shared/notes/viser.md``).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np
from viser import transforms as tf

from pipeline.layout import derive_box

from . import state as st
from .model import RENDER_WIDTH, pixel_from_world, view_height, world_from_pixel

if TYPE_CHECKING:
    from .app import ClientSession

FOV_DEG = 20.0
FLAT_TOL_DEG = 0.2
"""A camera turned further than this from face-on (or rolled) is put back."""
GUI_FREE_FRACTION = 0.72
"""Share of the view's width left of the control panel (viser's large control width)."""


class PhotoView:
    """The camera of one tab's photo (``sess.view``)."""

    def __init__(self, sess: ClientSession) -> None:
        self.s = sess
        self.box_armed = False
        """The next box drag sets the active gauge's box ("Draw box")."""
        self.camera_fixed = False
        """The browser's first camera report has come (and was overridden)."""
        self._pan_from = None
        self._panned_at = -1e9
        sess.client.scene.on_rect_select()(self.on_box)
        sess.client.camera.on_update(self._camera_moved)

    def face_on(self, box_xyxy: np.ndarray | None = None, *, fill: float = 1.15) -> None:
        """Look at the image plane face-on with a narrow field of view (nearly
        orthographic), framing the whole image or ``box_xyxy`` (pixels) with ``fill``
        times its size in view."""
        w, h = self.s.image_wh
        box = np.array([0.0, 0.0, w, h]) if box_xyxy is None else np.asarray(box_xyxy, float)
        cx, cy, _ = world_from_pixel((box[0] + box[2]) / 2, (box[1] + box[3]) / 2, self.s.image_wh)
        cam = self.s.client.camera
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
        d = (half_h * fill) / np.tan(np.radians(FOV_DEG / 2))
        cx += (1 - free) / 2 * 2 * half_h * fill * aspect
        # Order matters: position moves look_at, and up last keeps the view unrolled.
        cam.fov = np.radians(FOV_DEG)
        cam.position = (cx, cy, -d)
        cam.look_at = (cx, cy, 0.0)
        cam.up_direction = (0.0, -1.0, 0.0)

    def show(self, what: str) -> None:
        """The "View" buttons: "Zoom to gauge" (the active one) or the whole image."""
        s = self.s.state
        g = s.active_gauge if s is not None else None
        if what == "Zoom to gauge" and g is not None and g.labelled().any():
            # The dial itself (its tick arc's ellipse and a little housing), not the
            # points' bounds, so that it fills the view.
            self.face_on(derive_box(g.keypoints, self.s.image_wh, housing=0.12), fill=1.02)
        else:
            self.face_on()

    def on_pan(self, event) -> None:
        """Left-drag on the photo pans it (the photo follows the pointer, never tilts):
        the camera moves opposite to the pointer's travel on the screen since the drag
        started, at the scale of the camera it started with."""
        cam = self.s.client.camera
        if self.box_armed:  # the drag draws the gauge's box instead
            return
        if event.phase == "start":
            self._pan_from = (np.array(cam.position), np.array(cam.look_at), tuple(event.end_screen_pos))
            self._panned_at = time.monotonic()
            return
        if self._pan_from is None:
            return
        pos0, look0, s0 = self._pan_from
        view_h = view_height(pos0, look0, float(cam.fov))
        dx, dy = (event.end_screen_pos[0] - s0[0]), (event.end_screen_pos[1] - s0[1])
        shift = np.array([dx * view_h * float(cam.aspect), dy * view_h, 0.0])
        cam.position = tuple(pos0 - shift)
        cam.look_at = tuple(look0 - shift)
        cam.up_direction = (0.0, -1.0, 0.0)
        self._panned_at = time.monotonic()
        if event.phase == "end":
            self._pan_from = None

    def on_box(self, event) -> None:
        """A left-drag that starts beside the photo (or the review panels) draws a box:
        zoom to it.  (A drag on them pans; viser reports it here too, so a drag that just
        panned is not a box.)"""
        if time.monotonic() - self._panned_at < 1.0:
            return
        u0, v0 = self.screen_to_pixel(*event.screen_min)
        u1, v1 = self.screen_to_pixel(*event.screen_max)
        if abs(u1 - u0) < 4 or abs(v1 - v0) < 4:
            return
        if self.box_armed and self.s.mode == "Label":
            self.box_armed = False
            w, h = self.s.image_wh
            box = (max(0.0, min(u0, u1)), max(0.0, min(v0, v1)), min(w, max(u0, u1)), min(h, max(v0, v1)))
            self.s._do(lambda s: st.set_box(s, box))
            return
        self.face_on(np.array([min(u0, u1), min(v0, v1), max(u0, u1), max(v0, v1)]), fill=1.0)

    def screen_to_pixel(self, sx: float, sy: float) -> tuple[float, float]:
        """Image pixel under the normalised screen point (sx, sy) (0-1, OpenCV axes)."""
        cam = self.s.client.camera
        look = np.array(cam.look_at)
        view_h = view_height(np.array(cam.position), look, float(cam.fov))
        x = look[0] + (sx - 0.5) * view_h * float(cam.aspect)
        y = look[1] + (sy - 0.5) * view_h
        return pixel_from_world(x, y, self.s.image_wh)

    def _camera_moved(self, cam) -> None:
        """Every camera report of the browser.  The first can overwrite the pose set at
        connect time, so it is set again once.  After that, a camera the browser
        turned (viser's arrow keys orbit it; its W / S move it off the photo's plane)
        is put back face-on over the same point of the photo, at the same distance:
        the photo never stays tilted, and W / A / S / D / Q / E only zoom and pan."""
        if not self.camera_fixed:
            self.camera_fixed = True
            if self.s.mode == "Review":
                self.s.review.frame()
            else:
                self.face_on()
            return
        R = tf.SO3(np.asarray(cam.wxyz, float)).as_matrix()
        look, pos = np.array(cam.look_at, float), np.array(cam.position, float)
        tilted = min(R[2, 2], R[1, 1]) < np.cos(np.radians(FLAT_TOL_DEG))  # forward, down off +z, +y
        if not tilted and abs(look[2]) < 1e-6:
            return
        d = float(np.linalg.norm(pos - look)) if tilted else float(abs(pos[2]))
        cam.position = (look[0], look[1], -d)
        cam.look_at = (look[0], look[1], 0.0)
        cam.up_direction = (0.0, -1.0, 0.0)
