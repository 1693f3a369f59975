"""One-photo onboarding benchmark: does cloning one labelled photo per new gauge type
teach the model those types, without losing the old ones?

New types: ``--types`` dials in the held-out style family (styles the bundled model
never saw), each with its own random scale, rendered as "photos" by the scene
renderer (cameras, clutter, lighting) with exact labels.  From each type one photo
(moderate tilt) is the labelled onboarding photo; ``--test`` other photos per type,
with other needle positions and cameras, are the held-out test set.  The old types
are generic synthetic scenes of the training styles (new seeds).

Steps: measure the model on both test sets; extract a clean face from each
onboarding photo; render ``--n`` clone scenes of them, mixed with ``--synthetic``
generic scenes (so the old types are rehearsed) and the onboarding photos
themselves; fine-tune the bundled weights for ``--epochs``; export; measure again.
Prints the before / after table and the time each step took.

Needs the ``train`` extra (torch, ultralytics) for the fine-tune.

Run: ``gauge bench clone --weights static/models/gauge-pose.pt --model static/models/gauge-pose.onnx``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from benchmarks.model import evaluate_synthetic, print_synthetic
from datasets.clone import extract_face, write_clone_set
from datasets.scene import SceneParams, random_spec, render_scene
from datasets.synthetic import random_style, render_face
from pipeline.detector import PoseModel


def type_source(seed: int, k: int):
    """A fixed new gauge type (held-out style and its own scale): photos of it at any reading."""
    rng = np.random.default_rng([seed, k, 99])
    spec, n_major = random_spec(rng, SceneParams())
    spec = spec.model_copy(update={"name": f"new-type-{k}"})
    style = random_style(rng, "heldout")
    style = type(style)(**{**style.__dict__, "major_ticks": n_major})

    def draw(r: np.random.Generator):
        position = float(r.uniform(0.0, 1.0))
        value = float(np.interp(position, spec.tick_table()[:, 0], spec.tick_table()[:, 1]))
        face = render_face(layout=spec.layout, position=position, spec=spec, size_px=384, style=style)
        return face, spec, value, position, "new-type"

    return draw, spec


def _summary_row(name: str, res: dict) -> dict:
    out = print_synthetic(name, res)
    rows = res["rows"]
    kpc = np.array([r["kerr_pct"] for r in rows]) if rows else np.zeros((0, 5))
    out["kp_median_pct"] = float(np.nanmedian(kpc)) if kpc.size else None
    out["tip_median_pct"] = float(np.nanmedian(kpc[:, 4])) if kpc.size else None
    return out


def _scenes(seed: int, types: int, test: int) -> tuple[list, list, list]:
    """One onboarding photo a new type (all keypoints visible), and the new and old
    types' test scenes."""
    sources = [type_source(seed, k) for k in range(types)]
    photo_params = SceneParams(max_gauges=1, max_tilt_deg=35.0, radius_frac=(0.18, 0.35), marker_prob=0.0)
    test_params = SceneParams(max_gauges=2, max_tilt_deg=60.0)
    photos = []
    for k, (src, _) in enumerate(sources):
        for attempt in range(20):
            sc = render_scene(np.random.default_rng([seed, k, 0, attempt]), photo_params, faces=src)
            if sc.gauges and np.all(sc.gauges[0].visibility == 2):
                photos.append(sc)
                break
        else:
            raise RuntimeError(f"no usable onboarding photo for type {k}")
    new_test = [
        render_scene(np.random.default_rng([seed, k, 1, i]), test_params, faces=src)
        for k, (src, _) in enumerate(sources)
        for i in range(test)
    ]
    old_test = [render_scene(np.random.default_rng([seed + 1, i]), test_params) for i in range(test * types)]
    return photos, new_test, old_test


