"""``gauge bench speed``: the whole reader against the bare inference of its models.

Scenes of 640 × 480 and 1280 × 960 with exactly one and exactly four gauges (fresh
synthetic seeds).  For each image, timed on an otherwise idle machine:

- **bare inference**: onnxruntime alone on the inputs the reader builds — the
  detector on its letterboxed blob, the crop model on the perturbed crops of every
  detection (``PERTURBATIONS``, one batch), the needle strip model on as many strips;
- **the reader**: :func:`pipeline.inference.read_image` with both stages, from the
  BGR image to validated readings (letterbox, decoding, cropping, the geometry,
  the self-consistency gate), once for a type without a registered layout
  (virtual points) and once with its layout (which runs the dial refinement).

Each over the batch of images in a row, ``repeats`` times in turn, the fastest
batch kept (the same for all three): milliseconds an image, the reader's overhead
as a ratio, and images a second.  The machine's own noise (a shared virtual
machine's: the same command gave 1.07–1.39 × and 1.23–1.70 × on two runs) moves
that ratio more than the reader's own overhead does, so the last column times
the models' inference calls inside the reader itself (the sessions wrapped,
:func:`_timed_sessions`): the reader's time over them, from the same batches (the
median of ``repeats``).  Also printed at the end of ``gauge bench model``.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from pipeline.config import DETECTION_CONF
from pipeline.crop import crops_pixels, crops_to_input
from pipeline.detector import PERTURBATIONS, CropKeypointModel, PoseModel, letterbox_image, to_blob
from pipeline.errors import GeometryError
from pipeline.inference import ReadConfig, read_image

SIZES = ((640, 480), (1280, 960))
GAUGES = (1, 4)


def _scenes(image_wh: tuple[int, int], gauges: int, count: int, seed: int) -> list:
    """``count`` scenes of exactly ``gauges`` gauges (seeds from ``seed`` on, skipping others)."""
    from datasets.scene import SceneParams, render_scene

    params = SceneParams(image_wh=image_wh, max_gauges=gauges, radius_frac=(0.08, 0.2 if gauges > 1 else 0.4))
    out, s = [], seed
    while len(out) < count:
        sc = render_scene(np.random.default_rng(s), params)
        s += 1
        if len(sc.gauges) == gauges:
            out.append(sc)
    return out


def bare_ms(detector: PoseModel, crop: CropKeypointModel, image: np.ndarray, conf: float) -> float:
    """onnxruntime alone (ms) on the inputs the reader builds for ``image``: the
    detector's blob, the perturbed crops of each detection, as many strips; the
    inputs are made before the clock starts."""
    blob = to_blob(letterbox_image(image, detector.input_hw)[0])
    crops = []
    for d in detector.predict(image, conf=conf):
        try:
            affines = [crop.affine(d.box_xyxy, r, k, sh) for r, k, sh in PERTURBATIONS]
            crops += crops_pixels(image, affines, crop.input_size)
        except GeometryError:
            continue
    strips = None
    if crops and crop.needle_strip is not None:  # the strips the reader cuts: one a crop
        h, w = crop.needle_strip.size_hw
        strips = crops_to_input(np.zeros((len(crops), h, w, 3), np.uint8))
    crop_input = crops_to_input(np.stack(crops)) if crops else None
    t0 = time.perf_counter()
    detector.infer(blob)
    if crop_input is not None:
        crop.session.run(None, {crop.input_name: crop_input})
    if strips is not None:
        crop.needle_strip.session.run(None, {crop.needle_strip.input_name: strips})
    return (time.perf_counter() - t0) * 1000


@contextmanager
def _timed_sessions(detector: PoseModel, crop: CropKeypointModel):
    """The models' sessions wrapped while inside: yields a clock whose ``[0]`` adds up
    the milliseconds of their ``run`` calls (the reader's own inference calls)."""
    clock = [0.0]
    models = [detector, crop] + ([crop.needle_strip] if crop.needle_strip is not None else [])
    saved = [m.session for m in models]
    for m in models:
        m.session = _TimedSession(m.session, clock)
    try:
        yield clock
    finally:
        for m, sess in zip(models, saved, strict=True):
            m.session = sess


def _batch_ms(
    detector: PoseModel, crop: CropKeypointModel, scenes: list, conf: float, repeats: int
) -> tuple[float, float, float, float, list[int]]:
    """Milliseconds an image of the bare inference, the reader without and with the
    layout over the batch ``scenes`` read in a row, each the fastest of ``repeats``
    batches taken in turn (the machine's own noise hits all three alike); the
    reader's time without a layout over its own inference calls within it
    (:func:`_timed_sessions`; the median over the batches); and the detections read
    in each image."""
    config = ReadConfig(conf=conf)
    for sc in scenes[:2]:  # warm the caches
        read_image(sc.image, detector, [sc.gauges[0].spec], config, crop_model=crop)
    specs = [(sc.gauges[0].spec.model_copy(update={"layout": None}), sc.gauges[0].spec) for sc in scenes]
    best = [np.inf, np.inf, np.inf]
    shares: list[float] = []
    found: list[int] = []
    for _ in range(repeats):
        best[0] = min(best[0], sum(bare_ms(detector, crop, sc.image, conf) for sc in scenes))
        for way in (1, 2):
            with _timed_sessions(detector, crop) as clock:
                t0 = time.perf_counter()
                found = [
                    len(read_image(sc.image, detector, [sp[way - 1]], config, crop_model=crop))
                    for sc, sp in zip(scenes, specs, strict=True)
                ]
                took = (time.perf_counter() - t0) * 1000
            best[way] = min(best[way], took)
            if way == 1:
                shares.append(took / max(clock[0], 1e-9))
    n = len(scenes)
    return best[0] / n, best[1] / n, best[2] / n, float(np.median(shares)), found


class _TimedSession:
    """An onnxruntime session that adds the time of each ``run`` to ``clock[0]``: the
    reader's own inference calls, timed inside the reader."""

    def __init__(self, session, clock: list[float]) -> None:
        self._session, self._clock = session, clock

    def run(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return self._session.run(*args, **kwargs)
        finally:
            self._clock[0] += (time.perf_counter() - t0) * 1000

    def __getattr__(self, name: str):
        return getattr(self._session, name)


def measure(
    detector: PoseModel,
    crop: CropKeypointModel,
    *,
    count: int = 8,
    seed: int = 50_000,
    conf: float = DETECTION_CONF,
    repeats: int = 3,
) -> list[dict]:
    """One row per (size, gauges): the bare inference's and the reader's milliseconds an
    image over a batch of ``count`` images (the fastest of ``repeats`` batches), and
    the mean number of detections read."""
    rows = []
    for wh in SIZES:
        for gauges in GAUGES:
            scenes = _scenes(wh, gauges, count, seed + 1000 * gauges + wh[0])
            bare, plain, layout, share, found = _batch_ms(detector, crop, scenes, conf, repeats)
            rows.append(
                {
                    "size": f"{wh[0]} × {wh[1]}",
                    "gauges": gauges,
                    "detections": float(np.mean(found)),
                    "bare_ms": bare,
                    "reader_ms": plain,
                    "reader_layout_ms": layout,
                    "reader_over_own_inference": share,
                }
            )
    return rows


def print_table(rows: list[dict], threads: int) -> None:
    print(
        f"\nSpeed on {threads} threads (ms an image over a batch, the fastest of 3 batches; "
        "images a second = 1000 / ms)"
    )
    print(
        "| image | gauges (found) | bare inference ms | reader ms (no layout) | reader / bare "
        "| images/s | reader ms (layout, dial refinement) | reader / bare | images/s "
        "| reader / its own inference calls (no layout) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['size']} | {r['gauges']} ({r['detections']:.1f}) | {r['bare_ms']:.0f} "
            f"| {r['reader_ms']:.0f} "
            f"| {r['reader_ms'] / r['bare_ms']:.2f} × | {1000 / r['reader_ms']:.1f} "
            f"| {r['reader_layout_ms']:.0f} | {r['reader_layout_ms'] / r['bare_ms']:.2f} × "
            f"| {1000 / r['reader_layout_ms']:.1f} | {r['reader_over_own_inference']:.2f} × |"
        )


def main(*, detector_path: Path, crop_path: Path, count: int = 8, threads: int = 2) -> int:
    from pipeline.compat import require_our_datasets

    require_our_datasets()
    detector = PoseModel(detector_path, threads=threads)
    crop = CropKeypointModel(crop_path, threads=threads)
    strip = "no strip" if crop.needle_strip is None else f"strip {crop.needle_strip.path.name}"
    print(f"stage 1: {detector_path}; stage 2: {crop_path} ({len(PERTURBATIONS)} crops a gauge); {strip}")
    print_table(measure(detector, crop, count=count), threads)
    return 0
