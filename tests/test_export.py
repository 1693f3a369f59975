"""Export / import round trip, split by source image, bad label files."""

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import run_gauge

from datasets.export import assign_splits, export_workspace, import_labels
from datasets.store import Workspace
from labeler.demo import open_demo_workspace
from pipeline.errors import AnnotationFileError

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def demo(tmp_path):
    root = open_demo_workspace(tmp_path / "home")
    with Workspace(root) as ws:
        # Label the other demo images too, one point occluded, one not labelled.
        for img in ws.images():
            if not ws.instances(img.id):
                kp = np.array([[100, 500, 2], [480, 120, 1], [860, 500, 2], [480, 360, 2], [0, 0, 0]], float)
                ws.save_instance(img.id, kp)
    return root


def _normalized(ws):
    out = {}
    for inst in ws.instances():
        img = ws.image(inst.image_id)
        k = inst.keypoints.copy()
        k[:, 0] /= img.width
        k[:, 1] /= img.height
        out.setdefault(img.sha256, []).append(k)
    return out


@pytest.mark.parametrize("fmt", ["yolo-pose", "coco"])
def test_export_then_import_reproduces_every_keypoint(demo, tmp_path, fmt):
    with Workspace(demo) as ws:
        counts = export_workspace(ws, tmp_path / "out", fmt=fmt, split=(0.5, 0.25, 0.25), seed=1)
        before = _normalized(ws)
    assert sum(counts.values()) == 6
    if fmt == "yolo-pose":
        data = (tmp_path / "out" / "data.yaml").read_text()
        assert (
            "kpt_shape: [5, 3]" in data and "flip_idx: [2, 1, 0, 3, 4]" in data and "Boiler pressure" in data
        )
    with Workspace(tmp_path / "again") as ws2:
        added = import_labels(ws2, tmp_path / "out")
        after = _normalized(ws2)
    assert added["instances"] == 6
    # Images are re-encoded upright, so match by position in sorted order of keypoints.
    a = sorted(np.concatenate([np.concatenate(v) for v in before.values()]).tolist())
    b = sorted(np.concatenate([np.concatenate(v) for v in after.values()]).tolist())
    a, b = np.array(a), np.array(b)
    labelled = a[:, 2] > 0
    assert np.array_equal(a[:, 2], b[:, 2])
    assert np.abs(a[labelled, :2] - b[labelled, :2]).max() < 1e-6


def test_augmented_copies_stay_in_their_split(demo, tmp_path):
    with Workspace(demo) as ws:
        counts = export_workspace(ws, tmp_path / "out", augment_n=2, split=(0.5, 0.5, 0.0), seed=3)
    assert counts["test"] == 0 and counts["train"] % 3 == 0 and counts["train"] // 3 + counts["val"] == 6
    stems = {
        s: {p.stem.split("_aug")[0] for p in (tmp_path / "out" / "images" / s).glob("*.jpg")}
        for s in ("train", "val")
    }
    assert not stems["train"] & stems["val"]
    aug = list((tmp_path / "out" / "labels" / "train").glob("*_aug*.txt"))
    assert len(aug) == 2 * counts["train"] // 3 and all(len(p.read_text().split()) % 20 == 0 for p in aug)


def test_split_fractions_are_checked():
    assert set(assign_splits({1: "a", 2: "b", 3: "c", 4: "d"}, (1.0, 0.0, 0.0), 0).values()) == {"train"}
    with pytest.raises(ValueError, match="sum"):
        assign_splits({1: "a"}, (0.5, 0.5, 0.5), 0)


def test_an_images_split_never_moves_when_images_are_added():
    """Issue 21.5: the split depends on the image's content only."""
    shas = {i: f"{i:064x}" for i in range(200)}
    before = assign_splits(shas, (0.7, 0.15, 0.15), 0)
    after = assign_splits({**shas, **{i: f"{i:064x}" for i in range(200, 400)}}, (0.7, 0.15, 0.15), 0)
    assert all(after[i] == before[i] for i in shas)
    share = sum(v == "train" for v in after.values()) / len(after)
    assert 0.6 < share < 0.8


def _split_of_stems(out):
    return {p.stem.split("_aug")[0]: p.parent.name for p in (out / "images").rglob("*.jpg")}


def test_exporting_again_into_the_same_folder_leaves_no_old_files(demo, tmp_path):
    out = tmp_path / "out"
    with Workspace(demo) as ws:
        export_workspace(ws, out, split=(0.5, 0.25, 0.25), seed=1, augment_n=1)
        first = _split_of_stems(out)
        export_workspace(ws, out, split=(0.5, 0.25, 0.25), seed=2)
        second = _split_of_stems(out)
    assert set(first) == set(second)
    # Every image in exactly one split, no augmented copy of the first export left.
    names = [p.name for p in (out / "images").rglob("*.jpg")]
    assert len(names) == len(set(names)) == 6 and not [n for n in names if "_aug" in n]
    assert json.loads((out / "gauge-export.json").read_text())["complete"] is True
    rows = (out / "file_names.csv").read_text().splitlines()
    assert rows[0] == "file,split,original_file,sha256" and len(rows) == 7 and "boiler-" in rows[1]


