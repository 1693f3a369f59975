"""What the labeler stores is what the person did, in a real browser (issues 18 and 21).

Each test here failed before its fix: the type dropdown showing another image's
type, the first click ignoring the chosen slot, a stray click moving a finished
point, pre-labels saved as human labels, undo re-authoring a record, Label hotkeys
acting in Review, two tabs deleting each other's gauges, stored script in a type
name, and a foreign web page driving the app.
"""

from __future__ import annotations

import http.server
import json
import threading

import numpy as np
import pytest
from test_labeler_browser import ARGS, CHROMIUM, _photo_shown, _screen, _session, _wait, app_in_browser

from datasets.patrol import store_reading
from datasets.store import InstanceWrite, Workspace
from labeler import state as st
from labeler.demo import DEMO_DIR, open_demo_workspace
from labeler.model import world_from_pixel
from pipeline.reader import read_skeleton
from pipeline.schema import GaugeSpec, Skeleton

TARGETS = [(330.0, 430.0), (470.0, 250.0), (610.0, 430.0), (470.0, 380.0), (540.0, 300.0)]


def _shows(page, text: str) -> bool:
    """Some visible element of the page holds ``text`` (hidden dropdown options and
    command-palette entries may hold it too)."""
    loc = page.get_by_text(text)
    return any(loc.nth(i).is_visible() for i in range(loc.count()))


def _ready(page, sess):
    _wait(lambda: sess.view.camera_fixed, what="the browser's first camera report")
    _wait(lambda: np.allclose(sess.client.camera.wxyz, [1, 0, 0, 0], atol=1e-3), what="the face-on camera")
    _photo_shown(page, sess)


def _click_pixel(page, sess, u, v, *, changed):
    """Click image pixel (u, v); software WebGL can drop a click, so retry until
    ``changed()`` holds (a person clicks again too)."""
    for _attempt in range(3):
        x, y = _screen(sess.client.camera, world_from_pixel(u, v, sess.image_wh))
        page.mouse.click(x, y, delay=60)
        try:
            _wait(changed, timeout=5.0, what=f"the click at {(u, v)}")
            return
        except AssertionError:
            continue
    raise AssertionError(f"the click at {(u, v)} never registered")


def _unlabelled_index(sess):
    with Workspace(sess.app.ws.root) as ws:
        labelled = {row.image_id for row in ws.instances()}
    return next(i for i, iid in enumerate(sess.image_ids) if iid not in labelled)


def _instances(root, image_id):
    with Workspace(root) as ws:
        return ws.instances(image_id)


def test_the_type_shown_is_the_type_saved_and_the_first_click_honours_the_slot(tmp_path):
    root = open_demo_workspace(tmp_path)
    with app_in_browser(root) as (_app, _browser, page, sess):
        _ready(page, sess)
        typed = next(i for i, g in enumerate(sess.state.gauges) if g.gauge_type_id is not None)
        assert typed == 0 and sess.type_pick.value.endswith("Boiler pressure")
        sess.go("Next unlabelled")
        image_id = sess.state.image_id
        page.keyboard.press("4")  # center next
        _wait(lambda: sess.state.cursor == 3, what="the cursor on center")
        # No gauge here yet: the panel must not show the previous image's type (checked
        # once the key, sent after the image change, has been handled).
        assert sess.type_pick.value == "(none)"
        _click_pixel(page, sess, *TARGETS[3], changed=lambda: len(_instances(root, image_id)) == 1)
        (inst,) = _instances(root, image_id)
        assert inst.keypoints[:, 2].tolist() == [0, 0, 0, 2, 0]
        assert np.abs(inst.keypoints[3, :2] - TARGETS[3]).max() < 1.0
        assert inst.gauge_type_id is None and sess.type_pick.value == "(none)"
        # Picking the type in the page stores it on the gauge, and new gauges get it.
        option = next(o for o in sess.type_pick.options if o.endswith("Boiler pressure"))
        page.get_by_label("Gauge type").first.click()
        page.get_by_role("option", name=option).click()
        tid = int(option.split(":")[0])
        _wait(lambda: _instances(root, image_id)[0].gauge_type_id == tid, what="the stored type")
        page.evaluate("document.activeElement.blur()")  # hotkeys do not reach a focused field
        page.keyboard.press("g")
        _wait(lambda: len(sess.state.gauges) == 2, what="a new gauge")
        _click_pixel(page, sess, 100.0, 100.0, changed=lambda: len(_instances(root, image_id)) == 2)
        assert [i.gauge_type_id for i in _instances(root, image_id)] == [tid, tid]
        assert sess.type_pick.value == option


