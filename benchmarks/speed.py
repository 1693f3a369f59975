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

The median of each over the images, the reader's overhead as a ratio, and images a
second.  Also printed at the end of ``gauge bench model``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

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
    t0 = time.perf_counter()
    detector.infer(blob)
    if crops:
        crop.infer(np.stack(crops))
    if strips is not None:
        crop.needle_strip.session.run(None, {crop.needle_strip.input_name: strips})
    return (time.perf_counter() - t0) * 1000


def measure(
    detector: PoseModel, crop: CropKeypointModel, *, count: int = 8, seed: int = 50_000, conf: float = 0.25
) -> list[dict]:
    """One row per (size, gauges): median bare and reader milliseconds an image, and the
    number of detections the reader read."""
    rows = []
    for wh in SIZES:
        for gauges in GAUGES:
            scenes = _scenes(wh, gauges, count, seed + 1000 * gauges + wh[0])
            bare, plain, layout, found = [], [], [], []
            for sc in scenes:
                spec = sc.gauges[0].spec
                no_layout = spec.model_copy(update={"layout": None})
                read_image(
                    sc.image, detector, [no_layout], ReadConfig(conf=conf), crop_model=crop
                )  # warm the caches
                bare.append(min(bare_ms(detector, crop, sc.image, conf) for _ in range(2)))
                for spec_used, out in ((no_layout, plain), (spec, layout)):
                    t0 = time.perf_counter()
                    res = read_image(sc.image, detector, [spec_used], ReadConfig(conf=conf), crop_model=crop)
                    out.append((time.perf_counter() - t0) * 1000)
                found.append(len(res))
            rows.append(
                {
                    "size": f"{wh[0]} × {wh[1]}",
                    "gauges": gauges,
                    "detections": float(np.mean(found)),
                    "bare_ms": float(np.median(bare)),
                    "reader_ms": float(np.median(plain)),
                    "reader_layout_ms": float(np.median(layout)),
                }
            )
    return rows


def print_table(rows: list[dict], threads: int) -> None:
    print(f"\nSpeed on {threads} threads (median over the images; images a second = 1000 / ms)")
    print(
        "| image | gauges (found) | bare inference ms | reader ms (no layout) | reader / bare "
        "| images/s | reader ms (layout, dial refinement) | reader / bare | images/s |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['size']} | {r['gauges']} ({r['detections']:.1f}) | {r['bare_ms']:.0f} "
            f"| {r['reader_ms']:.0f} "
            f"| {r['reader_ms'] / r['bare_ms']:.2f} × | {1000 / r['reader_ms']:.1f} "
            f"| {r['reader_layout_ms']:.0f} | {r['reader_layout_ms'] / r['bare_ms']:.2f} × "
            f"| {1000 / r['reader_layout_ms']:.1f} |"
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
