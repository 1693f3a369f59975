"""Keypoint detector runtime: an Ultralytics YOLO-pose ONNX export run with onnxruntime.

This is the only module that imports onnxruntime (and only when a model is
loaded).  Pre- and post-processing reproduce Ultralytics' own predictor
(``ultralytics/data/augment.py: LetterBox``, ``utils/nms.py``, ``utils/ops.py:
scale_boxes / scale_coords``) so that boxes and keypoints agree with it:

- letterbox: r = min(S_h/h, S_w/w); new size (round(w r), round(h r)); padding
  split with ``round(d/2 ∓ 0.1)``; fill 114; BGR→RGB, /255, NCHW float32;
- back-mapping with per-axis gains new_w / w and new_h / h, then clipping to the
  image;
- two output layouts: raw ``(1, 4 + nc + 3K, A)`` (xywh, class scores, then K ×
  (x, y, visibility), all in letterboxed pixels, scores already sigmoid) with
  class-aware NMS here; and end-to-end ``(1, N, 6 + 3K)`` (x1, y1, x2, y2,
  score, class, keypoints) filtered by score only.
"""

from __future__ import annotations

import ast
import os
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from .config import DEFAULT_NEEDLE_MODEL, DETECTION_CONF, NMS_IOU
from .crop import (
    crop_affine,
    crop_to_image_xy,
    crops_pixels,
    crops_to_input,
    marks_from_heatmaps,
    needle_tip_from_mask,
)
from .errors import GeometryError, ModelFileError, require_kind
from .schema import KEYPOINT_NAMES, Skeleton, Visibility
from .strip import NeedleStripModel

LETTERBOX_FILL = 114
MAX_WH = 7680
"""Ultralytics' per-class box offset for class-aware NMS."""


@dataclass(frozen=True)
class Letterbox:
    """Parameters of one letterbox transform (source image -> model input)."""

    input_hw: tuple[int, int]
    new_wh: tuple[int, int]
    pad_xy: tuple[int, int]
    gain_xy: tuple[float, float]

    def to_source(self, xy: np.ndarray, image_wh: tuple[int, int]) -> np.ndarray:
        """Map (..., 2) letterboxed pixel coordinates back to the source image, clipped."""
        out = np.array(xy, dtype=np.float64, copy=True)
        out[..., 0] = (out[..., 0] - self.pad_xy[0]) / self.gain_xy[0]
        out[..., 1] = (out[..., 1] - self.pad_xy[1]) / self.gain_xy[1]
        out[..., 0] = out[..., 0].clip(0, image_wh[0])
        out[..., 1] = out[..., 1].clip(0, image_wh[1])
        return out


def letterbox_params(image_hw: tuple[int, int], input_hw: tuple[int, int]) -> Letterbox:
    h, w = image_hw
    r = min(input_hw[0] / h, input_hw[1] / w)
    new_w, new_h = max(round(w * r), 1), max(round(h * r), 1)
    dw, dh = (input_hw[1] - new_w) / 2, (input_hw[0] - new_h) / 2
    return Letterbox(
        input_hw=input_hw,
        new_wh=(new_w, new_h),
        pad_xy=(round(dw - 0.1), round(dh - 0.1)),
        gain_xy=(new_w / w, new_h / h),
    )


def letterbox_image(image: np.ndarray, input_hw: tuple[int, int]) -> tuple[np.ndarray, Letterbox]:
    """Resize and pad a BGR image (H, W, 3) exactly as Ultralytics' LetterBox(auto=False)."""
    lb = letterbox_params(image.shape[:2], input_hw)
    img = image
    if (img.shape[1], img.shape[0]) != lb.new_wh:
        img = cv2.resize(img, lb.new_wh, interpolation=cv2.INTER_LINEAR)
    dw, dh = (input_hw[1] - lb.new_wh[0]) / 2, (input_hw[0] - lb.new_wh[1]) / 2
    top, bottom = round(dh - 0.1), round(dh + 0.1)
    left, right = round(dw - 0.1), round(dw + 0.1)
    img = cv2.copyMakeBorder(img, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(LETTERBOX_FILL,) * 3)
    return img, lb


