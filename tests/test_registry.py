import numpy as np
import pytest

from datasets.store import Workspace
from labeler.demo import open_demo_workspace
from labeler.registry import RegistryError, estimate_type_layout, layout_text, save_type, spec_from_form


def test_form_validation_names_the_field():
    with pytest.raises(RegistryError, match="min_value must be < max_value"):
        spec_from_form(name="a", unit="bar", min_value=5, max_value=5, direction="clockwise", sweep_deg=270)
    with pytest.raises(RegistryError, match=r"^name"):
        spec_from_form(name=" ", unit="", min_value=0, max_value=1, direction="clockwise", sweep_deg=None)
    with pytest.raises(RegistryError, match=r"^sweep"):
        spec_from_form(name="a", unit="", min_value=0, max_value=1, direction="clockwise", sweep_deg=400)
    spec = spec_from_form(
        name="Pump", unit="psi", min_value=0, max_value=100, direction="clockwise", sweep_deg=240
    )
    assert spec.layout.sweep_deg == pytest.approx(240)


def test_duplicate_names_refused(tmp_path):
    root = open_demo_workspace(tmp_path)
    with Workspace(root) as ws:
        (tid,) = ws.gauge_types()
        with pytest.raises(RegistryError, match="name: a gauge type named 'Boiler pressure'"):
            save_type(ws, ws.gauge_types()[tid])


def test_layout_estimated_from_labelled_skeletons_with_spread(tmp_path):
    from conftest import face_skeleton, view_homography

    from pipeline.geometry import warp_points
    from pipeline.schema import DialLayout

    rng = np.random.default_rng(0)
    truth = DialLayout.symmetric(240)
    with Workspace(tmp_path / "ws") as ws:
        import cv2

        cv2.imwrite(str(tmp_path / "blank.png"), np.zeros((960, 1280, 3), np.uint8))
        ws.import_images([tmp_path / "blank.png"])
        image_id = ws.images()[0].id
        tid = save_type(
            ws,
            spec_from_form(
                name="Pump", unit="psi", min_value=0, max_value=100, direction="clockwise", sweep_deg=None
            ),
        )
        for _ in range(5):  # telephoto views from several directions, 0.5 px label noise
            H = view_homography(
                pitch=float(rng.uniform(-40, 40)),
                yaw=float(rng.uniform(-40, 40)),
                roll=float(rng.uniform(-30, 30)),
                focal=1e6,
            )
            xy = warp_points(H, face_skeleton(truth, float(rng.uniform(0, 1)))) + rng.normal(0, 0.5, (5, 2))
            ws.save_instance(image_id, np.column_stack([xy, np.full(5, 2.0)]), gauge_type_id=tid)
        est = estimate_type_layout(ws, tid)
        assert est.layout.sweep_deg == pytest.approx(240, abs=1.5)
        assert est.n_used == 5 and max(est.spread_deg) < 1.5 and "sweep" in layout_text(est)
        other = save_type(
            ws,
            spec_from_form(
                name="Other", unit="", min_value=0, max_value=1, direction="clockwise", sweep_deg=None
            ),
        )
        with pytest.raises(RegistryError, match="no fully labelled"):
            estimate_type_layout(ws, other)


def test_ticks_parse_format_and_click_position():
    from conftest import face_skeleton, view_homography

    from labeler.registry import format_ticks, parse_ticks, tick_position
    from pipeline.geometry import dial_point, warp_points
    from pipeline.schema import DialLayout

    ticks = parse_ticks("0.25=5; 0.5=20, 0.75=50")
    assert format_ticks(ticks) == "0.25=5, 0.5=20, 0.75=50"
    assert parse_ticks("  ") is None
    with pytest.raises(RegistryError, match=r"^ticks"):
        parse_ticks("0.5:20")
    with pytest.raises(RegistryError, match=r"^ticks"):
        parse_ticks("1.5=20")
    lay = DialLayout.symmetric(270)
    spec = spec_from_form(
        name="t", unit="", min_value=0, max_value=100, direction="clockwise", sweep_deg=270, ticks=ticks
    )
    H = view_homography(pitch=30, yaw=-20)
    kp = np.column_stack([warp_points(H, face_skeleton(lay, 0.5)), np.full(5, 2.0)])
    click = warp_points(H, dial_point(-135 + 270 * 0.6, 0.93, np.zeros(2)))[0]  # a tick at 60 % of the sweep
    assert tick_position(kp, spec, tuple(click)) == pytest.approx(0.6, abs=1e-6)
    with pytest.raises(RegistryError, match="min_value"):
        spec_from_form(
            name="t",
            unit="",
            min_value=0,
            max_value=10,
            direction="clockwise",
            sweep_deg=270,
            ticks=parse_ticks("0.5=20"),
        )


def test_a_tick_on_a_180_degree_type_is_placed_with_the_photo():
    """A 180° type's labelled start, centre and end are on a line: placing a tick
    needs the dial's view, which the photo gives."""
    from datasets.synthetic import DialStyle, face_to_image_homography, place_face, render_face
    from labeler.registry import tick_position
    from pipeline.geometry import dial_point, warp_points

    spec = spec_from_form(name="t", unit="", min_value=0, max_value=100, direction="clockwise", sweep_deg=180)
    face = render_face(layout=spec.layout, position=0.3, spec=spec, size_px=512, style=DialStyle())
    H = face_to_image_homography(face, image_wh=(800, 600), radius_px=150, focal_px=900, pitch_deg=40)
    img, kp = place_face(face, H, np.full((600, 800, 3), 90, np.uint8))
    kp3 = np.column_stack([kp, np.full(5, 2.0)])
    c, r = face.keypoints[3], face.radius_px
    click = warp_points(H, dial_point(-90 + 180 * 0.6, 0.93 * r, c).reshape(1, 2))[0]  # a tick at 60 %
    with pytest.raises(RegistryError, match="degenerate_layout"):
        tick_position(kp3, spec, tuple(click))
    assert tick_position(kp3, spec, tuple(click), img) == pytest.approx(0.6, abs=0.005)


def test_an_estimate_that_needs_another_photo_is_not_registered():
    from conftest import face_skeleton, view_homography

    from labeler.registry import estimated_layout_to_register
    from pipeline.geometry import warp_points
    from pipeline.layout import estimate_layout
    from pipeline.schema import DialLayout

    xy = warp_points(
        view_homography(pitch=18, yaw=24, focal=600), face_skeleton(DialLayout.symmetric(270), 0.3)
    )
    est = estimate_layout([xy], assume="affine")
    assert "Needs another photo" in layout_text(est) and "± 0.0" not in layout_text(est)
    with pytest.raises(RegistryError, match="too loose"):
        estimated_layout_to_register(est)
    assert estimated_layout_to_register(None) is None