def test_a_stray_click_never_moves_a_finished_point(tmp_path):
    root = open_demo_workspace(tmp_path)
    with app_in_browser(root) as (_app, _browser, page, sess):
        _ready(page, sess)
        image_id = sess.state.image_id
        (before,) = _instances(root, image_id)
        assert before.keypoints[:, 2].tolist() == [2, 2, 2, 2, 2]
        redraws = sess.redraws
        for u, v in [(40.0, 700.0), (900.0, 60.0), (500.0, 650.0)] * 3:
            # Software WebGL under load can drop a click: click on until the app says
            # it placed nothing.
            x, y = _screen(sess.client.camera, world_from_pixel(u, v, sess.image_wh))
            page.mouse.click(x, y, delay=60)
            try:
                _wait(lambda: _shows(page, "Nothing placed"), timeout=3.0, what="the notice")
                break
            except AssertionError:
                continue
        _wait(lambda: _shows(page, "Nothing placed"), timeout=10.0, what="the notice")
        (after,) = _instances(root, image_id)
        assert np.array_equal(after.keypoints, before.keypoints) and after.version == before.version
        assert sess.redraws == redraws
        # Selecting the tip (its hotkey) and clicking moves it, once.
        page.keyboard.press("5")
        _wait(lambda: sess.state.armed and sess.state.cursor == 4, what="the tip selected")
        new_tip = before.keypoints[4, :2] + [15.0, -10.0]
        _click_pixel(
            page,
            sess,
            *new_tip,
            changed=lambda: np.abs(_instances(root, image_id)[0].keypoints[4, :2] - new_tip).max() < 1.0,
        )
        (moved,) = _instances(root, image_id)
        assert np.array_equal(moved.keypoints[:4], before.keypoints[:4])


def test_prelabels_are_stored_unconfirmed_and_confirmed_by_a_key(tmp_path):
    root = open_demo_workspace(tmp_path)
    with app_in_browser(root, author="ana") as (_app, _browser, page, sess):
        _ready(page, sess)
        sess.open_image(_unlabelled_index(sess))
        image_id = sess.state.image_id
        page.get_by_role("button", name="Pre-label with the model").click()
        rows = _wait(lambda: _instances(root, image_id), timeout=60.0, what="the proposal")
        assert all(r.source == "model" and r.unverified == (0, 1, 2, 3, 4) for r in rows)
        _wait(lambda: "Model proposal" in sess.reading.content, what="the proposal's notice")
        _wait(lambda: page.locator("strong", has_text="Model proposal").count() > 0, what="the notice shown")
        page.keyboard.press("c")
        _wait(lambda: _instances(root, image_id)[-1].verified, what="the confirmation")
        assert _instances(root, image_id)[-1].author == "ana"


def test_undo_restores_the_earlier_author(tmp_path):
    root = open_demo_workspace(tmp_path)
    with Workspace(root) as ws:
        image_id = ws.instances()[0].image_id
        row = ws.instances(image_id)[0]
        ws.write_instances(
            image_id,
            [
                InstanceWrite(
                    keypoints=row.keypoints,
                    gauge_type_id=row.gauge_type_id,
                    author="ana",
                    instance_id=row.id,
                    expected_version=row.version,
                )
            ],
            [],
        )
    with app_in_browser(root, author="ben") as (_app, _browser, page, sess):
        _ready(page, sess)
        sess.open_image(sess.image_ids.index(image_id))
        sess._do(lambda s: st.move(s, 0, 4, 500.0, 300.0))
        assert _instances(root, image_id)[0].author == "ben"
        page.keyboard.press("Control+z")
        _wait(lambda: _instances(root, image_id)[0].author == "ana", what="the undo")
        assert np.array_equal(_instances(root, image_id)[0].keypoints, row.keypoints)


