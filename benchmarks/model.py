"""Model benchmark: detection, keypoints, readings and time on held-out scenes.

Held-out synthetic sets are rendered in memory from seeds the training set never
used: ``heldout`` (a style family the model never saw: dotted ticks, numbers
outside the arc, sword needles, coloured faces) and ``train-style`` (the training
styles, new seeds).  The real photos' valid split (needle centre and tip only)
measures centre and tip PCK against the needle length.

For each model and inference mode it prints: detection recall / precision
(box IoU ≥ 0.5); keypoint error per point in px and in % of the dial radius
(PCK at 2 % and 5 %); OKS-AP with our sigmas; reading error in % of full scale
(median, p90, max) by tilt band, using the gauge's registered type as deployment
would; the unavailable rate; the confident-but-wrong rate (status ok and error
> 5 % FS); time per image of the whole reader versus bare onnxruntime inference.

Run: ``gauge bench model --model static/models/gauge-pose.onnx [--model other.onnx] [--n 150]``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.gate import MEASURING, WRONG_FS, print_gate_calibration
from benchmarks.speed import bare_ms
from datasets.training import KPT_OKS_SIGMAS
from pipeline.compat import require_our_datasets
from pipeline.config import DETECTION_CONF
from pipeline.detector import CropKeypointModel, PoseModel, letterbox_image, to_blob
from pipeline.inference import ReadConfig, read_image
from pipeline.reader import DEFAULT_PARAMS
from pipeline.schema import KEYPOINT_NAMES, GaugeSpec, Reason

TILT_BANDS = ((0, 20), (20, 40), (40, 60), (60, 71))
RADIUS_BANDS = ((0, 30), (30, 45), (45, 60), (60, 90), (90, float("inf")))
"""Tick-arc radius bands (pixels in the image) of the by-size table."""
SIGMAS = np.array(KPT_OKS_SIGMAS)


@dataclass
class Match:
    gt: object
    det: object
    image: np.ndarray
    reading: object = None
    """The timed pass's reading, where it was read with this gauge's own type."""


def box_iou(a: np.ndarray, b: np.ndarray) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def oks(pred: np.ndarray, gt: np.ndarray, vis: np.ndarray, area: float) -> float:
    """Object keypoint similarity (COCO), over the labelled points."""
    d2 = np.sum((pred - gt) ** 2, axis=1)
    e = d2 / ((2 * SIGMAS) ** 2 * (area + 1e-9) * 2)
    m = vis > 0
    return float(np.mean(np.exp(-e[m]))) if m.any() else 0.0


def oks_ap(per_image: list[tuple[list, list]]) -> float:
    """COCO-style AP over OKS thresholds 0.50:0.95.  ``per_image``: (detections as
    (score, keypoints), ground truths as (keypoints, visibility, area))."""
    aps = []
    n_gt = sum(len(g) for _, g in per_image)
    for t in np.arange(0.5, 0.96, 0.05):
        scored = []
        for dets, gts in per_image:
            used = set()
            for score, kp in sorted(dets, key=lambda d: -d[0]):
                best, best_j = t, None
                for j, (gk, gv, ga) in enumerate(gts):
                    if j in used:
                        continue
                    o = oks(kp, gk, gv, ga)
                    if o >= best:
                        best, best_j = o, j
                if best_j is not None:
                    used.add(best_j)
                scored.append((score, best_j is not None))
        scored.sort(key=lambda s: -s[0])
        tp = np.cumsum([s[1] for s in scored])
        fp = np.cumsum([not s[1] for s in scored])
        recall = tp / max(n_gt, 1)
        precision = tp / np.maximum(tp + fp, 1)
        ap = 0.0
        for r in np.linspace(0, 1, 101):
            p = precision[recall >= r]
            ap += (p.max() if p.size else 0.0) / 101
        aps.append(ap)
    return float(np.mean(aps))


def _match_rows(matches: list, refine: bool, refine_seed: str) -> tuple[list[dict], list]:
    """Every matched gauge read with its own registered type (what deployment does:
    the timed pass's reading where it used that type, else read again): its error,
    keypoint errors and refusal; and (error % FS or None, spread_fs, risk) of it read
    without its layout, the gates measuring, not refusing."""
    from pipeline.inference import read_detection
    from pipeline.reader import DEFAULT_PARAMS

    rows, gated = [], []
    for m in matches:
        r = m.reading
        if r is None:
            r = read_detection(
                m.image, m.det, m.gt.spec, "auto", DEFAULT_PARAMS, refine, None, refine_seed=refine_seed
            )
        if m.det.keypoints_perturbed_xy is not None:
            spec = m.gt.spec.model_copy(update={"layout": None})
            rn = read_detection(m.image, m.det, spec, "auto", MEASURING, refine, None)
            err = abs(rn.value - m.gt.value) / (spec.max_value - spec.min_value) * 100 if rn.ok else None
            gated.append((err, float("inf") if rn.spread_fs is None else rn.spread_fs, rn.risk))
        fs = m.gt.spec.max_value - m.gt.spec.min_value
        err = abs(r.value - m.gt.value) / fs * 100.0 if r.ok else None
        radius = float(np.mean(np.linalg.norm(m.gt.keypoints[:3] - m.gt.keypoints[3], axis=1)))
        used = r.skeleton.xy() if r.skeleton is not None else m.det.keypoints_xy
        kerr = np.linalg.norm(used - m.gt.keypoints, axis=1)
        kerr[m.gt.visibility == 0] = np.nan
        rows.append(
            {
                "tilt": m.gt.camera["tilt_deg"],
                "radius_px": radius,
                "err": err,
                "kerr_px": kerr,
                "kerr_pct": kerr / radius * 100,
                "refined": "dial_refined" in r.flags,
                "crop_fallback": "crop_keypoints" in r.flags,
                "why": None
                if r.ok
                else (r.flags[0] if r.reason == Reason.DIAL_NOT_FOUND else r.reason.value),
            }
        )
    return rows, gated


def evaluate_synthetic(
    model: PoseModel,
    scenes: list,
    *,
    two_pass: bool,
    refine: bool = False,
    crop: CropKeypointModel | None = None,
    refine_seed: str = "detector",
) -> dict:
    """Detection, keypoints, readings (each gauge with its registered type) and time
    of the reader on ``scenes``; with ``crop`` the second stage places the keypoints
    (as ``gauge read`` does by default), its bare inference timed with the detector's,
    and each matched gauge is also read without its layout with the self-consistency
    gate measuring, not refusing (``gated``: error % FS or None, ``spread_fs``)."""
    matches: list[Match] = []
    n_gt = n_det = 0
    ap_input = []
    t_reader, t_bare = [], []
    for scene in scenes:
        gts = scene.gauges
        n_gt += len(gts)
        img = scene.image
        t0 = time.perf_counter()
        results = read_image(
            img,
            model,
            [gts[0].spec] if gts else [GaugeSpec()],
            ReadConfig(two_pass=two_pass, refine=refine, refine_seed=refine_seed),
            crop_model=crop,
        )
        t_reader.append(time.perf_counter() - t0)
        if two_pass or crop is None:
            blob = to_blob(letterbox_image(img, model.input_hw)[0])
            t1 = time.perf_counter()
            model.infer(blob)
            t_bare.append(time.perf_counter() - t1)
        else:
            t_bare.append(bare_ms(model, crop, img, DETECTION_CONF) / 1000)
        n_det += len(results)
        used: set[int] = set()
        for res in sorted(results, key=lambda r: -r.detection.score):
            ious = [
                box_iou(res.detection.box_xyxy, g.box_xyxy) if j not in used else 0.0
                for j, g in enumerate(gts)
            ]
            if ious and max(ious) >= 0.5:
                j = int(np.argmax(ious))
                used.add(j)
                same = res.spec is gts[j].spec
                matches.append(Match(gts[j], res.detection, img, res.reading if same else None))
        ap_input.append(
            (
                [(r.detection.score, r.detection.keypoints_xy) for r in results],
                [(g.keypoints, g.visibility, float(np.prod(g.box_xyxy[2:] - g.box_xyxy[:2]))) for g in gts],
            )
        )
    rows, gated = _match_rows(matches, refine, refine_seed)
    return {
        "recall": len(matches) / max(n_gt, 1),
        "precision": len(matches) / max(n_det, 1),
        "n_gt": n_gt,
        "n_det": n_det,
        "oks_ap": oks_ap(ap_input),
        "rows": rows,
        "t_reader_ms": 1000 * float(np.median(t_reader)),
        "t_bare_ms": 1000 * float(np.median(t_bare)),
        "gated": gated,
    }


def direction_err_deg(pc: np.ndarray, pt: np.ndarray, c: np.ndarray, t: np.ndarray) -> float:
    """Angle (degrees) between the needle found (centre ``pc`` → tip ``pt``) and the
    labelled one (``c`` → ``t``)."""
    u, v = pt - pc, t - c
    cos = float(u @ v / max(np.linalg.norm(u) * np.linalg.norm(v), 1e-9))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def evaluate_real(model: PoseModel, samples: list, *, two_pass: bool, refine: bool = False) -> dict:
    """Centre and tip against the real photos' needle labels.  With ``refine``, the
    dial refinement's needle and pivot (:func:`pipeline.refine.find_needle`, from
    the model's box and centre: the photos' scales are not registered), else the
    model's own keypoints; a needle the refinement does not find counts as missed."""
    from pipeline.images import load_image
    from pipeline.refine import find_needle

    centre_err, tip_err, dir_err, found = [], [], [], 0
    n = 0
    for smp in samples:
        img = load_image(smp.image_path)
        dets = model.predict_two_pass(img) if two_pass else model.predict(img)
        for lbl in smp.labels:
            n += 1
            c, t = lbl.keypoints[3], lbl.keypoints[4]
            length = float(np.linalg.norm(t - c))
            if not dets:
                continue
            d = min(dets, key=lambda d: float(np.linalg.norm(d.keypoints_xy[3] - c)))
            if np.linalg.norm(d.keypoints_xy[3] - c) > length:
                continue
            pc, pt = d.keypoints_xy[3], d.keypoints_xy[4]
            if refine:
                nf = find_needle(img, d.box_xyxy, pc)
                if nf.centre_xy is None or nf.tip_xy is None:
                    continue
                pc, pt = nf.centre_xy, nf.tip_xy
            found += 1
            centre_err.append(np.linalg.norm(pc - c) / length * 100)
            tip_err.append(np.linalg.norm(pt - t) / length * 100)
            dir_err.append(direction_err_deg(pc, pt, c, t))
    ce, te, de = np.array(centre_err), np.array(tip_err), np.array(dir_err)

    def pck(e: np.ndarray, thr: float) -> float:
        return float(np.sum(e <= thr) / max(n, 1) * 100)

    return {
        "n": n,
        "found": found,
        "centre_pck5": pck(ce, 5),
        "centre_pck10": pck(ce, 10),
        "tip_pck5": pck(te, 5),
        "tip_pck10": pck(te, 10),
        "centre_median": float(np.median(ce)) if ce.size else float("nan"),
        "tip_median": float(np.median(te)) if te.size else float("nan"),
        "direction_within_3": pck(de, 3),
        "direction_within_10": pck(de, 10),
        "direction_median": float(np.median(de)) if de.size else float("nan"),
    }


