"""The review tab in a real browser: open a flagged reading, correct one keypoint by
clicking on the photo, accept it, and find the corrected reading in the database
and the corrected skeleton in the next training export."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_labeler_browser import _photo_shown, _screen, _wait, app_in_browser

from datasets.export import export_workspace
from datasets.patrol import store_reading
from datasets.review import review_queue
from datasets.store import Workspace
from labeler.demo import DEMO_DIR, open_demo_workspace
from labeler.model import world_from_pixel
from pipeline.reader import read_skeleton
from pipeline.schema import Skeleton


def _stored_decision(ws, rid):
    return _wait(
        lambda: ws.conn.execute("SELECT * FROM review_decisions WHERE reading_id = ?", (rid,)).fetchone(),
        what="the stored decision",
    )


def _flagged_reading(root):
    """boiler-0 read from a skeleton whose tip is on the wrong side of the dial (as a
    bad detection would give): stored through the product's own path, and flagged."""
    truth = next(
        m for m in json.loads((DEMO_DIR / "demo.json").read_text())["images"] if m["file"] == "boiler-0.jpg"
    )
    kp = np.array(truth["keypoints"], float)
    with Workspace(root) as ws:
        im = next(i for i in ws.images() if i.original_path.endswith("boiler-0.jpg"))
        for inst in ws.instances(im.id):
            ws.delete_instance(inst.id)
        tid, spec = next(iter(ws.gauge_types().items()))
        wrong = kp.copy()
        c, t = kp[3, :2], kp[4, :2]
        a = np.radians(100.0)
        wrong[4, :2] = c + np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) @ (t - c)
        img = ws.load(im.id)
        r = read_skeleton(Skeleton.from_xy(wrong[:, :2]), spec, image=img, image_wh=img.shape[1::-1])
        rid = store_reading(ws, im.id, r, source="test-tool", type_id=tid)
        (item,) = review_queue(ws)
        assert item.reading_id == rid and item.flags
        good = read_skeleton(Skeleton.from_xy(kp[:, :2]), spec, image=img, image_wh=img.shape[1::-1])
        assert good.ok and abs(good.value - truth["true_value"]) < 0.3
    return rid, im.id, kp, good.value


def test_correct_one_keypoint_and_accept(tmp_path):
    root = open_demo_workspace(tmp_path)
    rid, image_id, kp, true_value = _flagged_reading(root)
    with app_in_browser(root, author="reviewer-1") as (_app, _browser, page, sess):
        _wait(lambda: sess.view.camera_fixed, what="the browser's first camera report")
        page.get_by_role("button", name="Review", exact=True).click()
        _wait(lambda: sess.mode == "Review" and sess.review.current is not None, what="the review tab")
        rv = sess.review
        assert rv.current.reading_id == rid
        page.get_by_text("flagged readings to review").wait_for()
        assert rv.click_moves.value == "tip"
        _wait(lambda: np.allclose(sess.client.camera.wxyz, [1, 0, 0, 0], atol=1e-3), what="face-on camera")
        _photo_shown(page, sess)
        tip = kp[4, :2]
        for _attempt in range(3):
            x, y = _screen(sess.client.camera, world_from_pixel(*tip, sess.image_wh))
            page.mouse.click(x, y, delay=60)
            try:
                _wait(lambda: np.abs(rv.kp[4, :2] - tip).max() < 1.0, timeout=5.0, what="the moved tip")
                break
            except AssertionError:
                continue
        assert np.abs(rv.kp[4, :2] - tip).max() < 1.0, rv.kp[4]
        # The reading is recomputed live from the corrected skeleton.
        page.get_by_text(f"{true_value:.4g} bar").first.wait_for(timeout=10_000)
        # The raw panel reads the same points with method raw (angles in the image), and
        # each panel says how far it is from the keypoint-rectified reading (issue 18).
        assert "raw: angles in the image" in rv.panels_md.content and "% FS" in rv.panels_md.content
        page.get_by_role("button", name="Accept", exact=True).click()
        with Workspace(root) as ws:
            row = _stored_decision(ws, rid)
            assert row["action"] == "correct" and row["author"] == "reviewer-1" and row["created_at"]
            assert row["value"] == pytest.approx(true_value, abs=1e-6)
            (inst,) = ws.instances(image_id)
            assert inst.source == "review"
            assert np.abs(inst.keypoints[:4, :2] - kp[:4, :2]).max() < 1e-9
            assert np.abs(inst.keypoints[4, :2] - tip).max() < 1.0
            assert review_queue(ws) == []
            export_workspace(ws, tmp_path / "export", split=(1.0, 0.0, 0.0))
            im = ws.image(image_id)
            line = (tmp_path / "export" / "labels" / "train" / f"{im.sha256[:16]}.txt").read_text().split()
            assert float(line[5 + 12]) * im.width == pytest.approx(tip[0], abs=1.0)
            assert float(line[5 + 13]) * im.height == pytest.approx(tip[1], abs=1.0)


