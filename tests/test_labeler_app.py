"""The app's server side: starts on 127.0.0.1 and a free port, maps clicks to pixels,
and saves edits to the workspace (real viser server, real SQLite)."""

import numpy as np
import pytest

from datasets.store import Workspace
from labeler import state as st
from labeler.app import LabelerApp
from labeler.demo import open_demo_workspace
from labeler.model import pixel_from_ray, save_state, world_from_pixel


def test_ray_to_pixel_round_trip():
    wh = (960, 720)
    for u, v in [(0.0, 0.0), (480.0, 360.0), (959.5, 12.25)]:
        x, y, _ = world_from_pixel(u, v, wh)
        origin = np.array([0.3, -0.2, -7.0])
        direction = np.array([x, y, 0.0]) - origin
        assert pixel_from_ray(origin, direction / np.linalg.norm(direction), wh) == pytest.approx((u, v))
    assert pixel_from_ray((0, 0, -5), (1, 0, 0), wh) is None


def test_save_state_inserts_updates_and_deletes(tmp_path):
    root = open_demo_workspace(tmp_path)
    with Workspace(root) as ws:
        image_id = ws.images()[-1].id  # unlabelled in the demo
        s, versions = st.ImageState(image_id=image_id), {}
        for x, y in [(10, 10), (20, 5), (30, 10), (20, 20), (25, 8)]:
            s2 = st.place(s, x, y)
            s, versions = save_state(ws, s, s2, versions)
        assert len(ws.instances(image_id)) == 1 and s.gauges[0].instance_id is not None
        s2 = st.move(s, 0, 4, 26, 9)
        s, versions = save_state(ws, s, s2, versions)
        assert ws.instances(image_id)[0].keypoints[4].tolist() == [26, 9, 2]
        s2 = st.delete_gauge(s, 0)
        s, versions = save_state(ws, s, s2, versions)
        assert ws.instances(image_id) == [] and versions == {}


def test_a_stale_tab_never_deletes_or_overwrites_another_tabs_gauges(tmp_path):
    """Issue 21.1 without a browser: tab B, opened before tab A labelled a gauge,
    adds its own; A's gauge stays.  B's write to a gauge that A changed meanwhile
    is refused and writes nothing."""
    from datasets.store import StaleWriteError

    root = open_demo_workspace(tmp_path)
    with Workspace(root) as ws:
        image_id = ws.images()[-1].id
        a, va = st.ImageState(image_id=image_id), {}
        b, vb = st.ImageState(image_id=image_id), {}
        for x, y in [(10, 10), (20, 5), (30, 10), (20, 20), (25, 8)]:
            a, va = save_state(ws, a, st.place(a, x, y), va)
        b, vb = save_state(ws, b, st.place(b, 100, 100), vb)
        assert len(ws.instances(image_id)) == 2
        a, va = save_state(ws, a, st.move(a, 0, 4, 27, 9), va)
        assert len(ws.instances(image_id)) == 2
        # B learns of A's gauge at an old version (as a tab does on reload), then A moves it again.
        (row_a,) = [r for r in ws.instances(image_id) if r.id == a.gauges[0].instance_id]
        b2 = st.ImageState(image_id=image_id, gauges=(*b.gauges, st.GaugeDraft(keypoints=row_a.keypoints)))
        b2 = st.with_instance_ids(b2, [b.gauges[0].instance_id, row_a.id])
        vb = {**vb, row_a.id: row_a.version}
        a, va = save_state(ws, a, st.move(a, 0, 4, 28, 9), va)
        with pytest.raises(StaleWriteError):
            save_state(ws, b2, st.delete_gauge(b2, 1), vb)
        with pytest.raises(StaleWriteError):
            save_state(ws, b2, st.move(b2, 1, 0, 1, 1), vb)
        stored = {r.id: r for r in ws.instances(image_id)}
        assert stored[row_a.id].keypoints[4, :2].tolist() == [28, 9]
        assert stored[row_a.id].keypoints[0, :2].tolist() == [10, 10]


def test_undo_restores_the_record_as_it_was(tmp_path):
    """Undo of another author's edit re-saves the earlier record with its author and
    source, not under the person pressing undo (issue 18)."""
    root = open_demo_workspace(tmp_path)
    with Workspace(root) as ws:
        image_id = ws.images()[-1].id
        s, v = st.ImageState(image_id=image_id), {}
        for x, y in [(10, 10), (20, 5), (30, 10), (20, 20), (25, 8)]:
            s, v = save_state(ws, s, st.stamp_author(st.place(s, x, y), s, "ana"), v)
        s, v = save_state(ws, s, st.stamp_author(st.move(s, 0, 4, 26, 9), s, "ben"), v)
        assert ws.instances(image_id)[0].author == "ben"
        s, v = save_state(ws, s, st.undo(s), v)
        (row,) = ws.instances(image_id)
        assert row.author == "ana" and row.source == "human" and row.keypoints[4, :2].tolist() == [25, 8]
        # Undo of a delete brings the gauge back (under a new id) with its author.
        s, v = save_state(ws, s, st.delete_gauge(s, 0), v)
        assert ws.instances(image_id) == []
        s, v = save_state(ws, s, st.undo(s), v)
        (row,) = ws.instances(image_id)
        assert row.author == "ana" and s.gauges[0].instance_id == row.id and v == {row.id: 1}


