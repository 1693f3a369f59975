from pathlib import Path

import numpy as np
import pytest

from datasets.real_needles import needle_keypoints
from datasets.yolo_pose import PoseLabel, format_pose_line, parse_pose_line, read_label_file
from pipeline.errors import AnnotationFileError

WH = (640, 480)


def _label():
    kp = np.array([[100, 300], [200, 100], [300, 300], [200, 200], [250, 150]], float)
    return PoseLabel(
        class_id=0,
        box_xyxy=np.array([80.0, 80, 320, 320]),
        keypoints=kp,
        visibility=np.array([2, 1, 2, 2, 0]),
    )


def test_round_trip():
    line = format_pose_line(_label(), WH)
    back = parse_pose_line(line, WH)
    assert len(line.split()) == 20
    assert np.allclose(back.box_xyxy, _label().box_xyxy, atol=1e-3)
    assert np.allclose(back.keypoints[:4], _label().keypoints[:4], atol=1e-3)
    assert back.visibility.tolist() == [2, 1, 2, 2, 0]
    assert line.endswith("0 0 0")  # the unlabelled tip


@pytest.mark.parametrize(
    "line, match",
    [
        ("0 0.5 0.5 0.2 0.2", "expected 20 columns"),
        ("0 0.5 0.5 0.2 0.2" + " 0.1 0.1 2" * 4 + " nan 0.1 2", "non-finite"),
        ("0 0.5 0.5 0.2 0.2" + " 0.1 0.1 2" * 4 + " 1.5 0.1 2", r"\[0, 1\]"),
        ("0 0.5 0.5 0.2 0.2" + " 0.1 0.1 2" * 4 + " 0.1 0.1 7", "visibility"),
        ("x 0.5 0.5 0.2 0.2" + " 0.1 0.1 2" * 5, "not a number"),
    ],
)
def test_bad_lines_name_file_and_line(line, match, tmp_path):
    f = tmp_path / "a.txt"
    f.write_text(format_pose_line(_label(), WH) + "\n\n" + line + "\n")
    with pytest.raises(AnnotationFileError, match=match) as e:
        read_label_file(f, WH)
    assert f"{f}:3" in str(e.value)


def test_needle_polygon_to_center_and_tip():
    # A needle from (100, 100) (hub, 10 px wide) to (200, 100) (tip, 2 px wide).
    poly = np.array([[100, 95], [100, 105], [200, 101], [200, 99], [100, 95]], float)
    c, t = needle_keypoints(poly)
    assert np.allclose(c, [100, 100], atol=1) and np.allclose(t[0], 200, atol=1)
    with pytest.raises(AnnotationFileError):
        needle_keypoints(np.array([[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]]))


def _needle_label(centre, tip):
    from datasets.real_needles import BOX_HALF_NEEDLES
    from datasets.yolo_pose import PoseLabel

    c, t = np.asarray(centre, float), np.asarray(tip, float)
    half = BOX_HALF_NEEDLES * float(np.linalg.norm(t - c))
    kp = np.zeros((5, 2))
    kp[3], kp[4] = c, t
    box = np.array([c[0] - half, c[1] - half, c[0] + half, c[1] + half])
    return PoseLabel(class_id=0, box_xyxy=box, keypoints=kp, visibility=np.array([0, 0, 0, 2, 2]))


def test_real_needle_centres_move_to_where_the_marks_meet():
    """The polygons end where the needle leaves the hub: on the committed real
    photo the marks' centre is behind that base along the needle (the pivot), and
    where no dial is found the centre is written as not labelled, the tip kept."""
    import json
    from pathlib import Path

    from datasets.real_needles import pivot_from_marks, with_marks_pivots
    from pipeline.images import load_image

    samples = Path(__file__).resolve().parents[1] / "static" / "samples"
    truth = {t["image"]: t for t in json.loads((samples / "truth.json").read_text())}
    needle = truth["real-1.jpg"]["needles"][0]
    img = load_image(samples / "real-1.jpg")
    lbl = _needle_label(needle["center"], needle["tip"])
    pivot = pivot_from_marks(img, lbl)
    assert pivot is not None
    c, t = lbl.keypoints[3], lbl.keypoints[4]
    length = np.linalg.norm(t - c)
    u = (t - c) / length
    along, across = (pivot - c) @ u / length, abs((pivot - c) @ np.array([-u[1], u[0]])) / length
    assert -0.25 < along < -0.05 and across < 0.05
    (moved,), n = with_marks_pivots(img, [lbl])
    assert n == 1 and np.allclose(moved.keypoints[3], pivot) and moved.visibility[3] == 2
    (blank,), n = with_marks_pivots(np.full_like(img, 128), [lbl])
    assert n == 0 and blank.visibility[3] == 0 and blank.visibility[4] == 2
    assert np.allclose(blank.keypoints[4], t)
    # A source whose offset was measured: moved back by it instead.
    (shifted,), n = with_marks_pivots(np.full_like(img, 128), [lbl], "pressure-gauges-v2")
    assert n == 0 and shifted.visibility[3] == 2
    assert np.allclose(shifted.keypoints[3], c - 0.125 * (t - c))