def test_label_hotkeys_do_nothing_in_review_mode(tmp_path):
    root = open_demo_workspace(tmp_path)
    truth = json.loads((DEMO_DIR / "demo.json").read_text())["images"]
    with Workspace(root) as ws:
        tid, spec = next(iter(ws.gauge_types().items()))
        for im in ws.images()[:2]:
            meta = next(m for m in truth if im.original_path.endswith(m["file"]))
            kp = np.array(meta["keypoints"], float)
            kp[4, :2] = kp[3, :2] + 1.0  # the tip on the centre: unavailable, so flagged
            img = ws.load(im.id)
            r = read_skeleton(Skeleton.from_xy(kp[:, :2]), spec, image=img, image_wh=img.shape[1::-1])
            assert not r.ok
            store_reading(ws, im.id, r, source="test", type_id=tid)
    with app_in_browser(root) as (_app, _browser, page, sess):
        _ready(page, sess)
        index = sess.index
        page.get_by_role("button", name="Review", exact=True).click()
        _wait(lambda: sess.mode == "Review" and sess.review.current is not None, what="the review tab")
        first = sess.review.current.reading_id
        for key in ("n", "4", "g", "x"):
            page.keyboard.press(key)
        # Keys are handled in order: once J has moved the review on, the labelling keys
        # before it have been handled, and must have done nothing.
        page.keyboard.press("j")
        _wait(lambda: sess.review.current.reading_id != first, what="the next reading (J)")
        assert sess.index == index and sess.image_handle is None and sess.state.cursor == 0
        page.keyboard.press("k")
        _wait(lambda: sess.review.current.reading_id == first, what="the previous reading (K)")
        page.keyboard.press("r")
        with Workspace(root) as ws:
            _wait(
                lambda: ws.conn.execute(
                    "SELECT action FROM review_decisions WHERE reading_id = ?", (first,)
                ).fetchone(),
                what="the rejection (R)",
            )


def test_two_tabs_on_one_image_keep_each_others_gauges(tmp_path):
    root = open_demo_workspace(tmp_path)
    with app_in_browser(root) as (app, browser, page_b, sess_b):
        _ready(page_b, sess_b)
        index = _unlabelled_index(sess_b)
        sess_b.open_image(index)  # tab B is open on the image first
        image_id = sess_b.state.image_id
        old = set(app.sessions)
        page_a = browser.new_page(viewport={"width": 1400, "height": 900})
        page_a.goto(f"http://127.0.0.1:{app.port}")
        sess_a = _session(app, exclude=old)
        _ready(page_a, sess_a)
        sess_a.open_image(index)
        page_a.wait_for_timeout(1500)
        for i, (u, v) in enumerate(TARGETS):
            _click_pixel(
                page_a,
                sess_a,
                u,
                v,
                changed=lambda i=i: sess_a.state.gauges and sess_a.state.gauges[0].labelled().sum() == i + 1,
            )
        page_b.bring_to_front()
        page_b.keyboard.press("g")
        _wait(lambda: len(sess_b.state.gauges) == 2, what="tab B's new gauge")
        _click_pixel(page_b, sess_b, 100.0, 100.0, changed=lambda: len(_instances(root, image_id)) == 2)
        rows = _instances(root, image_id)
        assert len(rows) == 2
        a_row = next(r for r in rows if r.keypoints[:, 2].sum() == 10)
        assert np.abs(a_row.keypoints[:, :2] - np.array(TARGETS)).max() < 1.0
        # Each tab shows both gauges (the other tab's edit reloads it).
        _wait(lambda: len(sess_a.state.gauges) == 2, what="tab A showing tab B's gauge")
        # A's next edit deletes nothing of B's.
        sess_a._do(lambda s: st.move(s, 0, 4, 545.0, 305.0))
        assert len(_instances(root, image_id)) == 2


HOSTILE_NAME = '<img src=x onerror="window.__xss=1"><iframe srcdoc="<script>parent.__xss=2</script>">'
HOSTILE_UNIT = "<style>body{display:none}</style>![t](http://127.0.0.1:9/leak.png)"


def test_stored_markup_in_names_is_shown_as_text(tmp_path):
    root = open_demo_workspace(tmp_path)
    with Workspace(root) as ws:
        tid = ws.add_gauge_type(
            GaugeSpec(name=HOSTILE_NAME, unit=HOSTILE_UNIT, min_value=0, max_value=16, layout=None)
        )
        image_id = ws.instances()[0].image_id
        ws.conn.execute("UPDATE gauge_instances SET gauge_type_id = ? WHERE image_id = ?", (tid, image_id))
    fetched = []
    with app_in_browser(root) as (_app, _browser, page, sess):
        page.on("request", lambda req: fetched.append(req.url))
        _ready(page, sess)
        sess.open_image(sess.image_ids.index(image_id))
        _wait(lambda: _shows(page, "onerror"), what="the type name shown as text")
        page.wait_for_timeout(1500)
        assert page.evaluate("window.__xss") is None
        assert page.locator("iframe").count() == 0 and page.locator("img[src='x']").count() == 0
        assert page.evaluate("getComputedStyle(document.body).display") != "none"
        assert not [u for u in fetched if "leak.png" in u]