def test_export_refuses_the_root_the_workspace_and_foreign_folders(demo, tmp_path):
    from datasets.export import ExportFolderError

    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "holiday.jpg").write_bytes(b"x")
    with Workspace(demo) as ws:
        for bad, why in (
            (Path("/"), "root"),
            (demo, "holds the workspace"),
            (demo / "images", "inside the workspace"),
            (demo / "exports", "inside the workspace"),
            (demo.parent, "holds the workspace"),
            (foreign, "not an earlier export"),
        ):
            with pytest.raises(ExportFolderError, match=why):
                export_workspace(ws, bad, split=(1.0, 0.0, 0.0))
        assert (foreign / "holiday.jpg").read_bytes() == b"x"
        counts = export_workspace(ws, demo / "exports" / "set-1", split=(1.0, 0.0, 0.0))
        assert counts["train"] == 6
    proc = run_gauge("export", demo, "/")
    assert proc.returncode == 2 and "root" in proc.stderr


@pytest.mark.parametrize(
    "bad, match",
    [
        ("0 0.5 0.5 0.2 0.2 0.1 0.1 2", "expected 20 columns"),
        ("0 0.5 0.5 0.2 0.2" + " nan 0.1 2" + " 0.1 0.1 2" * 4, "non-finite"),
        ("0 0.5 0.5 0.2 0.2" + " 1.7 0.1 2" + " 0.1 0.1 2" * 4, "outside the image"),
    ],
)
def test_bad_label_files_name_file_and_line(demo, tmp_path, bad, match):
    with Workspace(demo) as ws:
        export_workspace(ws, tmp_path / "out", split=(1.0, 0.0, 0.0))
    label = sorted((tmp_path / "out" / "labels" / "train").glob("*.txt"))[0]
    label.write_text(label.read_text() + bad + "\n")
    with Workspace(tmp_path / "again") as ws2, pytest.raises(AnnotationFileError, match=match) as e:
        import_labels(ws2, tmp_path / "out")
    assert f"{label}:2" in str(e.value)


def test_coco_paths_cannot_escape(tmp_path):
    (tmp_path / "set" / "annotations").mkdir(parents=True)
    (tmp_path / "set" / "annotations" / "train.json").write_text(
        json.dumps(
            {
                "images": [{"id": 1, "file_name": "../../etc/passwd", "width": 1, "height": 1}],
                "annotations": [{"id": 1, "image_id": 1, "bbox": [0, 0, 1, 1], "keypoints": [0] * 15}],
            }
        )
    )
    with Workspace(tmp_path / "ws") as ws, pytest.raises(AnnotationFileError, match="outside"):
        import_labels(ws, tmp_path / "set")


def test_export_and_import_commands(demo, tmp_path):
    out = tmp_path / "cli-out"
    proc = run_gauge("export", demo, out, "--augment", 1)
    assert proc.returncode == 0, proc.stderr
    assert "export:" in proc.stderr and (out / "data.yaml").is_file()
    proc = run_gauge("import-labels", tmp_path / "ws2", out)
    assert proc.returncode == 0, proc.stderr
    assert "imported" in proc.stdout


def test_unconfirmed_model_proposals_are_left_out_unless_asked(tmp_path):
    root = open_demo_workspace(tmp_path / "home")
    with Workspace(root) as ws:
        bare = next(img for img in ws.images() if not ws.instances(img.id))
        kp = np.array([[100, 500, 2], [480, 120, 2], [860, 500, 2], [480, 360, 2], [600, 300, 2]], float)
        ws.save_instance(bare.id, kp, source="model", unverified=(0, 1, 2, 3, 4))
        n_verified = len({i.image_id for i in ws.instances() if i.verified})
        counts = export_workspace(ws, tmp_path / "a", split=(1.0, 0.0, 0.0))
        assert counts["train"] == n_verified
        assert not (tmp_path / "a" / "labels" / "train" / f"{bare.sha256[:16]}.txt").exists()
        counts = export_workspace(ws, tmp_path / "b", split=(1.0, 0.0, 0.0), include_unverified=True)
        assert counts["train"] == n_verified + 1
    proc = run_gauge("export", root, tmp_path / "c", "--split", "1,0,0", "--include-unverified")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "c" / "labels" / "train" / f"{bare.sha256[:16]}.txt").exists()