def test_written_real_needles_carry_the_marks_pivot(tmp_path):
    """write_real_needles (what `gauge synth --real` uses) writes the moved centre;
    with pivots off, the polygon's own."""
    import json
    import shutil
    from pathlib import Path

    from datasets.real_needles import load_split
    from datasets.training import write_real_needles
    from datasets.yolo_pose import parse_pose_line

    samples = Path(__file__).resolve().parents[1] / "static" / "samples"
    needle = json.loads((samples / "truth.json").read_text())
    needle = next(t for t in needle if t["image"] == "real-1.jpg")["needles"][0]
    c, t = np.array(needle["center"]), np.array(needle["tip"])
    u = (t - c) / np.linalg.norm(t - c)
    n = np.array([-u[1], u[0]])
    poly = np.array([t, c + 4 * n, c + 4 * n - 1 * u, c - 4 * n - 1 * u, c - 4 * n]) / 416.0
    src = tmp_path / "src" / "train"
    (src / "images").mkdir(parents=True)
    (src / "labels").mkdir()
    shutil.copy(samples / "real-1.jpg", src / "images" / "a.jpg")
    (src / "labels" / "a.txt").write_text("0 " + " ".join(f"{v:.6f}" for v in poly.ravel()) + "\n")
    polygon_centre = load_split(tmp_path / "src", "train")[0].labels[0].keypoints[3]
    for pivots in (True, False):
        out = tmp_path / f"out-{pivots}"
        assert (
            write_real_needles(out, root=tmp_path / "src", split_map={"train": "train"}, pivots=pivots) == 1
        )
        (line,) = next((out / "labels" / "train").glob("*.txt")).read_text().splitlines()
        lbl = parse_pose_line(line, (416, 416))
        moved = np.linalg.norm(lbl.keypoints[3] - polygon_centre)
        assert lbl.visibility[3] == 2
        assert (moved > 5.0) if pivots else (moved < 0.5)


def test_a_fine_tunes_data_yaml_carries_its_sigmas_and_names_the_same_images(tmp_path):
    import yaml

    from datasets.training import FINETUNE_KPT_SIGMAS, data_yaml_text, with_kpt_sigmas

    ds = tmp_path / "ds"
    (ds / "images" / "train").mkdir(parents=True)
    text = data_yaml_text(ds, {0: "gauge"}).replace(f"path: {ds.resolve()}", "path: .")
    (ds / "data.yaml").write_text(text)
    out = with_kpt_sigmas(ds / "data.yaml", FINETUNE_KPT_SIGMAS, tmp_path / "run" / "data.yaml")
    data = yaml.safe_load(out.read_text())
    assert data["kpt_oks_sigmas"] == list(FINETUNE_KPT_SIGMAS)
    assert Path(data["path"]) == ds.resolve()  # relative to the yaml it came from, made absolute
    assert data["kpt_shape"] == [5, 3] and data["train"] == "images/train"
    with pytest.raises(ValueError, match="5 positive"):
        with_kpt_sigmas(ds / "data.yaml", (0.1, 0.1), tmp_path / "x.yaml")
    (tmp_path / "det.yaml").write_text("path: .\nnames: {0: a}\n")
    with pytest.raises(SystemExit, match="not a YOLO-pose"):
        with_kpt_sigmas(tmp_path / "det.yaml", FINETUNE_KPT_SIGMAS, tmp_path / "y.yaml")