def _fmt(v: float, spec: str = ".2f") -> str:
    return "–" if v is None or not np.isfinite(v) else format(v, spec)


def _rates(sel: list) -> tuple[np.ndarray, float, float]:
    """The ok readings' errors (% FS) of rows ``sel``, and the unavailable and
    confident-but-wrong rates (% of the rows)."""
    e = np.array([r["err"] for r in sel if r["err"] is not None])
    n = max(len(sel), 1)
    return e, 100 * (len(sel) - len(e)) / n, 100 * float(np.sum(e > WRONG_FS)) / n


def print_synthetic(name: str, res: dict) -> dict:
    rows = res["rows"]
    n = len(rows)
    _, unav, cbw = _rates(rows)
    print(f"\n### {name}")
    n_ref = sum(r.get("refined", False) for r in rows)
    if n_ref:
        n_fb = sum(r.get("crop_fallback", False) for r in rows)
        print(
            f"dial refinement found {n_ref} of {n} matched gauges (keypoints below: the skeleton read); "
            f"{n_fb} more read from the crop model's keypoints where it found none"
        )
    print(
        f"detection recall {res['recall'] * 100:.1f} % ({res['n_gt']} gauges), precision "
        f"{res['precision'] * 100:.1f} % ({res['n_det']} detections), OKS-AP {res['oks_ap']:.3f}"
    )
    _print_keypoint_errors(rows)
    print("| tilt | gauges | median % FS | p90 | max | unavailable | confident-but-wrong |")
    print("|---|---|---|---|---|---|---|")
    for lo, hi in (*TILT_BANDS, (0, 61)):
        sel = [r for r in rows if lo <= r["tilt"] < hi]
        e, un, wrong = _rates(sel)
        label = f"{lo}–{hi - 1}°" if (lo, hi) != (0, 61) else "**0–60°**"
        print(
            f"| {label} | {len(sel)} | {_fmt(np.median(e) if e.size else None)} | "
            f"{_fmt(np.percentile(e, 90) if e.size else None)} | {_fmt(e.max() if e.size else None)} | "
            f"{un:.1f} % | {wrong:.1f} % |"
        )
    # The same gauges (tilt up to 60°) by the size of their tick arc in the image:
    # what a camera must give for the dial to be read.
    print("| tick-arc radius (tilt ≤ 60°) | gauges | median % FS | p90 | unavailable | confident-but-wrong |")
    print("|---|---|---|---|---|---|")
    by_radius = {}
    for lo, hi in RADIUS_BANDS:
        sel = [r for r in rows if r["tilt"] < 61 and lo <= r["radius_px"] < hi]
        e, un, wrong = _rates(sel)
        label = f"{lo}–{hi - 1} px" if np.isfinite(hi) else f"≥ {lo} px"
        by_radius[label] = {"gauges": len(sel), "unavailable_pct": un, "confident_but_wrong_pct": wrong}
        print(
            f"| {label} | {len(sel)} | {_fmt(np.median(e) if e.size else None)} | "
            f"{_fmt(np.percentile(e, 90) if e.size else None)} | {un:.1f} % | {wrong:.1f} % |"
        )
    _print_reasons(rows)
    print(
        f"time per image: reader {res['t_reader_ms']:.1f} ms, bare inference {res['t_bare_ms']:.1f} ms "
        f"(ratio {res['t_reader_ms'] / max(res['t_bare_ms'], 1e-9):.2f})"
    )
    if res["gated"]:
        print_gate_calibration(res["gated"], DEFAULT_PARAMS.max_spread_fs)
    e, un, wrong = _rates([r for r in rows if r["tilt"] < 61])
    return {
        "recall": res["recall"],
        "precision": res["precision"],
        "oks_ap": res["oks_ap"],
        "median_fs": float(np.median(e)) if e.size else None,
        "p90_fs": float(np.percentile(e, 90)) if e.size else None,
        "unavailable_pct": un,
        "confident_but_wrong_pct": wrong,
        "t_reader_ms": res["t_reader_ms"],
        "t_bare_ms": res["t_bare_ms"],
        "all_unavailable_pct": unav,
        "all_cbw_pct": cbw,
        "by_radius": by_radius,
    }


