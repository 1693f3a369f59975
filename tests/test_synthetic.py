"""Renderer ground truth is exact; every style option renders; scenes are deterministic."""

import cv2
import numpy as np
import pytest

from datasets.scene import SceneParams, random_spec, render_scene
from datasets.synthetic import STYLE_TABLE, DialStyle, random_style, render_face
from pipeline.geometry import dial_point
from pipeline.reader import read_skeleton
from pipeline.schema import DialLayout, GaugeSpec, Skeleton

LAYOUT = DialLayout.symmetric(270)
SPEC = GaugeSpec(min_value=0, max_value=10, layout=LAYOUT)


@pytest.mark.parametrize("option, value", [(k, v) for k, vals in STYLE_TABLE.items() for v in vals])
def test_every_style_option_renders(option, value):
    face = render_face(
        layout=LAYOUT, position=0.3, spec=SPEC, size_px=256, style=DialStyle(**{option: value})
    )
    assert face.image.shape == (256, 256, 3) and face.image.std() > 5


def test_unknown_style_value_is_an_error():
    with pytest.raises(ValueError, match="needle_shape"):
        render_face(layout=LAYOUT, position=0.3, style=DialStyle(needle_shape="banana"))


def test_marks_sit_on_drawn_ticks():
    """Keypoints projected from the dial plane match the drawn marks: the start, mid and
    end points are the outer ends of dark tick marks on a light face."""
    st = DialStyle(
        face_bgr=(250, 250, 250),
        ink_bgr=(0, 0, 0),
        numbers=False,
        arc_line=False,
        major_ticks=2,
        minor_per_major=1,
        tick_len_frac=0.2,
        tick_width_frac=0.02,
    )
    face = render_face(layout=LAYOUT, position=0.3, spec=SPEC, size_px=512, style=st, draw_needle=False)
    gray = cv2.cvtColor(face.image, cv2.COLOR_BGR2GRAY)
    c, R = face.keypoints[3], face.radius_px
    for k, angle in enumerate((-135.0, 0.0, 135.0)):
        inside = dial_point(angle, R - 3, c)[0]  # just inside the tick's outer end: ink
        outside = dial_point(angle, R + 4, c)[0]  # just beyond it: face
        assert np.allclose(face.keypoints[k], dial_point(angle, R, c)[0])
        assert gray[int(round(inside[1])), int(round(inside[0]))] < 80
        assert gray[int(round(outside[1])), int(round(outside[0]))] > 200


def test_tip_is_where_the_needle_ends():
    st = DialStyle(
        face_bgr=(250, 250, 250),
        needle_bgr=(0, 0, 0),
        numbers=False,
        needle_shape="line",
        needle_width_frac=0.03,
        tail_frac=0.3,
        major_ticks=2,
        minor_per_major=1,
        arc_line=False,
    )
    face = render_face(layout=LAYOUT, position=0.6, spec=SPEC, size_px=512, style=st)
    gray = cv2.cvtColor(face.image, cv2.COLOR_BGR2GRAY)
    c, tip = face.keypoints[3], face.keypoints[4]
    d = (tip - c) / np.linalg.norm(tip - c)
    before, after = tip - 4 * d, tip + 5 * d
    assert gray[int(round(before[1])), int(round(before[0]))] < 100
    assert gray[int(round(after[1])), int(round(after[0]))] > 200


def test_scene_truth_reads_back_exactly():
    """The engine reads every rendered gauge's own keypoints to its true value
    (with the true view of the dial plane, which a sweep about 180° needs)."""
    rng = np.random.default_rng(5)
    n = 0
    for _ in range(8):
        scene = render_scene(rng, SceneParams(max_tilt_deg=60))
        for g in scene.gauges:
            if not np.all(g.visibility == 2):
                continue
            plane = np.linalg.inv(g.face_to_image)
            r = read_skeleton(
                Skeleton.from_xy(g.keypoints), g.spec, method="layout", reference_homography=plane
            )
            assert r.ok, r.message
            assert r.position == pytest.approx(g.position, abs=1e-6)
            n += 1
    assert n >= 5