class _ForeignPage(http.server.BaseHTTPRequestHandler):
    body = b""

    def do_GET(self):
        self.send_response(200)
        self.send_header("Content-Type", "text/html")
        self.end_headers()
        self.wfile.write(self.body)

    def log_message(self, *args):
        pass


def test_a_foreign_web_page_cannot_drive_the_app(tmp_path):
    """A page from another origin opens the app's WebSocket with viser's own protocol
    and sends the first camera report (what makes viser start a session): it gets no
    session and its socket is closed; the app's own page still gets one."""
    import msgspec
    import viser
    from viser import _messages

    root = open_demo_workspace(tmp_path)
    from playwright.sync_api import sync_playwright

    from labeler.app import LabelerApp

    cam = _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(0.0, 0.0, -5.0),
        fov=0.35,
        near=0.01,
        far=100.0,
        image_height=800,
        image_width=1200,
        look_at=(0.0, 0.0, 0.0),
        up_direction=(0.0, -1.0, 0.0),
    )
    payload = list(msgspec.msgpack.encode(cam.as_serializable_dict()))
    app = LabelerApp(root, port=0)
    _ForeignPage.body = f"""<html><body><script>
        const ws = new WebSocket("ws://127.0.0.1:{app.port}", ["viser-v{viser.__version__}"]);
        ws.binaryType = "arraybuffer";
        ws.onopen = () => ws.send(new Uint8Array({json.dumps(payload)}));
        ws.onclose = (e) => {{ window.__closed = e.code; }};
    </script></body></html>""".encode()
    foreign = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _ForeignPage)
    threading.Thread(target=foreign.serve_forever, daemon=True).start()
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=ARGS)
            try:
                evil = browser.new_page()
                evil.goto(f"http://127.0.0.1:{foreign.server_address[1]}/")
                _wait(lambda: evil.evaluate("window.__closed") is not None, what="the foreign socket closed")
                assert app.sessions == {}
                assert any("foreign page" in why for why in app.refused)
                page = browser.new_page(viewport={"width": 1200, "height": 800})
                page.goto(f"http://127.0.0.1:{app.port}")
                _session(app)
            finally:
                browser.close()
    finally:
        foreign.shutdown()
        app.stop()


@pytest.mark.parametrize(
    ("headers", "host", "ok"),
    [
        ({"Host": "127.0.0.1:8080", "Origin": "http://127.0.0.1:8080"}, "127.0.0.1", True),
        ({"Host": "localhost:8080", "Origin": "http://localhost:8080"}, "127.0.0.1", True),
        ({"Host": "127.0.0.1:8080"}, "127.0.0.1", True),  # a local program, not a page
        ({"Host": "127.0.0.1:8080", "Origin": "http://evil.example"}, "127.0.0.1", False),
        ({"Host": "127.0.0.1:8080", "Origin": "http://127.0.0.1:9999"}, "127.0.0.1", False),
        ({"Host": "evil.example:8080", "Origin": "http://evil.example:8080"}, "127.0.0.1", False),
        ({"Host": "10.0.0.5:8080", "Origin": "http://10.0.0.5:8080"}, "0.0.0.0", True),
        ({"Host": "10.0.0.5:8080", "Origin": "http://evil.example"}, "0.0.0.0", False),
        ({"Host": "10.0.0.5:8080"}, "0.0.0.0", False),
    ],
)
def test_connection_refusal_rules(headers, host, ok):
    from labeler.access import connection_refusal

    assert (connection_refusal(headers, host=host, port=8080) is None) == ok


def test_a_tab_sees_nothing_until_it_gives_the_access_token(tmp_path):
    """What `gauge app --host 0.0.0.0` asks of every tab (here on loopback, as tests bind)."""
    root = open_demo_workspace(tmp_path)
    with app_in_browser(root, wait_session=False, require_token=True) as (app, _browser, page, _):
        assert app.token
        _wait(lambda: _shows(page, "no login"), what="the token modal")
        field = page.get_by_role("dialog").locator("input").last  # viser links no label to it
        field.fill("wrong")
        page.get_by_role("button", name="Open").click()
        _wait(lambda: _shows(page, "Wrong token"), what="the wrong-token notice")
        assert app.sessions == {}
        field.fill(app.token)
        page.get_by_role("button", name="Open").click()
        _wait(lambda: app.sessions, what="a session after the right token")


def test_a_mistyped_workspace_is_not_created(tmp_path):
    from conftest import run_gauge

    proc = run_gauge("app", tmp_path / "no-such-ws", "--port", "0")
    assert proc.returncode == 2 and "--create" in proc.stderr and not (tmp_path / "no-such-ws").exists()