def _print_keypoint_errors(rows: list[dict]) -> None:
    """Each keypoint's error on the matched gauges (px and % of the tick-arc radius)."""
    kpx = np.array([r["kerr_px"] for r in rows]) if rows else np.zeros((0, 5))
    kpc = np.array([r["kerr_pct"] for r in rows]) if rows else np.zeros((0, 5))
    print("| point | median px | median % radius | PCK@2% | PCK@5% |\n|---|---|---|---|---|")
    for k, nm in enumerate(KEYPOINT_NAMES):
        col = kpc[:, k][np.isfinite(kpc[:, k])] if len(kpc) else np.zeros(0)
        colpx = kpx[:, k][np.isfinite(kpx[:, k])] if len(kpx) else np.zeros(0)
        if not col.size:
            print(f"| {nm} | – | – | – | – |")
            continue
        print(
            f"| {nm} | {np.median(colpx):.2f} | {np.median(col):.2f} | {np.mean(col <= 2) * 100:.1f} | "
            f"{np.mean(col <= 5) * 100:.1f} |"
        )


def _print_reasons(rows: list[dict]) -> None:
    """The refusals' reasons, most frequent first, in % of the matched gauges."""
    whys: dict[str, int] = {}
    for r in rows:
        if r.get("why"):
            whys[r["why"]] = whys.get(r["why"], 0) + 1
    if whys:
        top = sorted(whys.items(), key=lambda kv: -kv[1])
        print("unavailable, why: " + ", ".join(f"{k} {100 * v / max(len(rows), 1):.1f} %" for k, v in top))