def to_blob(letterboxed_bgr: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 BGR -> (1, 3, H, W) float32 RGB in [0, 1]."""
    return crops_to_input(letterboxed_bgr[None])


def nms_xyxy(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Greedy NMS as torchvision.ops.nms: indices kept, highest score first.
    ``boxes`` (N, 4) xyxy, ``scores`` (N,)."""
    order = np.argsort(-scores, kind="stable")
    x1, y1, x2, y2 = boxes.T
    areas = (x2 - x1) * (y2 - y1)
    keep: list[int] = []
    while order.size:
        i = int(order[0])
        keep.append(i)
        rest = order[1:]
        iw = np.clip(np.minimum(x2[i], x2[rest]) - np.maximum(x1[i], x1[rest]), 0, None)
        ih = np.clip(np.minimum(y2[i], y2[rest]) - np.maximum(y1[i], y1[rest]), 0, None)
        inter = iw * ih
        iou = inter / (areas[i] + areas[rest] - inter + 1e-12)
        order = rest[iou <= iou_threshold]
    return np.asarray(keep, dtype=np.int64)


@dataclass(frozen=True)
class Detection:
    """One gauge found by the model, in source-image pixels."""

    box_xyxy: np.ndarray
    score: float
    class_id: int
    class_name: str
    keypoints_xy: np.ndarray
    """(5, 2) in :data:`~pipeline.schema.KEYPOINT_NAMES` order."""
    keypoints_conf: np.ndarray
    """(5,) keypoint confidences (the model's visibility output)."""
    detector_keypoints_xy: np.ndarray | None = None
    """(5, 2) the detector's own keypoints, where a crop model placed ``keypoints_xy``."""
    keypoints_spread_px: np.ndarray | None = None
    """(5,) the crop model's heatmap spread about each keypoint (image pixels)."""
    keypoints_perturbed_xy: np.ndarray | None = None
    """(P, 5, 2) the crop model's keypoints of each perturbed crop (:data:`PERTURBATIONS`),
    where it read several: ``keypoints_xy`` is their median, their spread the
    self-consistency the reader's gate measures."""
    strip_placed: bool = False
    """Whether the needle strip placed ``keypoints_xy``'s centre and tip (the reliability
    gate, fitted on such readings, scores only these)."""

    @property
    def stage1_keypoints_xy(self) -> np.ndarray:
        """(5, 2) the detector's own keypoints, whether or not a crop model replaced them."""
        return self.keypoints_xy if self.detector_keypoints_xy is None else self.detector_keypoints_xy

    def reading_fields(self) -> dict:
        """The keypoints a reading's JSON carries: ``model_keypoints``, and with a second
        stage ``detector_keypoints`` (the detector's own)."""
        js = self.to_json()
        return {"model_keypoints": js["keypoints"], **{k: js[k] for k in ("detector_keypoints",) if k in js}}

    def skeleton(self) -> Skeleton:
        return Skeleton.from_xy(
            self.keypoints_xy,
            visibility=[Visibility.VISIBLE] * 5,
            confidence=self.keypoints_conf.tolist(),
        )

    def to_json(self) -> dict:
        return {
            "box_xyxy": [float(v) for v in self.box_xyxy],
            "score": self.score,
            "class_id": self.class_id,
            "class_name": self.class_name,
            "keypoints": {
                n: [float(x), float(y)] for n, (x, y) in zip(KEYPOINT_NAMES, self.keypoints_xy, strict=True)
            },
            "keypoints_conf": [float(c) for c in self.keypoints_conf],
            **(
                {}
                if self.detector_keypoints_xy is None
                else {
                    "detector_keypoints": {
                        n: [float(x), float(y)]
                        for n, (x, y) in zip(KEYPOINT_NAMES, self.detector_keypoints_xy, strict=True)
                    },
                    "keypoints_spread_px": [float(v) for v in self.keypoints_spread_px],
                }
            ),
        }


def _literal(meta: dict[str, str], key: str, path: Path):
    if key not in meta:
        raise ModelFileError(
            f"{path}: ONNX metadata has no {key!r} (keys: {sorted(meta)}); export it with Ultralytics "
            f"`model.export(format='onnx')`"
        )
    try:
        return ast.literal_eval(meta[key])
    except (ValueError, SyntaxError) as e:
        raise ModelFileError(f"{path}: metadata {key!r} is not a Python literal: {meta[key]!r}") from e


def _session(path: Path, threads: int | None):
    """An onnxruntime CPU session of ``path``; ModelFileError for a missing or bad file."""
    if not path.is_file():
        raise ModelFileError(f"model file not found: {path}")
    # onnxruntime otherwise writes a device id and queued telemetry events under
    # ~/.cache/Microsoft at import: the variable must be set before the first import.
    os.environ.setdefault("ORT_DISABLE_TELEMETRY", "1")
    try:
        import onnxruntime as ort
    except ImportError as e:  # pragma: no cover - a runtime dependency
        raise ModelFileError("onnxruntime is not installed") from e
    ort.disable_telemetry_events()
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads if threads is not None else min(4, os.cpu_count() or 1)
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own untyped errors for a bad file
        raise ModelFileError(f"{path}: not a loadable ONNX model: {e}") from e


STATUS_KEY = "gauge_reader_status"
"""ONNX metadata key: ``preview`` marks a model measured too weak to trust unreviewed."""


class PoseModel:
    """A YOLO-pose ONNX model with five keypoints.

    >>> model = PoseModel("static/models/gauge-pose.onnx")        # doctest: +SKIP
    >>> detections = model.predict(image_bgr)                       # doctest: +SKIP
    """

    def __init__(self, path: str | os.PathLike, *, threads: int | None = None) -> None:
        self.path = Path(path)
        self.session = _session(self.path, threads)
        meta = dict(self.session.get_modelmeta().custom_metadata_map)
        self.metadata = meta
        kpt_shape = _literal(meta, "kpt_shape", self.path)
        if list(kpt_shape) != [5, 3]:
            raise ModelFileError(f"{self.path}: kpt_shape must be [5, 3], got {kpt_shape}")
        names = _literal(meta, "names", self.path)
        if not isinstance(names, dict) or not names:
            raise ModelFileError(f"{self.path}: metadata 'names' must be a non-empty dict, got {names!r}")
        self.names: dict[int, str] = {int(k): str(v) for k, v in names.items()}
        imgsz = _literal(meta, "imgsz", self.path)
        imgsz = [imgsz, imgsz] if isinstance(imgsz, int) else list(imgsz)
        if len(imgsz) != 2:
            raise ModelFileError(f"{self.path}: imgsz must be [h, w], got {imgsz}")
        self.input_hw: tuple[int, int] = (int(imgsz[0]), int(imgsz[1]))
        self.stride = int(_literal(meta, "stride", self.path)) if "stride" in meta else None
        self.status = meta.get(STATUS_KEY, "")
        """``preview`` for a model whose readings are not to be trusted unreviewed
        (metadata key :data:`STATUS_KEY`); every reading it gives is flagged ``preview_model``."""
        self.input_name = self.session.get_inputs()[0].name
        out = self.session.get_outputs()[0].shape
        self.nc = len(self.names)
        self.end_to_end = len(out) == 3 and isinstance(out[2], int) and out[2] == 6 + 15
        expected_raw = 4 + self.nc + 15
        if not self.end_to_end and not (len(out) == 3 and out[1] == expected_raw):
            raise ModelFileError(
                f"{self.path}: output shape {out} is neither (1, {expected_raw}, A) nor (1, N, 21)"
            )

    def __repr__(self) -> str:
        return f"PoseModel({str(self.path)!r}, input={self.input_hw}, classes={self.names})"

    def infer(self, blob: np.ndarray) -> np.ndarray:
        """Bare onnxruntime inference on a (1, 3, H, W) blob: the raw output array."""
        return self.session.run(None, {self.input_name: blob})[0]

    def predict(
        self, image_bgr: np.ndarray, *, conf: float = DETECTION_CONF, iou: float = NMS_IOU, max_det: int = 300
    ) -> list[Detection]:
        """Detections in ``image_bgr`` (H, W, 3) uint8, highest score first."""
        img, lb = letterbox_image(image_bgr, self.input_hw)
        out = self.infer(to_blob(img))
        return self.decode(
            out, lb, (image_bgr.shape[1], image_bgr.shape[0]), conf=conf, iou=iou, max_det=max_det
        )

    def predict_two_pass(
        self,
        image_bgr: np.ndarray,
        *,
        conf: float = DETECTION_CONF,
        iou: float = NMS_IOU,
        max_det: int = 300,
        refine_below: float = 0.6,
        margin: float = 0.25,
    ) -> list[Detection]:
        """Two-pass inference (beyond the paper): the first pass at the model's input size
        finds the gauges; each gauge whose box is smaller than ``refine_below`` of the
        input (after letterboxing) is cropped with ``margin`` around it and run again, so
        its keypoints come from a full-resolution view.  The second pass's detection
        nearest the crop centre replaces the first; if it finds nothing the first stays."""
        h, w = image_bgr.shape[:2]
        first = self.predict(image_bgr, conf=conf, iou=iou, max_det=max_det)
        scale = min(self.input_hw[0] / h, self.input_hw[1] / w)
        out = []
        for det in first:
            x0, y0, x1, y1 = det.box_xyxy
            side = max(x1 - x0, y1 - y0)
            if side * scale >= refine_below * min(self.input_hw):
                out.append(det)
                continue
            half = side * (0.5 + margin)
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            cx0, cy0 = int(max(0, np.floor(cx - half))), int(max(0, np.floor(cy - half)))
            cx1, cy1 = int(min(w, np.ceil(cx + half))), int(min(h, np.ceil(cy + half)))
            crop = image_bgr[cy0:cy1, cx0:cx1]
            if crop.shape[0] < 8 or crop.shape[1] < 8:
                out.append(det)
                continue
            second = self.predict(crop, conf=conf, iou=iou, max_det=max_det)
            if not second:
                out.append(det)
                continue
            centre = np.array([cx - cx0, cy - cy0])
            best = min(
                second, key=lambda d: float(np.linalg.norm((d.box_xyxy[:2] + d.box_xyxy[2:]) / 2 - centre))
            )
            off = np.array([cx0, cy0], dtype=np.float64)
            out.append(
                Detection(
                    box_xyxy=best.box_xyxy + np.tile(off, 2),
                    score=best.score,
                    class_id=best.class_id,
                    class_name=best.class_name,
                    keypoints_xy=best.keypoints_xy + off,
                    keypoints_conf=best.keypoints_conf,
                )
            )
        return out

    def decode(
        self,
        out: np.ndarray,
        lb: Letterbox,
        image_wh: tuple[int, int],
        *,
        conf: float = DETECTION_CONF,
        iou: float = NMS_IOU,
        max_det: int = 300,
    ) -> list[Detection]:
        """Decode a raw model output for one image (both layouts)."""
        if self.end_to_end:
            pred = np.asarray(out[0], dtype=np.float64)
            pred = pred[pred[:, 4] > conf][:max_det]
            boxes, scores, cls, kpts = pred[:, :4], pred[:, 4], pred[:, 5].astype(int), pred[:, 6:]
        else:
            pred = np.asarray(out[0], dtype=np.float64).T  # (A, 4 + nc + 15)
            cls_scores = pred[:, 4 : 4 + self.nc]
            best = cls_scores.max(axis=1)
            pred = pred[best > conf]
            if not len(pred):
                return []
            cls_scores = pred[:, 4 : 4 + self.nc]
            cls = cls_scores.argmax(axis=1)
            scores = cls_scores[np.arange(len(pred)), cls]
            xywh = pred[:, :4]
            boxes = np.column_stack(
                [
                    xywh[:, 0] - xywh[:, 2] / 2,
                    xywh[:, 1] - xywh[:, 3] / 2,
                    xywh[:, 0] + xywh[:, 2] / 2,
                    xywh[:, 1] + xywh[:, 3] / 2,
                ]
            )
            kpts = pred[:, 4 + self.nc :]
            keep = nms_xyxy(boxes + (cls * MAX_WH)[:, None], scores, iou)[:max_det]
            boxes, scores, cls, kpts = boxes[keep], scores[keep], cls[keep], kpts[keep]
        detections = []
        for b, s, c, k in zip(boxes, scores, cls, kpts, strict=True):
            k = k.reshape(5, 3)
            box = lb.to_source(b.reshape(2, 2), image_wh).reshape(4)
            detections.append(
                Detection(
                    box_xyxy=box,
                    score=float(s),
                    class_id=int(c),
                    class_name=self.names.get(int(c), str(int(c))),
                    keypoints_xy=lb.to_source(k[:, :2], image_wh),
                    keypoints_conf=k[:, 2].astype(np.float64),
                )
            )
        return detections


PERTURBATIONS = (
    (0.0, 1.0, (0.0, 0.0)),
    (8.0, 1.0, (0.0, 0.0)),
    (-8.0, 1.0, (0.0, 0.0)),
    (0.0, 0.9, (0.0, 0.0)),
    (0.0, 1.1, (0.0, 0.0)),
    (0.0, 1.0, (0.04, 0.0)),
    (0.0, 1.0, (0.0, 0.04)),
)
"""Small turns, scalings and shifts of a crop (rotation_deg, scale, shift as a fraction
of the crop), well inside the training jitter: a crop the model reads the same under
all of them is one it has learnt."""

CROP_KIND = "crop_keypoints"
"""ONNX metadata ``gauge_reader_kind`` of a second-stage crop keypoint model."""
CROP_OUTPUTS = ("keypoints_xy", "spread_px", "visibility", "needle_mask", "heatmaps")
"""The crop model's outputs; a model without the last (before the marks were placed from
the heatmaps), or without the last two (before the needle mask), still reads."""


@dataclass(frozen=True)
class CropKeypoints:
    """The crop model's five keypoints for one detection, in source-image pixels."""

    keypoints_xy: np.ndarray
    """(5, 2) in :data:`~pipeline.schema.KEYPOINT_NAMES` order."""
    spread_px: np.ndarray
    """(5,) the heatmap's standard deviation about each point, in image pixels."""
    visibility: np.ndarray
    """(5,) probability that each point is visible in the crop."""
    affine: np.ndarray
    """(2, 3) image → crop pixels of the crop read."""


class CropKeypointModel:
    """The second-stage crop keypoint model (ONNX, metadata ``gauge_reader_kind:
    crop_keypoints``): a square crop of each detection in, five keypoints out, each
    with its heatmap spread and a visibility (``datasets/crop_model.py`` trains and
    exports it).

    >>> crop = CropKeypointModel("static/models/gauge-crop.onnx")   # doctest: +SKIP
    >>> crop.predict(image_bgr, detection.box_xyxy)                  # doctest: +SKIP
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        threads: int | None = None,
        needle_from_mask: bool = True,
        marks_at_peak: bool = False,
        needle_strip: str | os.PathLike | None = DEFAULT_NEEDLE_MODEL,
    ) -> None:
        self.path = Path(path)
        self.session = _session(self.path, threads)
        self.needle_strip = (
            None
            if needle_strip is None
            else NeedleStripModel(needle_strip, _session(Path(needle_strip), threads))
        )
        """The third stage (:mod:`pipeline.strip`): each crop's centre and tip placed
        again on a strip about its needle; None reads without it."""
        meta = dict(self.session.get_modelmeta().custom_metadata_map)
        require_kind(meta, self.path, CROP_KIND, "crop keypoint model")
        try:
            self.input_size = int(meta["input_size"])
            self.margin = float(meta["crop_margin"])
            names = tuple(ast.literal_eval(meta["keypoint_names"]))
        except (KeyError, ValueError, SyntaxError) as e:
            raise ModelFileError(f"{self.path}: bad crop model metadata {meta}: {e}") from e
        if names != KEYPOINT_NAMES:
            raise ModelFileError(
                f"{self.path}: keypoint_names must be {list(KEYPOINT_NAMES)}, got {list(names)}"
            )
        self.metadata = meta
        self.status = meta.get(STATUS_KEY, "")
        outputs = tuple(o.name for o in self.session.get_outputs())
        if outputs not in (CROP_OUTPUTS, CROP_OUTPUTS[:4], CROP_OUTPUTS[:3]):
            raise ModelFileError(f"{self.path}: outputs must be {', '.join(CROP_OUTPUTS)}; got {outputs}")
        self.has_mask = len(outputs) >= 4
        self.has_heatmaps = len(outputs) == 5
        self.marks_at_peak = marks_at_peak and self.has_heatmaps
        """Place start, mid and end where their heatmaps peak
        (:func:`pipeline.crop.marks_from_heatmaps`) instead of at their means: off by
        default (measured: three times the real photos read, but more synthetic
        readings confidently wrong; docs/experiments/2026-12-18-crop-marks-at-peak.md)."""
        self.mask_stride = int(meta.get("needle_mask_stride", "4"))
        self.heatmap_stride = int(meta.get("heatmap_stride", "4"))
        self.needle_from_mask = needle_from_mask and self.has_mask
        """Turn each crop's tip to the needle mask's direction
        (:func:`pipeline.crop.needle_tip_from_mask`)."""
        self.input_name = self.session.get_inputs()[0].name

    def __repr__(self) -> str:
        return f"CropKeypointModel({str(self.path)!r}, input={self.input_size}, margin={self.margin})"

    def infer(self, crops_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Bare inference on (N, S, S, 3) uint8 BGR crops: keypoints (N, 5, 2) and spread
        (N, 5) in crop pixels, visibility (N, 5)."""
        xy, spread, vis, _ = self.infer_with_mask(crops_bgr)
        return xy, spread, vis

    def infer_with_mask(
        self, crops_bgr: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """:meth:`infer` and the needle mask (N, h, w), its probability a cell on the
        stride-``mask_stride`` grid (None for a model without one).  With
        ``marks_at_peak``, the marks are placed from the model's heatmaps
        (:func:`pipeline.crop.marks_from_heatmaps`)."""

        out = self.session.run(None, {self.input_name: crops_to_input(crops_bgr)})
        xy, spread, vis = (a.astype(np.float64) for a in out[:3])
        if self.marks_at_peak:
            stride = self.heatmap_stride
            xy = np.stack([marks_from_heatmaps(h, k, stride) for h, k in zip(out[4], xy, strict=True)])
        return xy, spread, vis, (out[3].astype(np.float64) if self.has_mask else None)

    def affine(self, box_xyxy: np.ndarray, rotation_deg=0.0, scale=1.0, shift_xy=(0.0, 0.0)) -> np.ndarray:
        """Image → crop pixels (2, 3) of this model's crop of ``box_xyxy``, turned, scaled
        and shifted (:func:`pipeline.crop.crop_affine`)."""

        return crop_affine(
            box_xyxy,
            size_px=self.input_size,
            margin=self.margin,
            rotation_deg=rotation_deg,
            scale=scale,
            shift_xy=shift_xy,
        )

    def read_crops(
        self, image_bgr: np.ndarray, affines: list[np.ndarray], *, group: int = 1
    ) -> list[CropKeypoints]:
        """Keypoints in image pixels of the crops ``affines`` (image → crop, (2, 3) each)
        of ``image_bgr``, in one batch.  Each run of ``group`` affines (the perturbed
        crops of one box) is cut from one shrunk copy of the image under them."""

        if not affines:
            return []
        crops = []
        for a in range(0, len(affines), group):
            crops += crops_pixels(image_bgr, affines[a : a + group], self.input_size)
        xy, spread, vis, masks = self.infer_with_mask(np.stack(crops))
        if self.needle_from_mask:
            for k, m in zip(xy, masks, strict=True):
                tip = needle_tip_from_mask(m, k[3], k[4], self.mask_stride)
                if tip is not None:
                    k[4] = tip
        out = []
        for A, k, s, v in zip(affines, xy, spread, vis, strict=True):
            px_per_crop = 1.0 / float(np.sqrt(abs(np.linalg.det(A[:, :2]))))
            out.append(
                CropKeypoints(
                    keypoints_xy=crop_to_image_xy(A, k), spread_px=s * px_per_crop, visibility=v, affine=A
                )
            )
        return out

    def refine_detections(
        self, image_bgr: np.ndarray, detections: list[Detection], perturbations=PERTURBATIONS
    ) -> list[Detection]:
        """The detections with this model's keypoints, every crop of every detection in
        one batch; the detector's stay in ``detector_keypoints_xy``.  Each box is read
        under ``perturbations`` (the plain crop first): the keypoints are the
        coordinate-wise median of the perturbed crops' (measured a little closer to
        the labels on the real development set than the plain crop's alone,
        CROP_MODEL_CARD.md), each crop's centre and tip first placed again by the
        needle strip where there is one.  The crop model's own perturbed keypoints
        are kept in ``keypoints_perturbed_xy`` for the self-consistency gate: the
        strip places the perturbed needles too alike for their spread to tell a wrong
        reading (measured: the gate on them let 2.7 % of held-out synthetic gauges
        through confidently wrong at 1.5 %, against 0.9 % on the crop model's own).
        ``None`` or ``()`` reads the plain crop only.  A box too small to crop keeps
        the detector's keypoints."""

        perts = tuple(perturbations or ((0.0, 1.0, (0.0, 0.0)),))
        usable, affines = [], []
        for i, d in enumerate(detections):
            try:
                affines += [self.affine(d.box_xyxy, r, k, sh) for r, k, sh in perts]
            except GeometryError:
                continue
            usable.append(i)
        found = self.read_crops(image_bgr, affines, group=len(perts))
        first = np.stack([ck.keypoints_xy for ck in found]) if found else np.zeros((0, 5, 2))
        placed = first.copy()
        if self.needle_strip is not None and found:
            placed[:, 3], placed[:, 4] = self.needle_strip.refine(image_bgr, first[:, 3], first[:, 4])
        out = list(detections)
        for j, i in enumerate(usable):
            box = slice(j * len(perts), (j + 1) * len(perts))  # this box's perturbed crops
            group, kps = found[box], first[box]
            d = detections[i]
            out[i] = replace(
                d,
                keypoints_xy=np.median(placed[box], axis=0),
                keypoints_conf=np.mean([ck.visibility for ck in group], axis=0),
                detector_keypoints_xy=d.keypoints_xy,
                keypoints_spread_px=group[0].spread_px,
                keypoints_perturbed_xy=kps if len(perts) > 1 else None,
                strip_placed=self.needle_strip is not None,
            )
        return out

    def predict(
        self,
        image_bgr: np.ndarray,
        boxes_xyxy: np.ndarray,
        *,
        rotation_deg: float = 0.0,
        scale: float = 1.0,
        shift_xy: tuple[float, float] = (0.0, 0.0),
    ) -> list[CropKeypoints]:
        """Keypoints of each box (N, 4) in ``image_bgr``, from one batch of crops; the crop
        may be turned, scaled and shifted.  Raises GeometryError for an empty box."""
        boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
        return self.read_crops(image_bgr, [self.affine(b, rotation_deg, scale, shift_xy) for b in boxes])
