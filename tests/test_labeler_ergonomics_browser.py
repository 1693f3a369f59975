"""Labeler ergonomics in a real browser (issue 18 §2): the next click's slot shown on
the photo itself, thin markers and lines that can be hidden, and "(new)" in the
gauge-type editor giving an empty form."""

from __future__ import annotations

import cv2
import numpy as np
from test_labeler_browser import _screen, _wait, app_in_browser
from test_labeler_integrity_browser import _ready

from labeler import label_scene
from labeler.demo import open_demo_workspace
from labeler.model import page_position, view_height, world_from_pixel


def _pixels(page, clip: dict) -> np.ndarray:
    png = page.screenshot(clip=clip)
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE).astype(float)


def _settled_pixels(page, clip: dict) -> np.ndarray:
    """The clip once two grabs 300 ms apart agree: the scene has finished drawing."""
    last = _pixels(page, clip)

    def settled():
        nonlocal last
        page.wait_for_timeout(300)
        now = _pixels(page, clip)
        same, last = np.abs(now - last).mean() < 0.5, now
        return same

    _wait(settled, what="the scene drawn")
    return last


def test_the_next_slot_is_on_the_photo_and_lines_can_be_hidden(tmp_path):
    root = open_demo_workspace(tmp_path)
    with app_in_browser(root) as (_app, _browser, page, sess):
        _ready(page, sess)
        sess.go("Next unlabelled")
        starts = "Next click starts a gauge with start"
        _wait(lambda: sess.marks.next_text.startswith(starts), what="the next slot")
        # Scene labels are drawn in WebGL, not in the page: the photo's top-right corner,
        # where the label stands, changes when the next slot does.
        x, y = _screen(sess.client.camera, world_from_pixel(sess.image_wh[0] - 8.0, 8.0, sess.image_wh))
        clip = {"x": x - 320, "y": y - 4, "width": 324, "height": 40}
        before = _settled_pixels(page, clip)
        page.evaluate("document.activeElement && document.activeElement.blur()")
        page.keyboard.press("4")
        _wait(lambda: "center" in sess.marks.next_text, what="the slot following the key")
        _wait(lambda: np.abs(_pixels(page, clip) - before).mean() > 2.0, what="the label redrawn")
        with sess.lock:
            sess.open_image(0)  # back to a labelled image: lines are drawn
        _wait(lambda: sess.marks.skeleton_handle is not None, what="the skeleton lines")
        page.get_by_label("Skeleton lines").click()
        _wait(
            lambda: sess.marks.skeleton_handle is None and not sess.show_lines.value, what="the lines hidden"
        )
        assert any(h is not None for h in sess.marks.point_handles)  # the markers stay
        page.get_by_label("Skeleton lines").click()
        _wait(lambda: sess.marks.skeleton_handle is not None, what="the lines back")
        assert label_scene.MARKER_RADIUS <= 0.005


def test_new_in_the_type_editor_clears_the_form(tmp_path):
    root = open_demo_workspace(tmp_path)
    with app_in_browser(root) as (_app, _browser, page, sess):
        _ready(page, sess)
        page.get_by_text("Gauge types").first.click()
        option = next(o for o in sess.types.reg_pick.options if o.endswith("Boiler pressure"))
        page.get_by_label("Type to edit").first.click()
        page.get_by_role("option", name=option).click()
        _wait(lambda: sess.types.reg_info.content.startswith("layout"), what="the type's values in the form")
        assert sess.types.reg_name.value == "Boiler pressure" and sess.types.reg_unit.value == "bar"
        _wait(lambda: page.get_by_label("Max", exact=True).input_value() == "16", what="the page's maximum")
        page.get_by_label("Type to edit").first.click()
        page.get_by_role("option", name="(new)").click()
        _wait(lambda: sess.types.reg_info.content.startswith("new type"), what="an empty form")
        t = sess.types
        assert (t.reg_unit.value, t.reg_min.value, t.reg_max.value, t.reg_ticks.value) == (
            "",
            0.0,
            10.0,
            "",
        )
        # viser's text fields carry no label; the number fields do.
        _wait(lambda: page.get_by_label("Max", exact=True).input_value() == "10", what="the page's form")