def _plot_error_vs_tilt(by_tilt: dict[str, list], path: Path) -> None:
    """Median reading error of the ok readings per tilt band, one line per model and
    mode, one panel per scene set (log scale); bands with no ok reading are gaps."""
    import cv2

    from .plot import Series, line_plot

    mids = np.array([(lo + hi - 1) / 2 for lo, hi in TILT_BANDS], dtype=float)
    panels = []
    for set_name, runs in by_tilt.items():
        series = []
        for label, rows in runs:
            med = []
            for lo, hi in TILT_BANDS:
                e = [r["err"] for r in rows if lo <= r["tilt"] < hi and r["err"] is not None]
                med.append(float(np.median(e)) if e else np.nan)
            series.append(Series(label, mids, np.array(med)))
        panels.append((f"{set_name}: median error of ok readings", series))
    if panels:
        img = line_plot(panels, xlabel="tilt (deg)", ylabel="median error, % FS (log)", log_y=True)
        cv2.imwrite(str(path), img)
        print(f"wrote {path}")


def _print_real(key: str, rr: dict, refine: bool) -> None:
    """The real photos' table of :func:`evaluate_real`."""
    what = "the refinement's needle and pivot" if refine else "the model's centre and tip"
    print(f"\n### {key} / real photos, valid split ({rr['n']} needles, {rr['found']} found; {what})")
    print("| point | PCK@5% needle length | PCK@10% | median error % |\n|---|---|---|---|")
    print(f"| center | {rr['centre_pck5']:.1f} | {rr['centre_pck10']:.1f} | {_fmt(rr['centre_median'])} |")
    print(f"| tip | {rr['tip_pck5']:.1f} | {rr['tip_pck10']:.1f} | {_fmt(rr['tip_median'])} |")
    med = _fmt(rr["direction_median"], ".1f")
    print(
        f"needle direction within 3° of the label: {rr['direction_within_3']:.1f} % of needles, "
        f"within 10°: {rr['direction_within_10']:.1f} % (median {med}° of those found)"
    )