def test_app_binds_localhost_on_a_free_port(tmp_path):
    app = LabelerApp(open_demo_workspace(tmp_path), port=0)
    try:
        assert app.port > 0
        assert app.server.get_host() == "127.0.0.1"
    finally:
        app.stop()


@pytest.mark.parametrize("name", ["", "  ", "../x", "a/b", ".hidden", "..", "x\\\\y", "名前?"])
def test_export_folder_refuses_names_that_leave_exports(tmp_path, name):
    from labeler.model import export_folder

    with pytest.raises(ValueError, match="folder name"):
        export_folder(tmp_path, name)


def test_export_folder_stays_in_exports(tmp_path):
    from labeler.model import export_folder

    assert export_folder(tmp_path, "set-1.v2") == (tmp_path / "exports" / "set-1.v2").resolve()


def test_prelabel_uses_the_dial_refinement_for_a_type_with_a_layout():
    """Pre-labelling proposes the model's skeleton, or for a registered type with a
    layout the one found on the dial: on a rendered dial of known geometry its
    start, mid, end and centre are within 5 % of the radius."""
    from datasets.synthetic import DialStyle, face_to_image_homography, place_face, render_face
    from labeler.model import prelabel_drafts
    from pipeline.config import DEFAULT_MODEL
    from pipeline.detector import PoseModel
    from pipeline.schema import DialLayout, GaugeSpec

    spec = GaugeSpec(name="t", min_value=0, max_value=10, layout=DialLayout.symmetric(270))
    face = render_face(layout=spec.layout, position=0.3, spec=spec, size_px=512, style=DialStyle())
    H = face_to_image_homography(face, image_wh=(800, 600), radius_px=150, focal_px=2400, pitch_deg=20)
    img, kp = place_face(face, H, np.full((600, 800, 3), (90, 110, 100), np.uint8))
    model = PoseModel(DEFAULT_MODEL)
    r = np.linalg.norm(kp[0] - kp[3])
    plain = prelabel_drafts(img, model, {})
    refined = prelabel_drafts(img, model, {7: spec})
    assert len(plain) == len(refined) >= 1 and plain[0].gauge_type_id is None
    assert refined[0].gauge_type_id == 7
    err = np.linalg.norm(refined[0].keypoints[:, :2] - kp, axis=1) / r
    assert np.all(err[:4] < 0.05), err
    assert np.all(refined[0].keypoints[:, 2] == 2)
    np.testing.assert_allclose(plain[0].keypoints[:, :2], model.predict(img)[0].keypoints_xy)


def test_a_hand_drawn_box_is_stored_kept_and_undone(tmp_path):
    from labeler.model import drafts_from_db

    root = open_demo_workspace(tmp_path)
    with Workspace(root) as ws:
        image_id = ws.instances()[0].image_id
        gauges, versions = drafts_from_db(ws, image_id)
        s = st.ImageState(image_id=image_id, gauges=gauges, active=0)
        derived = ws.instances(image_id)[0].box_xyxy.copy()
        s2 = st.set_box(s, (400.0, 300.0, 100.0, 50.0))  # any corner order
        s, versions = save_state(ws, s, s2, versions)
        row = ws.instances(image_id)[0]
        assert row.box_manual and row.box_xyxy.tolist() == [100.0, 50.0, 400.0, 300.0]
        # Moving a point keeps the drawn box; reloading the image shows it.
        s2 = st.move(s, 0, 4, float(row.keypoints[4, 0]) + 3, float(row.keypoints[4, 1]))
        s, versions = save_state(ws, s, s2, versions)
        assert ws.instances(image_id)[0].box_xyxy.tolist() == [100.0, 50.0, 400.0, 300.0]
        assert drafts_from_db(ws, image_id)[0][0].box == (100.0, 50.0, 400.0, 300.0)
        # Derive box again: back to the box from the keypoints.
        s2 = st.set_box(s, None)
        s, versions = save_state(ws, s, s2, versions)
        row = ws.instances(image_id)[0]
        assert not row.box_manual and np.abs(row.box_xyxy - derived).max() < 10
        # An empty box is refused, and nothing is written.
        with pytest.raises(Exception, match="box"):
            save_state(ws, s, st.set_box(s, (5000.0, 5000.0, 6000.0, 6000.0)), versions)
        assert not ws.instances(image_id)[0].box_manual
