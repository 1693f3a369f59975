"""The by-eye labels of the real photos: reading them, carrying them to the
augmented copies, and putting them into the crop model's real pool."""

import dataclasses
import json

import cv2
import numpy as np
import pytest

from datasets.crop_pool import with_eye_labels
from datasets.eye_labels import copy_group, flip_between, load_eye_labels, read_eye_labels
from datasets.yolo_pose import PoseLabel
from pipeline.errors import AnnotationFileError


def test_the_bundled_labels_read_and_every_point_lies_in_its_photo():
    eye = read_eye_labels()
    assert len(eye) >= 300
    valid = [k for k in eye if "/valid/" in k]
    assert len(valid) >= 70
    for lab in eye.values():
        for p in (lab.start, lab.end, lab.centre, lab.tip):
            assert p is None or (0 <= p[0] <= 640 and 0 <= p[1] <= 640)
        assert lab.quality in ("clear", "unsure", "unreadable")
        assert lab.direction in ("cw", "ccw", None)
    # Tips by eye on the valid photos and (a later pass) on most train photos with a pivot.
    train = [lab for k, lab in eye.items() if "/train/" in k and lab.centre is not None]
    assert sum(lab.tip is not None for lab in train) >= 0.9 * len(train)


@pytest.mark.parametrize(
    "line, match",
    [
        ("not json", "not a label line"),
        ('{"start": [1, 2]}', "not a label line"),
        ('{"key": "a/valid/images/x.jpg", "start": [1]}', r"must be \[x, y\]"),
        ('{"key": "a/valid/images/x.jpg", "min": "zero"}', "not a number"),
    ],
)
def test_a_malformed_line_names_its_file_and_line(tmp_path, line, match):
    f = tmp_path / "eye.jsonl"
    f.write_text('{"key": "a/valid/images/ok.jpg", "quality": "clear"}\n' + line + "\n")
    with pytest.raises(AnnotationFileError, match=f"{f}:2: .*{match}"):
        read_eye_labels(f)


def test_a_copy_takes_the_labels_through_the_flip_of_its_needles(tmp_path):
    """Two copies of one photo, the second mirrored left-right: the flip is found from
    the needle labels and the marks follow it, the sweep's direction turned round."""
    src = tmp_path / "real" / "src" / "train"
    (src / "images").mkdir(parents=True)
    (src / "labels").mkdir()
    img = np.full((416, 416, 3), 200, np.uint8)
    poly = np.array([[200, 210], [200, 190], [300, 120], [302, 122]], float)  # hub at x 200, tip up right
    for name, p in (("g_jpg.rf.aaa", poly), ("g_jpg.rf.bbb", np.c_[416 - poly[:, 0], poly[:, 1]])):
        cv2.imwrite(str(src / "images" / f"{name}.jpg"), img)
        (src / "labels" / f"{name}.txt").write_text(
            "0 " + " ".join(f"{v / 416:.6f}" for v in p.ravel()) + "\n"
        )
    eye_file = tmp_path / "eye.jsonl"
    lab = {"key": "src/train/images/g_jpg.rf.aaa.jpg", "start": [120, 300], "end": [290, 310]}
    eye_file.write_text(
        json.dumps(lab | {"centre": [195, 200], "direction": "cw", "quality": "clear"}) + "\n"
    )
    eye = load_eye_labels(tmp_path / "real", eye_file)
    copy = eye["src/train/images/g_jpg.rf.bbb.jpg"]
    assert copy.flip == (True, False) and copy.direction == "ccw"
    assert np.allclose(copy.start, [416 - 120, 300]) and np.allclose(copy.centre, [416 - 195, 200])
    assert copy_group("src/train/images/g_jpg.rf.bbb.jpg") == "src/train/images/g_jpg"


def test_flip_between_finds_each_of_the_four_flips():
    a = [np.array([[100.0, 120.0], [180.0, 60.0]])]
    for fx in (False, True):
        for fy in (False, True):
            b = [np.array([[416 - x if fx else x, 416 - y if fy else y] for x, y in a[0]])]
            assert flip_between(a, b, (416, 416)) == (fx, fy, 0.0)


def test_the_pool_labels_take_the_marks_and_the_pivot_on_the_needle_about_it():
    lab = next(
        lab
        for lab in read_eye_labels().values()
        if lab.has_marks and lab.centre is not None and lab.direction == "cw"
    )
    kp = np.zeros((5, 2))
    kp[3], kp[4] = lab.centre + [3.0, 0.0], lab.centre + [60.0, -40.0]
    near = PoseLabel(0, np.array([0, 0, 416, 416.0]), kp, np.array([0, 0, 0, 2, 2]))
    far_kp = kp + [150.0, 0.0]
    far = PoseLabel(0, np.array([0, 0, 416, 416.0]), far_kp, np.array([0, 0, 0, 2, 2]))
    out_near, out_far = with_eye_labels([near, far], lab, (416, 416))
    assert np.allclose(out_near.keypoints[3], lab.centre) and np.allclose(out_near.keypoints[0], lab.start)
    assert out_near.visibility.tolist() == [2, 2, 2, 2, 2]
    # The mid mark halfway along the arc the way the scale runs, at the marks' radius.
    c, mid = lab.centre, out_near.keypoints[1]
    radius = np.mean([np.linalg.norm(lab.start - c), np.linalg.norm(lab.end - c)])
    assert np.linalg.norm(mid - c) == pytest.approx(radius)
    ang = [np.degrees(np.arctan2(q[1] - c[1], q[0] - c[0])) for q in (lab.start, mid, lab.end)]
    assert (ang[1] - ang[0]) % 360 == pytest.approx((ang[2] - ang[1]) % 360)  # clockwise, halfway
    undirected = with_eye_labels([near], dataclasses.replace(lab, direction=None), (416, 416))[0]
    assert undirected.visibility.tolist() == [2, 0, 2, 2, 2]  # no direction: the mid stays masked
    assert out_far is far  # another needle: not this dial's pivot
    assert with_eye_labels([near], None, (416, 416))[0] is near
    # A tip by eye on this needle's end replaces the sources'; one on the far side does not.
    longer = kp[4] + [10.0, -7.0]  # 17 % of the 72 px needle further out
    moved = with_eye_labels([near], dataclasses.replace(lab, tip=longer), (416, 416))[0]
    assert np.allclose(moved.keypoints[4], longer) and moved.visibility[4] == 2
    tail = 2 * kp[3] - kp[4]  # the counterweight's end
    kept = with_eye_labels([near], dataclasses.replace(lab, tip=tail), (416, 416))[0]
    assert np.allclose(kept.keypoints[4], kp[4])