def main(
    *,
    models: list[Path],
    out_dir: Path,
    n: int = 150,
    seed: int = 10_000,
    real_root: Path | None = None,
    threads: int = 2,
    modes: tuple[tuple[bool, bool], ...] = ((False, False), (False, True), (True, False)),
    at_rest: bool = False,
    crop_path: Path | None = None,
    refine_seed: str = "detector",
) -> int:
    """``modes``: (two_pass, dial refinement) pairs to measure.  ``at_rest``: a third
    set whose needles rest on the start or end mark (seed + 2, both families).
    ``crop_path``: the second stage (the reader's default), or None for the
    detector's own keypoints; with it the speed table (:mod:`benchmarks.speed`)
    ends the report."""
    require_our_datasets()
    from datasets.real_needles import load_split
    from datasets.scene import SceneParams, render_scene

    t0 = time.perf_counter()
    sets = {
        "heldout-style": [
            render_scene(np.random.default_rng([seed, i]), SceneParams(family="heldout")) for i in range(n)
        ],
        "train-style": [render_scene(np.random.default_rng([seed + 1, i]), SceneParams()) for i in range(n)],
    }
    if at_rest:
        sets["needle-at-rest"] = [
            render_scene(
                np.random.default_rng([seed + 2, i]),
                SceneParams(family="heldout" if i % 2 else "train", rest_prob=1.0),
            )
            for i in range(n)
        ]
    print(f"rendered {sum(map(len, sets.values()))} held-out scenes in {time.perf_counter() - t0:.0f} s")
    real = []
    if real_root is not None and real_root.is_dir():
        for sub, split in (("pressure-gauges-v2", "valid"), ("labell-v5", "valid"), ("labell-v5", "test")):
            if (real_root / sub / split).is_dir():
                real += load_split(real_root / sub, split)
    summary: dict = {}
    by_tilt: dict[str, list] = {}
    crop = None if crop_path is None else CropKeypointModel(crop_path, threads=threads)
    for path in models:
        model = PoseModel(path, threads=threads)
        for two_pass, refine in modes:
            mode = ("two-pass" if two_pass else "one-pass") + (" + dial refinement" if refine else "")
            mode += "" if crop is None else f" + {crop_path.stem}"
            mode += (
                f" (refinement seeded by the {refine_seed}'s centre)" if refine and crop is not None else ""
            )
            key = f"{path.name} {mode} @{model.input_hw[0]}"
            for set_name, scenes in sets.items():
                res = evaluate_synthetic(
                    model, scenes, two_pass=two_pass, refine=refine, crop=crop, refine_seed=refine_seed
                )
                summary[f"{key} / {set_name}"] = print_synthetic(f"{key} / {set_name}", res)
                by_tilt.setdefault(set_name, []).append((f"{path.stem} {mode}", res["rows"]))
            if real:
                rr = evaluate_real(model, real, two_pass=two_pass, refine=refine)
                summary[f"{key} / real valid"] = rr
                _print_real(key, rr, refine)
    if crop is not None:
        from benchmarks.speed import measure, print_table

        print_table(measure(PoseModel(models[0], threads=threads), crop), threads)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "model_bench.json").write_text(json.dumps(summary, indent=1))
    _plot_error_vs_tilt(by_tilt, out_dir / "model_error_vs_tilt.png")
    print(f"\nwrote {out_dir / 'model_bench.json'} ({time.perf_counter() - t0:.0f} s)")
    return 0
