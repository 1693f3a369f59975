"""The onnxruntime detector against Ultralytics' own predictions on the same exports
(tests/fixtures/build_detector_fixture.py made both)."""

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.detector import PoseModel, letterbox_image, letterbox_params, nms_xyxy
from pipeline.errors import ModelFileError
from pipeline.images import load_image

FIX = Path(__file__).parent / "fixtures" / "detector"
PRED = json.loads((FIX / "ultralytics_predictions.json").read_text())
CASES = [(key, name) for key, per_image in PRED["predictions"].items() for name in per_image]


@pytest.fixture(scope="module")
def models():
    return {name: PoseModel(FIX / name, threads=1) for name in ("tiny-pose.onnx", "tiny-pose-e2e.onnx")}


@pytest.mark.parametrize("key, image", CASES)
def test_matches_ultralytics_to_a_hundredth_of_a_pixel(models, key, image):
    onnx_name, conf = key.split("@")
    expected = PRED["predictions"][key][image]
    dets = models[onnx_name].predict(load_image(FIX / "images" / image), conf=float(conf), iou=PRED["iou"])
    assert len(dets) == len(expected["scores"])
    if not dets:
        return
    boxes = np.array([d.box_xyxy for d in dets])
    kpts = np.array([d.keypoints_xy for d in dets])
    assert np.abs(boxes - np.array(expected["boxes_xyxy"])).max() < 0.01
    assert np.abs(kpts - np.array(expected["keypoints_xy"])).max() < 0.01
    assert np.abs(np.array([d.score for d in dets]) - expected["scores"]).max() < 1e-4
    assert (
        np.abs(np.array([d.keypoints_conf for d in dets]) - np.array(expected["keypoints_conf"])).max() < 1e-4
    )
    assert [d.class_name for d in dets] == ["gauge"] * len(dets)


def test_metadata_is_read(models):
    m = models["tiny-pose.onnx"]
    assert m.input_hw == (160, 160) and m.names == {0: "gauge"} and not m.end_to_end
    assert models["tiny-pose-e2e.onnx"].end_to_end


def test_detection_gives_skeleton_with_confidences(models):
    det = models["tiny-pose.onnx"].predict(load_image(FIX / "images" / "scene1.png"))[0]
    sk = det.skeleton()
    assert np.allclose(sk.xy(), det.keypoints_xy)
    assert all(p.confidence is not None for p in sk.points())
    assert set(det.to_json()) >= {"box_xyxy", "score", "keypoints"}


@pytest.mark.parametrize("hw", [(217, 300), (400, 123), (160, 160), (1, 1000)])
def test_letterbox_geometry(hw):
    img = np.zeros((*hw, 3), np.uint8)
    out, lb = letterbox_image(img, (160, 160))
    assert out.shape == (160, 160, 3)
    # A source corner maps into the padded frame and back exactly.
    src = np.array([[0.0, 0.0], [hw[1], hw[0]]])
    fwd = src * np.array(lb.gain_xy) + np.array(lb.pad_xy)
    assert np.allclose(lb.to_source(fwd, (hw[1], hw[0])), src)
    assert letterbox_params(hw, (160, 160)) == lb


def test_nms_suppresses_overlaps():
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30]], float)
    keep = nms_xyxy(boxes, np.array([0.9, 0.8, 0.7]), 0.5)
    assert keep.tolist() == [0, 2]


@pytest.mark.parametrize(
    "name, match",
    [
        ("missing.onnx", "model file not found"),
        ("bad-kpt-shape.onnx", r"kpt_shape must be \[5, 3\], got \[17, 3\]"),
        ("no-metadata.onnx", "ONNX metadata has no 'kpt_shape'"),
        ("wrong-output.onnx", "output shape"),
        ("bad-literal.onnx", "not a Python literal"),
    ],
)
def test_bad_model_files(name, match):
    with pytest.raises(ModelFileError, match=match):
        PoseModel(FIX / name)


def test_not_an_onnx_file(tmp_path):
    p = tmp_path / "model.onnx"
    p.write_bytes(b"this is not a protobuf")
    with pytest.raises(ModelFileError, match="not a loadable ONNX model"):
        PoseModel(p)


def test_two_pass_keeps_first_pass_when_gauges_are_large(models):
    m = models["tiny-pose.onnx"]
    img = load_image(FIX / "images" / "scene1.png")
    one = m.predict(img)
    two = m.predict_two_pass(img, refine_below=0.0)
    assert [d.score for d in one] == [d.score for d in two]


def test_two_pass_maps_crop_detections_back_into_the_image(models):
    m = models["tiny-pose.onnx"]
    img = load_image(FIX / "images" / "scene1.png")
    canvas = np.full((825, 1100, 3), 114, np.uint8)
    canvas[100:580, 150:790] = img
    two = m.predict_two_pass(canvas, conf=0.05, refine_below=1.0)
    assert two
    for d in two:
        x0, y0, x1, y1 = d.box_xyxy
        assert 0 <= x0 < x1 <= 1100 and 0 <= y0 < y1 <= 825
        # The gauge is inside the pasted region: so must its refined box centre be.
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        assert 150 <= cx <= 790 and 100 <= cy <= 580


def test_running_the_model_writes_no_telemetry(tmp_path):
    """Issue 21.11: onnxruntime kept a device id and telemetry events under ~/.cache/Microsoft."""
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "HOME": str(tmp_path)}
    env.pop("ORT_DISABLE_TELEMETRY", None)
    proc = subprocess.run(
        [sys.executable, "-m", "labeler.cli", "read", "static/samples/real-0.jpg"],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert not (tmp_path / ".cache" / "Microsoft").exists()