def test_the_image_list_filters_and_jumps_by_original_name(tmp_path):
    from datasets.store import Workspace
    from labeler import image_list

    root = open_demo_workspace(tmp_path)
    with Workspace(root) as ws:
        images, instances = ws.images(), ws.instances()
        labelled = {i.image_id for i in instances}
        assert image_list.shown(images, instances, "unlabelled") == [
            k for k, im in enumerate(images) if im.id not in labelled
        ]
        assert image_list.shown(images, instances, "unverified") == []
    with app_in_browser(root) as (_app, _browser, page, sess):
        _ready(page, sess)
        page.get_by_label("Show images").first.click()
        page.get_by_role("option", name="unlabelled").click()
        _wait(
            lambda: len(sess.image_list.options) == 1 + len(images) - len(labelled), what="the filtered list"
        )
        target = sess.image_list.options[-1]
        assert target.split(": ", 1)[1] in {im.original_path.rsplit("/", 1)[-1] for im in images}
        page.get_by_label("Jump to").first.click()
        page.get_by_role("option", name=target).click()
        index = int(target.split(":")[0]) - 1
        _wait(lambda: sess.index == index, what="the image jumped to")
        page.wait_for_timeout(1500)
        assert sess.index == index and f"Image {index + 1} / {len(images)}" in sess.title.content


def test_left_drag_pans_the_photo_and_a_box_beside_it_zooms(tmp_path):
    root = open_demo_workspace(tmp_path)
    with app_in_browser(root) as (_app, _browser, page, sess):
        _ready(page, sess)
        cam = sess.client.camera
        look0, wxyz0 = np.array(cam.look_at), np.array(cam.wxyz)
        # Drag from a photo pixel away from every marker, 120 px right and 60 px down.
        x, y = _screen(cam, world_from_pixel(150.0, 650.0, sess.image_wh))
        page.mouse.move(x, y)
        page.mouse.down()
        for k in range(1, 11):
            page.mouse.move(x + 12 * k, y + 6 * k)
            page.wait_for_timeout(60)
        page.mouse.up()
        _wait(lambda: np.array(cam.look_at)[0] < look0[0] - 0.05, what="the camera panned")
        page.wait_for_timeout(800)
        # The photo followed the pointer: the grabbed pixel is under it now, and nothing tilted.
        gx, gy = _page_xy(page, cam, world_from_pixel(150.0, 650.0, sess.image_wh))
        assert abs(gx - (x + 120)) < 25 and abs(gy - (y + 60)) < 25, (gx, gy, x + 120, y + 60)
        assert np.allclose(np.array(cam.wxyz), wxyz0, atol=1e-3)
        assert len(_instances_of(root)) == 3  # a pan places nothing
        # A box drawn from beside the photo zooms to it.
        sess.view.face_on()
        page.wait_for_timeout(1500)
        d0 = float(np.linalg.norm(np.array(cam.position) - np.array(cam.look_at)))
        bx, by = _page_xy(page, cam, world_from_pixel(40.0, sess.image_wh[1] + 0.0, sess.image_wh))
        page.mouse.move(bx, by + 20)
        page.mouse.down()
        for k in range(1, 11):
            page.mouse.move(bx + 25 * k, by + 20 - 20 * k)
            page.wait_for_timeout(60)
        page.mouse.up()
        _wait(
            lambda: float(np.linalg.norm(np.array(cam.position) - np.array(cam.look_at))) < 0.7 * d0,
            what="the zoom to the box",
        )
        assert np.allclose(np.array(cam.wxyz), wxyz0, atol=1e-3)


def _page_xy(page, camera, world) -> tuple[float, float]:
    vp = page.viewport_size
    return page_position(camera, world, (vp["width"], vp["height"]))


def _instances_of(root):
    from datasets.store import Workspace

    with Workspace(root) as ws:
        return ws.instances()


