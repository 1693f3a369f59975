"""``gauge bench click``: from a click on the photo to its marker on screen, in headless
Chromium (Debian's, ``/usr/bin/chromium``; Playwright from the test extra).

The app on a fresh copy of the demo workspace; on each unlabelled image the five
keypoints are clicked one after another.  Each time is from the mouse press until
a screenshot of the pixels round the click point differs from the one taken before
it (the marker drawn): it includes the screenshot's own cost, so it errs long.
A second row measures the floor of any change on screen: a marker the server adds
with no click and no app code.  Software WebGL, so a desktop with a GPU draws faster.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run"]
TARGETS = [(330.0, 430.0), (470.0, 250.0), (610.0, 430.0), (470.0, 380.0), (540.0, 300.0)]


def _grab(page, x: float, y: float) -> np.ndarray:
    png = page.screenshot(clip={"x": x - 12, "y": y - 12, "width": 24, "height": 24})
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE).astype(float)


def _on_page(page, sess, world) -> tuple[float, float]:
    """The page position of world point ``world`` under the tab's camera."""
    from labeler.model import page_position

    vp = page.viewport_size
    return page_position(sess.client.camera, world, (vp["width"], vp["height"]))


def _time_change(page, x: float, y: float, act, times: list) -> None:
    """Do ``act()`` and append to ``times`` the seconds until the pixels about (x, y)
    change (none within 5 s: nothing appended); then let the page settle."""
    before = _grab(page, x, y)
    t0 = time.perf_counter()
    act()
    while time.perf_counter() - t0 < 5.0:
        if np.abs(_grab(page, x, y) - before).mean() > 3.0:
            times.append(time.perf_counter() - t0)
            break
    page.wait_for_timeout(300)


def _wait(cond, timeout: float = 30.0):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if cond():
            return
        time.sleep(0.05)
    raise TimeoutError("the app did not get ready")


def main(*, images: int = 3) -> int:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        print("needs the playwright package (pip install -e '.[test]') and Debian's chromium")
        return 2
    if not CHROMIUM.exists():
        print("needs Debian's chromium (apt-get install -y chromium)")
        return 2
    from labeler.app import LabelerApp
    from labeler.demo import open_demo_workspace
    from labeler.model import world_from_pixel

    times = []
    with tempfile.TemporaryDirectory() as tmp:
        root = open_demo_workspace(Path(tmp))
        app = LabelerApp(root, port=0)
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=ARGS)
                page = browser.new_page(viewport={"width": 1400, "height": 900})
                page.goto(f"http://127.0.0.1:{app.port}")
                _wait(lambda: app.sessions and next(iter(app.sessions.values())).image_handle is not None)
                sess = next(iter(app.sessions.values()))
                _wait(lambda: sess.view.camera_fixed)
                for _ in range(images):
                    sess.go("Next unlabelled")
                    page.wait_for_timeout(3000)  # the texture upload
                    for u, v in TARGETS:
                        world = world_from_pixel(u, v, sess.image_wh)
                        x, y = _on_page(page, sess, world)
                        _time_change(page, x, y, lambda x=x, y=y: page.mouse.click(x, y), times)
                # The floor: a marker added by the server with no click and no app code.
                floor = []
                for i in range(10):
                    u, v = TARGETS[i % len(TARGETS)]
                    world = world_from_pixel(u + 25.0 * (1 + i // len(TARGETS)), v, sess.image_wh, z=-0.002)
                    x, y = _on_page(page, sess, world)

                    def add(i=i, world=world):
                        sess.client.scene.add_icosphere(
                            f"/floor/{i}", radius=0.01, color=(255, 0, 0), position=world
                        )

                    _time_change(page, x, y, add, floor)
                shots = []
                for _ in range(10):
                    t0 = time.perf_counter()
                    _grab(page, x, y)
                    shots.append(time.perf_counter() - t0)
                browser.close()
        finally:
            app.stop()
    print(f"one screenshot of the click point alone: median {np.median(shots) * 1000:.0f} ms")
    print(f"click → marker on screen, {len(times)} of {images * len(TARGETS)} clicks drawn within 5 s")
    print("| from | median ms | p90 ms | max ms |\n|---|---|---|---|")
    for label, ts in (
        ("a click on the photo to its marker", times),
        ("a marker the server adds, no click, no app code (the floor)", floor),
    ):
        t = np.array(ts) * 1000
        if len(t):
            print(f"| {label} | {np.median(t):.0f} | {np.percentile(t, 90):.0f} | {t.max():.0f} |")
    return 0
