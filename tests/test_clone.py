"""One-photo onboarding: a clean face from a labelled photo, and clones with exact labels."""

import numpy as np
import pytest

from datasets.clone import FRAME_SIZE_PX, FaceError, clone_face, clone_source, extract_face, position_angle
from datasets.scene import SceneParams, render_scene
from datasets.synthetic import (
    face_px_to_units,
    face_to_image_homography,
    place_face,
    random_style,
    render_face,
)
from pipeline.geometry import warp_points
from pipeline.reader import read_skeleton
from pipeline.schema import DialLayout, GaugeSpec, Skeleton

SPEC = GaugeSpec(name="new", unit="bar", min_value=0, max_value=16, layout=DialLayout.symmetric(270))


def _photo(style, position, *, pitch=25.0, yaw=-15.0, needle=True):
    """A rendered dial under a known camera on a plain background, with its labels."""
    face = render_face(
        layout=SPEC.layout, position=position, spec=SPEC, size_px=512, style=style, draw_needle=needle
    )
    H = face_to_image_homography(
        face, image_wh=(800, 600), radius_px=170, focal_px=1400, pitch_deg=pitch, yaw_deg=yaw, roll_deg=8.0
    )
    bg = np.full((600, 800, 3), (90, 110, 100), np.uint8)
    img, kp = place_face(face, H, bg)
    return img, kp, face, H


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_extracted_face_matches_the_needle_free_render(seed):
    rng = np.random.default_rng(seed)
    style = random_style(rng, "heldout")
    img, kp, *_ = _photo(style, 0.3)
    bare, *_ = _photo(style, 0.3, needle=False)
    cf = extract_face(img, kp, SPEC)
    assert cf.method == "layout"
    # The needle-free photo in the same frame is what the clean face should be.
    import cv2

    from datasets.clone import TO_FACE

    r = read_skeleton(Skeleton.from_xy(kp), SPEC, image=img)
    want = cv2.warpPerspective(bare, TO_FACE @ np.asarray(r.homography), (FRAME_SIZE_PX, FRAME_SIZE_PX))
    inside = cf.alpha > 0.99
    needle = (cf.sprite_alpha > 0.5) & inside
    assert needle.sum() > 150  # the needle was found and cut out
    err_clean = np.abs(cf.clean.astype(int) - want.astype(int)).max(axis=2)
    err_orig = np.abs(cf.original.astype(int) - want.astype(int)).max(axis=2)
    assert np.median(err_clean[inside]) < 6
    # Where the needle was, the clean face is much closer to the needle-free dial than the photo.
    assert err_clean[needle].mean() < 0.4 * err_orig[needle].mean()
    # Housing radius within 8 % of the drawn bezel (0.49 of the 512 px face, tick arc 0.38).
    assert cf.face_radius_px / 200 == pytest.approx(0.49 / 0.38, rel=0.08)


@pytest.mark.parametrize("position", [0.0, 0.37, 0.81, 1.0])
def test_clone_labels_are_exact(position):
    style = random_style(np.random.default_rng(4), "heldout")
    img, kp, *_ = _photo(style, 0.62)
    cf = extract_face(img, kp, SPEC)
    f = clone_face(cf, position)
    assert f.image.shape == (FRAME_SIZE_PX, FRAME_SIZE_PX, 3)
    # Read from the labels alone, the clone says its own value...
    r = read_skeleton(Skeleton.from_xy(f.keypoints), SPEC)
    assert r.ok and r.position == pytest.approx(position, abs=1e-6)
    # ... and the needle found in the image is where the tip label says (within 0.2°).
    r = read_skeleton(Skeleton.from_xy(f.keypoints), SPEC, image=f.image)
    assert r.ok and r.needle_source == "refined", r.message
    assert r.position == pytest.approx(position, abs=0.2 / 270)
    ang = np.degrees(np.arctan2(*(f.keypoints[4] - f.keypoints[3]) * [1, -1]))
    assert abs(((ang - position_angle(cf, position)) + 180) % 360 - 180) < 0.5