def test_draw_a_gauges_box_by_hand(tmp_path):
    root = open_demo_workspace(tmp_path)
    with app_in_browser(root) as (_app, _browser, page, sess):
        _ready(page, sess)
        image_id = sess.state.image_id
        # The derived box is drawn.
        assert sess.state.active_gauge is not None and sess.marks.box_handle is not None
        page.get_by_role("button", name="Draw box").click()
        _wait(lambda: sess.view.box_armed, what="the box armed")
        cam = sess.client.camera
        (x0, y0), (x1, y1) = (
            _page_xy(page, cam, world_from_pixel(u, v, sess.image_wh))
            for u, v in ((200.0, 150.0), (760.0, 620.0))
        )
        page.mouse.move(x0, y0)
        page.mouse.down()
        for k in range(1, 11):
            page.mouse.move(x0 + (x1 - x0) * k / 10, y0 + (y1 - y0) * k / 10)
            page.wait_for_timeout(60)
        page.mouse.up()

        def stored():
            rows = [r for r in _instances_of(root) if r.image_id == image_id]
            return rows[0] if rows and rows[0].box_manual else None

        row = _wait(stored, what="the drawn box stored")
        assert np.abs(row.box_xyxy - [200.0, 150.0, 760.0, 620.0]).max() < 12, row.box_xyxy
        assert np.allclose(np.array(cam.wxyz), [1, 0, 0, 0], atol=1e-3)  # no pan, no tilt


def test_suggest_from_photo_fills_the_form_from_the_dials_numerals(tmp_path):
    """A legible synthetic dial (0-40 MPa, the scale benchmark's style) in a fresh
    workspace: *Suggest from photo* fills min, max and sweep from its numerals (the
    models place the gauge), draws the numerals, and the type saved keeps the layout
    as found from numerals."""
    from benchmarks.scale import legible_scene
    from datasets.store import Workspace

    scene = legible_scene(30022)
    photo = tmp_path / "dial.png"
    cv2.imwrite(str(photo), scene.image)
    root = tmp_path / "ws"
    with Workspace(root) as ws:
        ws.import_images([photo])
    with app_in_browser(root) as (app, _browser, page, sess):
        _ready(page, sess)
        page.get_by_text("Gauge types").first.click()
        page.get_by_role("button", name="Suggest from photo").click()
        _wait(lambda: "numerals read" in sess.types.reg_info.content, what="the proposal", timeout=90)
        t = sess.types
        assert (t.reg_min.value, t.reg_max.value) == (0.0, 40.0)
        truth = scene.gauges[0].spec.layout.sweep_deg
        assert abs(t.reg_sweep.value - truth) <= 3.0
        assert t._numeral_nodes  # drawn on the photo
        _wait(lambda: page.get_by_label("Max", exact=True).input_value() == "40", what="the page's form")
        t.reg_name.value = "from numerals"
        page.get_by_role("button", name="Save type").click()
        _wait(lambda: t.reg_info.content.startswith("saved"), what="the saved type")
        (spec,) = [s for s in app.ws.gauge_types().values() if s.name == "from numerals"]
        assert spec.layout is not None and spec.layout.source == "numerals"
        assert (spec.min_value, spec.max_value) == (0.0, 40.0)


def test_viser_camera_keys_never_leave_the_photo_tilted(tmp_path):
    root = open_demo_workspace(tmp_path)
    with app_in_browser(root) as (_app, _browser, page, sess):
        _ready(page, sess)
        cam = sess.client.camera
        look0 = np.array(cam.look_at)
        for key in ("ArrowUp", "ArrowLeft", "KeyW"):
            page.keyboard.down(key)
            page.wait_for_timeout(400)
            page.keyboard.up(key)
            _wait(
                lambda: (
                    np.allclose(np.array(cam.wxyz), [1, 0, 0, 0], atol=1e-3) and abs(cam.look_at[2]) < 1e-6
                ),
                what=f"the face-on camera after {key}",
            )
        # Turning it back keeps the point of the photo in view (W zooms, nothing pans): the
        # point first looked at stays in the middle half of the view.  How far a held key
        # orbits depends on the frame rate, so the bound is the view's, not a fixed step.
        view_h = view_height(np.array(cam.position), np.array(cam.look_at), float(cam.fov))
        shift = np.abs(np.array(cam.look_at)[:2] - look0[:2])
        assert shift[0] < 0.25 * view_h * float(cam.aspect) and shift[1] < 0.25 * view_h, (shift, view_h)
