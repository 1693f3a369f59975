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