def _clone_set(photos: list, ds: Path, *, n: int, synthetic: int, seed: int, timings: dict) -> None:
    """Onboarding: each photo's labelled gauge -> its clean face -> ``n`` clones (and
    ``synthetic`` generic scenes, the photos themselves) written to ``ds``."""
    from datasets.training import _progress
    from datasets.yolo_pose import PoseLabel

    t0 = time.perf_counter()
    faces = [extract_face(sc.image, sc.gauges[0].keypoints, sc.gauges[0].spec) for sc in photos]
    timings["extract faces"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    photo_labels = [
        (
            f"photo_{k}",
            sc.image,
            [PoseLabel(0, sc.gauges[0].box_xyxy, sc.gauges[0].keypoints, sc.gauges[0].visibility)],
        )
        for k, sc in enumerate(photos)
    ]
    write_clone_set(
        ds,
        faces,
        n=n,
        photos=photo_labels,
        seed=seed + 5,
        synthetic=synthetic,
        augment_prob=0.0,
        progress=_progress,
    )
    timings["render clones"] = time.perf_counter() - t0


def _print_onboarding(before: dict, after: dict, timings: dict, total_s: float) -> None:
    print(
        "| test set | model | keypoint median err (% radius) | tip median | median % FS | p90 % FS | "
        "unavailable | confident-but-wrong | det. recall |"
    )
    print("|---|---|---|---|---|---|---|---|---|")

    def f(v, unit=""):
        return "–" if v is None else f"{v:.2f}{unit}"

    for set_name in ("new types", "old types", "new types + dial refinement", "old types + dial refinement"):
        for label, res in (("before", before), ("after", after)):
            r = res[set_name]
            print(
                f"| {set_name} | {label} | {f(r['kp_median_pct'])} | {f(r['tip_median_pct'])} | "
                f"{f(r['median_fs'])} | {f(r['p90_fs'])} | {r['unavailable_pct']:.1f} % | "
                f"{r['confident_but_wrong_pct']:.1f} % | {r['recall'] * 100:.1f} % |"
            )
    print("\n| step | seconds |\n|---|---|")
    for k, v in timings.items():
        print(f"| {k} | {v:.0f} |")
    print(f"| **total** | {total_s:.0f} |")


def main(
    *,
    weights: Path,
    model: Path,
    out_dir: Path,
    types: int = 3,
    n: int = 300,
    synthetic: int = 150,
    test: int = 40,
    epochs: int = 8,
    imgsz: int = 320,
    seed: int = 20_000,
) -> int:
    from datasets.training import export_onnx, train

    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    photos, new_test, old_test = _scenes(seed, types, test)
    timings["render test sets"] = time.perf_counter() - t0

    def measure(onnx: Path, label: str) -> dict:
        """Each test set read from the model's skeleton, and through the dial refinement."""
        m = PoseModel(onnx, threads=2)
        out = {}
        for refine in (False, True):
            tag = " + dial refinement" if refine else ""
            for name, scenes in (("new types", new_test), ("old types", old_test)):
                res = evaluate_synthetic(m, scenes, two_pass=False, refine=refine)
                out[name + tag] = _summary_row(f"{label}{tag} / {name}", res)
        return out

    t0 = time.perf_counter()
    before = measure(model, "before")
    timings["measure before"] = time.perf_counter() - t0
    ds = out_dir / "clone-set"
    _clone_set(photos, ds, n=n, synthetic=synthetic, seed=seed, timings=timings)
    t0 = time.perf_counter()
    best = train(
        ds / "data.yaml",
        imgsz=imgsz,
        epochs=epochs,
        out=out_dir / "runs",
        name="clone-finetune",
        init_weights=weights,
        lr0=5e-4,
        mosaic=0.5,
    )
    tuned = export_onnx(best, out_dir / "clone-finetuned.onnx", imgsz=imgsz)
    timings["fine-tune + export"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    after = measure(tuned, "after")
    timings["measure after"] = time.perf_counter() - t0

    print(
        f"\n## One-photo onboarding: {types} new types, 1 photo each, {n} clones + {synthetic} "
        f"generic scenes, {epochs} epochs from {weights.name}"
    )
    _print_onboarding(before, after, timings, time.perf_counter() - t_start)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "clone_bench.json").write_text(
        json.dumps({"before": before, "after": after, "timings_s": timings}, indent=1, default=float)
    )
    return 0