def test_importing_a_folder_twice_matches_instead_of_duplicating_and_keeps_types(demo, tmp_path):
    from pipeline.schema import GaugeSpec

    with Workspace(demo) as ws:
        export_workspace(ws, tmp_path / "out", split=(1.0, 0.0, 0.0))
        n = len(ws.instances())
    with Workspace(tmp_path / "again") as ws2:
        tid = ws2.add_gauge_type(GaugeSpec(name="Boiler pressure", min_value=0, max_value=16))
        first = import_labels(ws2, tmp_path / "out")
        second = import_labels(ws2, tmp_path / "out")
        assert first["instances"] == n and second["instances"] == 0 and second["matched"] == n
        assert len(ws2.instances()) == n
        # The demo's typed gauges come back with their type, by name.
        assert any(i.gauge_type_id == tid for i in ws2.instances())


def test_a_bad_file_midway_imports_nothing(demo, tmp_path):
    with Workspace(demo) as ws:
        export_workspace(ws, tmp_path / "out", split=(1.0, 0.0, 0.0))
    labels = sorted((tmp_path / "out" / "labels" / "train").glob("*.txt"))
    labels[-1].write_text("0 0.5 0.5\n")
    with Workspace(tmp_path / "again") as ws2:
        with pytest.raises(AnnotationFileError, match="expected 20 columns"):
            import_labels(ws2, tmp_path / "out")
        assert ws2.instances() == [] and ws2.images() == []


def test_a_huge_label_file_is_refused_quickly(demo, tmp_path):
    with Workspace(demo) as ws:
        export_workspace(ws, tmp_path / "out", split=(1.0, 0.0, 0.0))
    label = sorted((tmp_path / "out" / "labels" / "train").glob("*.txt"))[0]
    line = label.read_text().splitlines()[0] + "\n"
    label.write_text(line * 400_000)
    with Workspace(tmp_path / "again") as ws2, pytest.raises(AnnotationFileError, match="more than 100"):
        import_labels(ws2, tmp_path / "out")


def test_a_zero_byte_image_is_a_clear_error(demo, tmp_path):
    with Workspace(demo) as ws:
        export_workspace(ws, tmp_path / "out", split=(1.0, 0.0, 0.0))
    sorted((tmp_path / "out" / "images" / "train").glob("*.jpg"))[0].write_bytes(b"")
    with Workspace(tmp_path / "again") as ws2, pytest.raises(AnnotationFileError, match="cannot be read"):
        import_labels(ws2, tmp_path / "out")


def _coco(tmp_path, mutate):
    """A one-gauge COCO set with ``mutate(data)`` applied."""
    import cv2

    root = tmp_path / "coco"
    (root / "annotations").mkdir(parents=True)
    (root / "images").mkdir()
    cv2.imwrite(str(root / "images" / "a.jpg"), np.full((100, 120, 3), 128, np.uint8))
    data = {
        "images": [{"id": 1, "file_name": "images/a.jpg", "width": 120, "height": 100}],
        "annotations": [
            {
                "id": 7,
                "image_id": 1,
                "category_id": 0,
                "bbox": [10, 10, 80, 80],
                "keypoints": [20, 60, 2, 50, 20, 2, 80, 60, 2, 50, 50, 2, 60, 30, 2],
            }
        ],
        "categories": [{"id": 0, "name": "gauge"}],
    }
    mutate(data)
    (root / "annotations" / "train.json").write_text(json.dumps(data))
    return root


def _ann(**kw):
    return lambda d: d["annotations"][0].update(kw)


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (_ann(bbox=[float("nan"), 0, 10, 10]), "finite"),
        (_ann(keypoints=[20, 60, 7] + [50, 20, 2] * 4), "visibility must be 0, 1 or 2"),
        (_ann(keypoints=[-5000, 60, 2] + [50, 20, 2] * 4), "outside the 120 x 100 image"),
        (lambda d: d["annotations"][0].pop("bbox"), "bbox must be 4 numbers"),
        (_ann(image_id=99), "image_id 99 is not in 'images'"),
        (_ann(keypoints=[1] * 14), "15 numbers"),
        (_ann(keypoints=None), "15 numbers"),
        (_ann(keypoints=["1"] * 15), "15 numbers"),
        (lambda d: d["images"][0].update(file_name=5), "string 'file_name'"),
        (lambda d: d["images"][0].update(file_name="images/missing.jpg"), "not found"),
        (_ann(bbox=[0, 0, 0, 10]), "positive"),
    ],
)
def test_bad_coco_values_are_refused_with_the_annotation_named(tmp_path, mutate, match):
    root = _coco(tmp_path, mutate)
    with Workspace(tmp_path / "ws") as ws:
        with pytest.raises(AnnotationFileError, match=match):
            import_labels(ws, root)
        assert ws.instances() == []


