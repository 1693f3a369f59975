"""The labeling app in a real browser (Debian chromium + Playwright's Python package).

Clicks the five keypoints of a gauge on a known image, checks the stored pixel
coordinates within 1 px, reloads the page and finds them again.  CI installs
chromium (.ci/run); elsewhere the test is skipped when /usr/bin/chromium is absent.
"""

from __future__ import annotations

import os
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from datasets.store import Workspace
from labeler.app import LabelerApp
from labeler.demo import open_demo_workspace
from labeler.model import page_position, world_from_pixel

CHROMIUM = Path("/usr/bin/chromium")
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    "--disable-quic",
    "--disable-sync",
]
TARGETS = [(330.0, 430.0), (470.0, 250.0), (610.0, 430.0), (470.0, 380.0), (540.0, 300.0)]

if not CHROMIUM.exists():
    if os.environ.get("CI"):
        raise RuntimeError("CI must install Debian's chromium for the browser tests (.ci/run)")
    pytest.skip("Debian chromium is not installed (apt-get install -y chromium)", allow_module_level=True)

try:
    from playwright.sync_api import sync_playwright
except ImportError:
    if os.environ.get("CI"):
        raise
    pytest.skip("playwright is not installed (pip install -e '.[test]')", allow_module_level=True)


def _wait(cond, timeout=30.0, what="condition"):
    t0 = time.time()
    while time.time() - t0 < timeout:
        value = cond()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def _screen(camera, world) -> tuple[float, float]:
    """Page position of a world point for the tab's camera (its render size)."""
    return page_position(camera, world)


def _photo_shown(page, sess, timeout: float = 30.0) -> None:
    """Wait until the photo's texture is on screen (software WebGL uploads it a while
    after the camera settles): the page round the photo's centre is not flat."""
    import cv2

    w, h = sess.image_wh
    x, y = _screen(sess.client.camera, world_from_pixel(w / 2, h / 2, sess.image_wh))
    clip = {"x": max(x - 60.0, 0.0), "y": max(y - 60.0, 0.0), "width": 120, "height": 120}

    def textured() -> bool:
        img = cv2.imdecode(np.frombuffer(page.screenshot(clip=clip), np.uint8), cv2.IMREAD_GRAYSCALE)
        return img is not None and float(img.std()) > 8.0

    _wait(textured, timeout, what="the photo's texture on screen")


def _session(app, exclude=()):
    return _wait(
        lambda: next((s for cid, s in app.sessions.items() if cid not in exclude and s.image_handle), None),
        what="a browser session",
    )


@contextmanager
def app_in_browser(root, *, wait_session: bool = True, **app_kwargs):
    """The app on ``root`` with one headless-chromium tab open on it:
    yields (app, browser, page, session of that tab); the session is None without
    ``wait_session`` (a tab the app may refuse)."""
    app = LabelerApp(root, port=0, **app_kwargs)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=ARGS)
            try:
                page = browser.new_page(viewport={"width": 1400, "height": 900})
                page.goto(f"http://127.0.0.1:{app.port}")
                yield app, browser, page, (_session(app) if wait_session else None)
            finally:
                browser.close()
    finally:
        app.stop()