def test_clone_scenes_carry_exact_labels():
    style = random_style(np.random.default_rng(5), "heldout")
    img, kp, *_ = _photo(style, 0.5)
    cf = extract_face(img, kp, SPEC)
    scene = render_scene(np.random.default_rng(0), SceneParams(max_tilt_deg=50), faces=clone_source([cf]))
    assert scene.gauges
    for g in scene.gauges:
        assert g.style_family == "clone"
        face = clone_face(cf, g.position)
        to_image = g.face_to_image @ face_px_to_units(face)
        np.testing.assert_allclose(warp_points(to_image, face.keypoints), g.keypoints, atol=1e-6)
        assert g.value == pytest.approx(16 * g.position)


def test_a_skeleton_that_does_not_read_gives_a_clear_error():
    style = random_style(np.random.default_rng(6), "train")
    img, kp, *_ = _photo(style, 0.5)
    swapped = kp[[2, 1, 0, 3, 4]]
    with pytest.raises(FaceError, match=r"does not read.*direction_mismatch"):
        extract_face(img, swapped, SPEC)
    with pytest.raises(FaceError, match="five keypoints"):
        extract_face(img, np.full((5, 2), np.nan), SPEC)
    collinear = kp.copy()
    collinear[1] = (kp[0] + kp[2]) / 2
    with pytest.raises(FaceError, match="does not read"):
        extract_face(img, collinear, SPEC)


def test_clone_command_on_the_demo_workspace(tmp_path):
    from conftest import run_gauge

    from datasets.store import Workspace
    from datasets.yolo_pose import read_label_file
    from labeler.demo import open_demo_workspace

    root = open_demo_workspace(tmp_path)
    with Workspace(root) as ws:
        # One labelled gauge with a broken skeleton: reported, the others still used.
        inst = ws.instances()[0]
        bad = inst.keypoints.copy()
        bad[[0, 2]] = bad[[2, 0]]
        ws.save_instance(inst.image_id, bad, instance_id=inst.id, gauge_type_id=inst.gauge_type_id)
        ws.add_gauge_type(GaugeSpec(name="unlabelled", min_value=0, max_value=1))
    out = tmp_path / "clones"
    r = run_gauge("clone", root, out, "--type", "Boiler pressure", "--n", 12, "--synthetic", 2)
    assert r.returncode == 0, r.stderr
    assert f"no face from image {inst.image_id}" in r.stdout and "direction_mismatch" in r.stdout
    assert "clone_train 11, clone_val 1, synthetic 2, photos 2" in r.stdout
    assert (out / "data.yaml").is_file() and (out / "preview.jpg").is_file()
    labels = sorted((out / "labels" / "train").glob("clone_*.txt"))
    assert len(labels) == 11
    for f in labels:
        for lbl in read_label_file(f, (640, 480)):
            assert lbl.class_id == 0
    r = run_gauge("clone", root, tmp_path / "none", "--type", "unlabelled", "--n", 5)
    assert r.returncode == 1 and "no face to clone" in r.stderr
    r = run_gauge("clone", root, tmp_path / "none", "--type", "Steam", "--n", 5)
    assert r.returncode == 2 and "no gauge type named 'Steam'" in r.stderr


def test_augmented_clones_keep_labels_inside_the_image(tmp_path):
    from datasets.training import write_synthetic
    from datasets.yolo_pose import read_label_file

    style = random_style(np.random.default_rng(7), "heldout")
    img, kp, *_ = _photo(style, 0.5)
    src = clone_source([extract_face(img, kp, SPEC)])
    write_synthetic(
        tmp_path, n=6, seed=3, split="train", faces=src, prefix="clone", augment_prob=1.0, progress=None
    )
    plain = tmp_path / "plain"
    write_synthetic(plain, n=6, seed=3, split="train", faces=src, prefix="clone", progress=None)
    changed = 0
    for f in sorted((tmp_path / "labels" / "train").glob("*.txt")):
        import cv2

        im = cv2.imread(str(tmp_path / "images" / "train" / f"{f.stem}.jpg"))
        h, w = im.shape[:2]
        for lbl in read_label_file(f, (w, h)):
            seen = lbl.visibility > 0
            assert np.all(lbl.keypoints[seen] >= 0) and np.all(lbl.keypoints[seen] <= [w, h])
        changed += f.read_text() != (plain / "labels" / "train" / f.name).read_text()
    assert changed >= 4  # the recipe moved the points of (nearly) every scene