def test_deeply_nested_coco_json_is_an_error_not_a_crash(tmp_path):
    root = _coco(tmp_path, lambda d: None)
    (root / "annotations" / "train.json").write_text("[" * 100_000 + "]" * 100_000)
    with Workspace(tmp_path / "ws") as ws, pytest.raises(AnnotationFileError, match="not a COCO"):
        import_labels(ws, root)


def test_a_good_coco_set_imports(tmp_path):
    root = _coco(tmp_path, lambda d: None)
    with Workspace(tmp_path / "ws") as ws:
        assert import_labels(ws, root)["instances"] == 1
        (inst,) = ws.instances()
        assert inst.keypoints[3].tolist() == [50, 50, 2] and inst.gauge_type_id is None


def _boxes(out: Path) -> list[list[float]]:
    rows = []
    for f in sorted((out / "labels").rglob("*.txt")):
        rows += [[float(v) for v in line.split()[1:5]] for line in f.read_text().splitlines()]
    return rows


def test_boxes_come_from_the_tick_arc_ellipse_with_the_chosen_housing_margin(tmp_path):
    """Issue 18 §2: on a tilted synthetic dial the derived box fits the true gauge box
    (IoU > 0.85) where the keypoints' bounds do not; the export's --box-margin grows
    the derived boxes and leaves boxes drawn by hand as they were."""
    from datasets.scene import SceneParams, render_scene
    from pipeline.layout import derive_box, points_box

    tilted = None
    for i in range(40):
        sc = render_scene(np.random.default_rng([4242, i]), SceneParams(max_tilt_deg=70))
        tilted = next((g for g in sc.gauges if np.all(g.visibility > 0) and g.camera["tilt_deg"] > 45), None)
        if tilted is not None:
            break
    h, w = sc.image.shape[:2]
    image = (w, h)
    kp = np.column_stack([tilted.keypoints, np.full(5, 2.0)])

    def iou(a, b):
        iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
        ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
        return iw * ih / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - iw * ih)

    assert iou(derive_box(kp, image), tilted.box_xyxy) > 0.85
    assert iou(derive_box(kp, image), tilted.box_xyxy) > iou(points_box(kp, image), tilted.box_xyxy) + 0.05
    no_mid = kp.copy()
    no_mid[1, 2] = 0
    assert np.array_equal(derive_box(no_mid, image), points_box(no_mid, image))

    root = open_demo_workspace(tmp_path / "home")
    with Workspace(root) as ws:
        first = ws.instances()[0]
        hand = np.array([10.0, 20.0, 300.0, 330.0])
        ws.save_instance(first.image_id, first.keypoints, box_xyxy=hand, instance_id=first.id)
        other = next(i for i in ws.images() if i.id != first.image_id)
        ws.save_instance(other.id, first.keypoints)
        wide, tight = tmp_path / "wide", tmp_path / "tight"
        export_workspace(ws, wide, box_margin=0.6, split=(1, 0, 0))
        export_workspace(ws, tight, box_margin=0.1, split=(1, 0, 0))
        img = ws.image(first.image_id)
    hand_norm = [(hand[0] + hand[2]) / 2 / img.width, (hand[1] + hand[3]) / 2 / img.height]
    hand_norm += [(hand[2] - hand[0]) / img.width, (hand[3] - hand[1]) / img.height]
    b_wide, b_tight = _boxes(wide), _boxes(tight)
    kept = [b for b in b_wide if np.allclose(b, hand_norm, atol=1e-5)]
    assert len(kept) == 1 and kept[0] in b_tight
    derived = [(a, b) for a, b in zip(b_wide, b_tight, strict=True) if a != kept[0]]
    assert derived and all(a[2] > b[2] * 1.2 and a[3] > b[3] * 1.2 for a, b in derived)
    rc = run_gauge("export", root, tmp_path / "bad", "--box-margin", "-1")
    assert rc.returncode == 2 and "box margin" in rc.stderr


@pytest.mark.parametrize(
    "kp",
    [
        [[50, 50, 2]] * 5,  # every point on one pixel
        [[10, 10, 2], [20, 20, 2], [30, 30, 2], [40, 40, 2], [45, 45, 2]],  # all on a line
        [[10, 10, 2], [50, 5, 2], [90, 10, 2], [50, 60, 2], [np.nan, 0, 0]],
    ],
)
def test_degenerate_keypoints_still_give_a_box_inside_the_image(kp):
    from pipeline.layout import derive_box

    image = (100, 80)
    box = derive_box(np.array(kp, float), image)
    assert np.all(np.isfinite(box)) and 0 <= box[0] <= box[2] <= 100 and 0 <= box[1] <= box[3] <= 80