def test_click_five_keypoints_then_reload(tmp_path):
    root = open_demo_workspace(tmp_path)
    with Workspace(root) as ws:
        labelled = {row.image_id for row in ws.instances()}
        target_id = next(im.id for im in ws.images() if im.id not in labelled)
    with app_in_browser(root) as (app, browser, page, sess):
        sess.go("Next unlabelled")
        assert sess.state.image_id == target_id
        _wait(lambda: sess.view.camera_fixed, what="the browser's first camera report")
        _wait(
            lambda: np.allclose(sess.client.camera.wxyz, [1, 0, 0, 0], atol=1e-3),
            what="the face-on camera",
        )
        _photo_shown(page, sess)
        for i, (u, v) in enumerate(TARGETS):
            x, y = _screen(sess.client.camera, world_from_pixel(u, v, sess.image_wh))
            before = sess.redraws
            # Software WebGL can drop a click that lands mid-frame; a person clicks
            # again, and so does the test (a late first click would show up as a
            # misplaced point below).
            for _attempt in range(3):
                page.mouse.click(x, y, delay=60)
                try:
                    _wait(
                        lambda i=i: sess.state.gauges and sess.state.gauges[0].labelled().sum() == i + 1,
                        timeout=5.0,
                        what=f"keypoint {i + 1}",
                    )
                    break
                except AssertionError:
                    continue
            assert sess.state.gauges[0].labelled().sum() == i + 1, f"keypoint {i + 1} never registered"
            _wait(lambda b=before: sess.redraws > b, what="the redraw")
            page.wait_for_timeout(800)
        with Workspace(root) as ws:
            (inst,) = ws.instances(target_id)
            assert np.abs(inst.keypoints[:, :2] - np.array(TARGETS)).max() < 1.0
            assert inst.keypoints[:, 2].tolist() == [2, 2, 2, 2, 2]
        old = set(app.sessions)
        page.reload()
        sess2 = _session(app, exclude=old)
        sess2.go("Next unlabelled")  # the target is labelled now: it must not come up again
        assert sess2.state.image_id != target_id
        idx = sess2.image_ids.index(target_id)
        sess2.open_image(idx)
        assert np.abs(sess2.state.gauges[0].keypoints[:, :2] - np.array(TARGETS)).max() < 1.0
        # A second tab on the same image: it sees the gauge, and its edit lands in the
        # same row without disturbing the first tab's data.
        old = set(app.sessions)
        page2 = browser.new_page(viewport={"width": 1200, "height": 800})
        page2.goto(f"http://127.0.0.1:{app.port}")
        sess3 = _session(app, exclude=old)
        sess3.open_image(idx)
        assert len(sess3.state.gauges) == 1
        from labeler import state as st

        sess3._do(lambda s: st.move(s, 0, 4, 555.0, 310.0))
        with Workspace(root) as ws:
            (inst,) = ws.instances(target_id)
            assert inst.keypoints[4].tolist() == [555.0, 310.0, 2.0]
            assert np.abs(inst.keypoints[:4, :2] - np.array(TARGETS[:4])).max() < 1.0
            assert ws.conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def test_export_button_writes_the_dataset_with_progress(tmp_path):
    root = open_demo_workspace(tmp_path)
    with app_in_browser(root) as (_app, _browser, page, sess):
        page.get_by_text("Export training set").click()
        box = page.get_by_label("Augmented copies per image")
        box.fill("2")
        box.press("Enter")
        _wait(lambda: sess.export_panel.ex_augment.value == 2, what="the augment count")
        page.get_by_role("button", name="Export", exact=True).click()
        page.get_by_text("exported to").wait_for(timeout=60_000)
        out = root / "exports" / "dataset"
        assert sess.export_panel.ex_bar.value == 100.0
        assert (out / "data.yaml").is_file()
        with Workspace(root) as ws:
            n_labelled = len({i.image_id for i in ws.instances()})
        n_images = sum(1 for _ in (out / "images").rglob("*.jpg"))
        n_train = sum(1 for _ in (out / "images" / "train").glob("*.jpg"))
        assert n_images > n_labelled  # augmented copies in train only
        assert n_images - n_train + n_train // 3 == n_labelled


def test_make_training_data_from_a_gauge_type(tmp_path):
    root = open_demo_workspace(tmp_path)
    with app_in_browser(root) as (_app, _browser, page, sess):
        page.get_by_text("Gauge types").first.click()
        types = sess.types
        types.reg_pick.value = next(o for o in types.reg_pick.options if o.endswith("Boiler pressure"))
        box = page.get_by_label("Clones to render")
        box.fill("20")
        box.press("Enter")
        _wait(lambda: sess.types.clone_n.value == 20, what="the clone count")
        page.get_by_role("button", name="Make training data from this type").click()
        page.get_by_text("wrote").first.wait_for(timeout=90_000)
        out = root / "exports" / "clones-Boiler-pressure"
        assert sess.types.clone_bar.value == 100.0 and sess.types.clone_preview.visible
        assert len(list((out / "labels" / "train").glob("clone_*.txt"))) == 18
        assert (out / "data.yaml").is_file()
