"""The needle strip: a third stage that places the centre and the tip once more, on a
view turned and scaled to the needle the crop model found (numpy, OpenCV and
onnxruntime; ``datasets/needle_model.py`` trains it).

The crop model sees the whole dial at 192 px, a few crop pixels a needle's tenth;
its needle is a median of seven crops.  The strip is the image resampled along
that needle: x runs along it from ``back`` needle lengths behind the centre to
``ahead`` lengths out, y across it ``half`` lengths each side, at
``size_hw`` pixels (:func:`strip_affine`).  On that view every needle lies the
same way and has the same length, so the model only has to say where the two
points are, a residual learned much more easily than the points themselves
(a cascade, as DeepPose refines its joints).  Measured on the real development
set: ``static/models/CROP_MODEL_CARD.md``.

Conventions as :mod:`pipeline.crop`: points (N, 2) float64 image pixels, pixel
centres at integer coordinates; the strip's input is RGB / 255, NCHW float32.
"""

from __future__ import annotations

import ast
import os
from pathlib import Path

import cv2
import numpy as np

from .crop import CROP_FILL, crop_to_image_xy, crops_to_input
from .errors import ModelFileError, require_kind

STRIP_KIND = "needle_strip"
"""ONNX metadata ``gauge_reader_kind`` of a needle strip model."""
STRIP_OUTPUTS = ("points_xy",)
"""(N, 2, 2): the centre and the tip, strip pixels."""
MIN_NEEDLE_PX = 4.0
"""A needle shorter than this (image pixels) is not refined."""


def strip_affine(
    centre_xy: np.ndarray, tip_xy: np.ndarray, *, size_hw: tuple[int, int], extent: tuple[float, float, float]
) -> np.ndarray:
    """The (2, 3) affine map image pixels → strip pixels of the needle ``centre_xy`` →
    ``tip_xy``: x along the needle from ``-back`` to ``ahead`` needle lengths about the
    centre, y across it ``half`` lengths each side (``extent = (back, ahead, half)``),
    scaled to ``size_hw``; y turns the same way as the image's (no mirror).

    >>> c, t = np.array([10.0, 10.0]), np.array([20.0, 10.0])
    >>> A = strip_affine(c, t, size_hw=(10, 17), extent=(0.35, 1.35, 0.5))
    >>> (np.stack([c, t]) @ A[:, :2].T + A[:, 2]).round(6).tolist()
    [[3.5, 5.0], [13.5, 5.0]]
    """
    c, t = np.asarray(centre_xy, np.float64), np.asarray(tip_xy, np.float64)
    length = float(np.linalg.norm(t - c))
    back, ahead, half = extent
    w = size_hw[1]  # the across scale is the along one: the strip keeps the image's shape
    u = (t - c) / length
    n = np.array([-u[1], u[0]])
    s = w / ((back + ahead) * length)
    A = np.empty((2, 3))
    A[0, :2], A[1, :2] = s * u, s * n
    A[0, 2] = s * (back * length - c @ u)
    A[1, 2] = s * (half * length - c @ n)
    return A


def strip_pixels(image_bgr: np.ndarray, A: np.ndarray, size_hw: tuple[int, int]) -> np.ndarray:
    """The strip (H, W, 3) of ``image_bgr`` under the map ``A`` (:func:`strip_affine`),
    as the model is trained on it and reads it; beyond the image :data:`CROP_FILL`."""
    h, w = size_hw
    return cv2.warpAffine(image_bgr, A, (w, h), flags=cv2.INTER_LINEAR, borderValue=CROP_FILL)


class NeedleStripModel:
    """The needle strip model (ONNX, metadata ``gauge_reader_kind: needle_strip``):
    a strip about each needle in, its centre and tip out (``datasets/needle_model.py``
    trains and exports it).

    :class:`pipeline.detector.CropKeypointModel` loads it (its ``needle_strip``; the
    session comes from there, the one onnxruntime importer) and runs it on each
    perturbed crop's needle.
    """

    def __init__(self, path: str | os.PathLike, session) -> None:
        self.path = Path(path)
        self.session = session
        meta = dict(self.session.get_modelmeta().custom_metadata_map)
        require_kind(meta, self.path, STRIP_KIND, "needle strip model")
        try:
            h, w = (int(v) for v in ast.literal_eval(meta["strip_size_hw"]))
            back, ahead, half = (float(v) for v in ast.literal_eval(meta["strip_extent"]))
        except (KeyError, ValueError, SyntaxError, TypeError) as e:
            raise ModelFileError(f"{self.path}: bad needle strip metadata {meta}: {e}") from e
        outputs = tuple(o.name for o in self.session.get_outputs())
        if outputs != STRIP_OUTPUTS:
            raise ModelFileError(f"{self.path}: outputs must be {', '.join(STRIP_OUTPUTS)}; got {outputs}")
        self.size_hw, self.extent = (h, w), (back, ahead, half)
        self.metadata = meta
        self.status = meta.get("gauge_reader_status", "")
        self.input_name = self.session.get_inputs()[0].name

    def __repr__(self) -> str:
        return f"NeedleStripModel({str(self.path)!r}, strip={self.size_hw})"

    def _maps(self, centres: np.ndarray, tips: np.ndarray) -> tuple[list[int], np.ndarray]:
        """The needles that can be refined (finite, at least :data:`MIN_NEEDLE_PX`
        long): their indices and their strips' maps (K, 2, 3)."""
        keep, maps = [], []
        for i, (c, t) in enumerate(zip(centres, tips, strict=True)):
            if np.all(np.isfinite(c)) and np.all(np.isfinite(t)) and np.linalg.norm(t - c) >= MIN_NEEDLE_PX:
                keep.append(i)
                maps.append(strip_affine(c, t, size_hw=self.size_hw, extent=self.extent))
        return keep, np.asarray(maps).reshape(-1, 2, 3)

    def refine(
        self, image_bgr: np.ndarray, centres: np.ndarray, tips: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Centres and tips (N, 2) each, image pixels, placed again on the strip about
        each needle ``centres[i]`` → ``tips[i]`` (one batch).  A needle shorter than
        :data:`MIN_NEEDLE_PX` or not finite keeps its points."""
        c_out = np.array(centres, np.float64, copy=True).reshape(-1, 2)
        t_out = np.array(tips, np.float64, copy=True).reshape(-1, 2)
        keep, maps = self._maps(c_out, t_out)
        if not keep:
            return c_out, t_out
        strips = np.stack([strip_pixels(image_bgr, A, self.size_hw) for A in maps])
        (pts,) = self.session.run(None, {self.input_name: crops_to_input(strips)})
        for i, A, p in zip(keep, maps, np.asarray(pts, np.float64), strict=True):
            c_out[i], t_out[i] = crop_to_image_xy(A, p)
        return c_out, t_out