def test_scenes_are_deterministic_and_families_differ():
    a = render_scene(np.random.default_rng([3, 1]))
    b = render_scene(np.random.default_rng([3, 1]))
    assert np.array_equal(a.image, b.image)
    assert all(np.array_equal(x.keypoints, y.keypoints) for x, y in zip(a.gauges, b.gauges, strict=True))
    rng = np.random.default_rng(0)
    assert {random_style(rng, "heldout").needle_shape for _ in range(10)} == {"sword"}
    assert "sword" not in {random_style(rng, "train").needle_shape for _ in range(50)}
    with pytest.raises(ValueError, match="family"):
        random_style(rng, "other")


def test_random_specs_are_valid_and_include_about_180():
    """Sweeps of about 180° too (start, centre and end nearly on a line), which the
    reader rectifies its own way (pipeline.rectify.homography_layout_collinear)."""
    rng = np.random.default_rng(1)
    sweeps = []
    for _ in range(200):
        spec, n_major = random_spec(rng, SceneParams(nonlinear_prob=0.5, ccw_prob=0.5))
        assert n_major >= 5
        sweeps.append(spec.layout.sweep_deg)
    assert np.sum(np.abs(np.array(sweeps) - 180.0) < 17.0) >= 5


def test_gauge_crops_carry_the_scene_labels():
    """Each crop holds its gauge with the scene's keypoints moved by the crop offset;
    points outside the crop are not labelled, never clamped."""
    from datasets.training import gauge_crops

    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(5):
        scene = render_scene(rng, SceneParams(max_tilt_deg=60))
        crops = gauge_crops(scene, np.random.default_rng(0), per_gauge=2)
        assert len(crops) <= 2 * len(scene.gauges)
        for crop, labels in crops:
            h, w = crop.shape[:2]
            assert labels
            for lbl in labels:
                seen = lbl.visibility > 0
                assert np.all(lbl.keypoints[seen] >= 0) and np.all(lbl.keypoints[seen] < [w, h])
                # The crop pixels around a labelled centre equal the scene's there.
                match = [
                    g
                    for g in scene.gauges
                    if np.allclose(g.box_xyxy[2:] - g.box_xyxy[:2], lbl.box_xyxy[2:] - lbl.box_xyxy[:2])
                ]
                assert match
                off = match[0].keypoints - lbl.keypoints
                assert np.allclose(off, off[0])
                ox, oy = off[0].astype(int)
                if seen[3]:
                    x, y = lbl.keypoints[3].astype(int)
                    assert np.array_equal(crop[y, x], scene.image[y + oy, x + ox])
                checked += 1
    assert checked >= 5


def test_train_refuses_missing_weights_before_importing_torch(tmp_path):
    from tests.conftest import run_gauge

    (tmp_path / "data.yaml").write_text("path: .\n")
    r = run_gauge("train", tmp_path / "data.yaml", "--weights", tmp_path / "nope.pt")
    assert r.returncode != 0
    assert "no such file" in r.stderr and "nope.pt" in r.stderr


def test_needles_at_rest_sit_on_an_end_mark():
    rng = np.random.default_rng(4)
    positions = [g.position for _ in range(4) for g in render_scene(rng, SceneParams(rest_prob=1.0)).gauges]
    assert set(positions) <= {0.0, 1.0} and len(positions) >= 4
    for g in render_scene(np.random.default_rng(9), SceneParams(rest_prob=1.0)).gauges:
        # The tip points at the start (or end) mark: same dial angle about the centre.
        mark = g.keypoints[0] if g.position == 0.0 else g.keypoints[2]
        a = np.arctan2(*(g.keypoints[4] - g.keypoints[3])[::-1])
        b = np.arctan2(*(mark - g.keypoints[3])[::-1])
        assert abs((a - b + np.pi) % (2 * np.pi) - np.pi) < 0.01  # a face ray stays a ray in the image