def test_move_a_reading_to_another_gauge_type(tmp_path):
    root = open_demo_workspace(tmp_path)
    rid, _image_id, _kp, _true_value = _flagged_reading(root)
    with Workspace(root) as ws:
        spec = next(iter(ws.gauge_types().values()))
        other = ws.add_gauge_type(spec.model_copy(update={"id": None, "name": "Steam psi", "unit": "psi"}))
    with app_in_browser(root, author="reviewer-2") as (_app, _browser, page, sess):
        _wait(lambda: sess.view.camera_fixed, what="the browser's first camera report")
        page.get_by_role("button", name="Review", exact=True).click()
        _wait(lambda: sess.mode == "Review" and sess.review.current is not None, what="the review tab")
        assert sess.review.current.reading_id == rid
        option = next(o for o in sess.review.move_to.options if o.endswith("Steam psi"))
        page.get_by_label("Move to type").first.click()
        page.get_by_role("option", name=option).click()
        _wait(lambda: sess.review.move_to.value == option, what="the type picked")
        page.get_by_role("button", name="Move reading to this type").click()
        with Workspace(root) as ws:
            row = _stored_decision(ws, rid)
            assert (
                row["action"] == "retype"
                and row["to_gauge_type_id"] == other
                and row["author"] == "reviewer-2"
            )
            assert (
                ws.conn.execute("SELECT gauge_type_id FROM readings WHERE id = ?", (rid,)).fetchone()[0]
                == other
            )


def test_the_trend_plot_shows_full_width_under_the_panels(tmp_path):
    root = open_demo_workspace(tmp_path)
    _flagged_reading(root)
    with app_in_browser(root) as (_app, _browser, page, sess):
        _wait(lambda: sess.view.camera_fixed, what="the browser's first camera report")
        page.get_by_role("button", name="Review", exact=True).click()
        _wait(lambda: sess.mode == "Review" and sess.review.current is not None, what="the review tab")
        page.get_by_text("History").first.click()
        # The button is clicked as the History folder opens: a click that lands while it
        # still moves is lost (seen once in a full run), and a person clicks again too.
        for _attempt in range(3):
            page.get_by_role("button", name="Show the trend full width").click()
            try:
                _wait(lambda: "trend" in sess.review.nodes, timeout=10.0, what="the wide trend plot")
                break
            except AssertionError:
                continue
        assert "trend" in sess.review.nodes, "the wide trend plot never shown"
        trend = sess.review.nodes["trend"]
        # As wide as the photo and the rectified panels beside it, below them all.
        assert trend.render_width > 3.0 and trend.position[1] > 1.5
        _wait(
            lambda: abs(sess.client.camera.look_at[1] - trend.position[1]) < 0.2 * trend.render_height + 0.05,
            what="the camera on the trend",
        )
