"""``gauge bench crop``: the second-stage crop keypoint model against the detector's
own keypoints, on the real development set and on fresh synthetic scenes.

Real development set: ``../shared/data/real-needles/*/valid`` (never trained on).
Each labelled needle is matched to the stage-1 detection whose box holds its
centre (the detector run with a low threshold, ``--conf``: on real photos its
scores are low, see its model card); the crop model reads that box.  Errors are
in % of the labelled needle length, the needle direction in degrees.  A row with
the label's own box (a square about the labelled centre) is shown for reference
only: it hands the model the centre.  The labelled centre is the needle
polygon's wide end, short of the pivot the needle turns about (the model is
taught the pivot); a second table measures the centre against the pivot as
:func:`datasets.real_needles.with_marks_pivots` estimates it, where it does.

Synthetic: fresh scenes (seeds not trained on), the training style and the
held-out style; keypoint errors in % of the tick-arc radius, with the true boxes
and with the detector's.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from benchmarks.eye import evaluate_eye, print_eye
from benchmarks.gate import MEASURING, Gated, fitted_max_risk, passes, print_gate_calibration, reading_rates
from benchmarks.model import direction_err_deg as _direction_err_deg
from benchmarks.real_at_rest import AT_REST, needle_key
from datasets.crop_pool import box_holding
from datasets.eye_labels import load_eye_labels
from datasets.real_needles import with_marks_pivots
from pipeline.config import DEFAULT_NEEDLE_MODEL
from pipeline.detector import CropKeypointModel, PoseModel
from pipeline.errors import GeometryError
from pipeline.reader import DEFAULT_PARAMS
from pipeline.refine import dial_view
from pipeline.schema import KEYPOINT_NAMES


def _direction_spread_deg(kps: np.ndarray) -> float:
    """Largest deviation (degrees) of the needle's direction (centre → tip) of (P, 5, 2)
    keypoints from their circular mean."""
    v = kps[:, 4] - kps[:, 3]
    a = np.arctan2(v[:, 1], v[:, 0])
    mean = np.arctan2(np.sin(a).mean(), np.cos(a).mean())
    return float(np.degrees(np.abs((a - mean + np.pi) % (2 * np.pi) - np.pi)).max())


def _summary(r: dict[str, list], n: int) -> dict:
    """One row of :func:`evaluate_real`: its centre (``c``), tip (``t``), direction (``d``)
    and pivot (``p``) errors over ``n`` labelled needles."""
    ce, te, de, pe = (np.array(r[k]) for k in "ctdp")
    both = (ce <= 10) & (te <= 10)
    has_pivot = np.isfinite(pe)
    n_pivot = int(has_pivot.sum())
    return {
        "n": n,
        "found": int(ce.size),
        "centre_within_10": float(np.sum(ce <= 10) / max(n, 1) * 100),
        "tip_within_10": float(np.sum(te <= 10) / max(n, 1) * 100),
        "both_within_10": float(np.sum(both) / max(n, 1) * 100),
        "direction_within_3": float(np.sum(de <= 3) / max(n, 1) * 100),
        "direction_within_10": float(np.sum(de <= 10) / max(n, 1) * 100),
        "centre_median": float(np.median(ce)) if ce.size else float("nan"),
        "tip_median": float(np.median(te)) if te.size else float("nan"),
        "direction_median": float(np.median(de)) if de.size else float("nan"),
        "pivot_n": n_pivot,
        "pivot_within_10": float(np.sum(pe[has_pivot] <= 10) / max(n_pivot, 1) * 100),
        "pivot_both_within_10": float(
            np.sum((pe[has_pivot] <= 10) & (te[has_pivot] <= 10)) / max(n_pivot, 1) * 100
        ),
        "pivot_median": float(np.median(pe[has_pivot])) if n_pivot else float("nan"),
        "base_within_10_same": float(np.sum(ce[has_pivot] <= 10) / max(n_pivot, 1) * 100),
    }


def _line_fit_candidates(img: np.ndarray, d, k: np.ndarray) -> list:
    """The dial refinement's needle line (found over all directions), seeded by the
    detector's centre and by the crop model's (``k``, its keypoints (5, 2)); and
    "polished": the crop model's centre, its needle turned to the line's direction
    where the two agree within 10 degrees.  (row name, centre, tip) each."""
    from pipeline.refine import find_needle

    out = []
    for name, seed in (("detector_needle", d.keypoints_xy[3]), ("crop_needle", k[3])):
        nf = find_needle(img, d.box_xyxy, seed)
        found = nf.centre_xy is not None and nf.tip_xy is not None
        if found:
            out.append((name, nf.centre_xy, nf.tip_xy))
        if name == "crop_needle":
            tip = k[4]
            if found and _direction_err_deg(nf.centre_xy, nf.tip_xy, k[3], k[4]) <= 10:
                u = (nf.tip_xy - nf.centre_xy) / max(float(np.linalg.norm(nf.tip_xy - nf.centre_xy)), 1e-9)
                tip = k[3] + u * float(np.linalg.norm(k[4] - k[3]))  # the line's direction, its length kept
            out.append(("crop_polished", k[3], tip))
    return out


def evaluate_real(detector: PoseModel, crop: CropKeypointModel, samples: list, *, conf: float) -> dict:
    """Rows ``detector`` (its own keypoints), ``crop`` (crop model on the stage-1 box)
    and ``crop_label_box`` (on the label's box, reference): centre / tip errors in % of
    the needle length and direction errors, over every labelled needle."""
    from pipeline.images import load_image
    from pipeline.inference import read_detection
    from pipeline.schema import GaugeSpec, Method

    # The same model with the tip left where the keypoint head puts it (its row).
    keypoints_only = CropKeypointModel(
        crop.path, needle_from_mask=False, marks_at_peak=crop.marks_at_peak, needle_strip=None
    )
    names = (
        "crop_median_keypoints",
        "crop_median_no_strip",
        "detector",
        "detector_needle",
        "crop",
        "crop_median",
        "crop_needle",
        "crop_polished",
        "crop_label_box",
    )
    rows: dict[str, dict[str, list]] = {k: {"c": [], "t": [], "d": [], "p": []} for k in names}
    spread_vs_err: list[tuple[float, float]] = []
    gate_vs_err: list[tuple[float, float, float]] = []  # spread_fs, risk, direction error
    at_rest: list[float | None] = []  # the reading (0-1, no gate) of each needle at rest found
    at_rest_gates: list[tuple[float, float]] = []  # spread_fs, risk
    n = 0
    for smp in samples:
        img = load_image(smp.image_path)
        dets = detector.predict(img, conf=conf)
        pivots = with_marks_pivots(img, smp.labels, smp.image_path.parents[2].name)[0]
        for j, (lbl, piv) in enumerate(zip(smp.labels, pivots, strict=True)):
            n += 1
            c, t = lbl.keypoints[3], lbl.keypoints[4]
            pivot = piv.keypoints[3] if piv.visibility[3] > 0 else None
            length = float(np.linalg.norm(t - c))
            ref = crop.predict(img, lbl.box_xyxy[None])[0].keypoints_xy
            cands = [("crop_label_box", ref[3], ref[4])]
            d = box_holding(dets, c)
            if d is not None:
                (rd,) = crop.refine_detections(img, [d])
                perturbed = rd.keypoints_perturbed_xy
                k = perturbed[0]  # PERTURBATIONS[0] is the crop itself
                spread_vs_err.append((_direction_spread_deg(perturbed), _direction_err_deg(k[3], k[4], c, t)))
                # The reader's own gate on this gauge, with a nominal 0-1 scale and no
                # layout (the sources give no scale): its spread against the direction error.
                r = read_detection(img, rd, GaugeSpec(), Method.AUTO, MEASURING, True, None)
                spread = float("inf") if r.spread_fs is None else r.spread_fs
                risk = np.inf if r.risk is None else r.risk
                err = _direction_err_deg(rd.keypoints_xy[3], rd.keypoints_xy[4], c, t)
                gate_vs_err.append((spread, risk, err))
                if needle_key(smp.image_path, j) in AT_REST:
                    at_rest.append(r.value if r.ok else None)
                    at_rest_gates.append((spread, risk))
                med = rd.keypoints_xy
                cands += [("detector", d.keypoints_xy[3], d.keypoints_xy[4]), ("crop", k[3], k[4])]
                cands.append(("crop_median", med[3], med[4]))
                (kd,) = keypoints_only.refine_detections(img, [d])
                cands.append(("crop_median_keypoints", kd.keypoints_xy[3], kd.keypoints_xy[4]))
                if crop.needle_strip is not None:  # the crop model's own crops, before the strip
                    own = np.median(perturbed, axis=0)
                    cands.append(("crop_median_no_strip", own[3], own[4]))
            if d is not None:
                cands += _line_fit_candidates(img, d, k)
            for name, pc, pt in cands:
                rows[name]["p"].append(np.nan if pivot is None else np.linalg.norm(pc - pivot) / length * 100)
                rows[name]["c"].append(np.linalg.norm(pc - c) / length * 100)
                rows[name]["t"].append(np.linalg.norm(pt - t) / length * 100)
                rows[name]["d"].append(_direction_err_deg(pc, pt, c, t))
    out = {name: _summary(r, n) for name, r in rows.items()}
    out["spread_vs_error"] = spread_vs_err
    out["gate_vs_error"] = gate_vs_err
    out["at_rest"] = (at_rest, at_rest_gates)
    return out


def _read_without_layout(kp: np.ndarray, g, image: np.ndarray) -> float | None:
    """Error (% FS) of reading skeleton ``kp`` (5, 2) with the gauge's scale but no
    registered layout (virtual points), or None when unavailable."""
    from pipeline.reader import read_skeleton
    from pipeline.schema import Skeleton

    spec = g.spec.model_copy(update={"layout": None})
    h, w = image.shape[:2]
    r = read_skeleton(Skeleton.from_xy(kp), spec, image=image, find_view=dial_view, image_wh=(w, h))
    if not r.ok:
        return None
    return abs(r.value - g.value) / (spec.max_value - spec.min_value) * 100


def evaluate_synthetic(detector: PoseModel, crop: CropKeypointModel, scenes: list, *, conf: float) -> dict:
    """Median and 90th-percentile keypoint errors (% of the tick-arc radius) per
    keypoint: the detector's own, the crop model on the true box and on the detector's
    box (plain crop, and the median of the perturbed crops the reader uses); and
    readings without a layout (virtual points): from the detector's keypoints, and
    the reader's own path from the crop model's (:func:`pipeline.inference.read_detection`,
    the gate measuring but not refusing) with each reading's ``spread_fs``."""
    from pipeline.inference import read_detection
    from pipeline.schema import Method

    errs: dict[str, list] = {"detector": [], "crop_true_box": [], "crop": [], "crop_median": []}
    readings: dict[str, list] = {"detector": [], "crop": []}
    gated: Gated = []  # (error % FS or None, spread_fs, risk) of the reader's path
    n, found = 0, 0
    for sc in scenes:
        dets = crop.refine_detections(sc.image, detector.predict(sc.image, conf=conf))
        for g in sc.gauges:
            if not np.all(g.visibility > 0):
                continue
            n += 1
            kp = g.keypoints
            radius = float(np.mean(np.linalg.norm(kp[:3] - kp[3], axis=1)))
            try:
                k = crop.predict(sc.image, g.box_xyxy[None])[0].keypoints_xy
            except GeometryError:
                continue
            errs["crop_true_box"].append(np.linalg.norm(k - kp, axis=1) / radius * 100)
            d = box_holding(dets, kp[3])
            if d is None or d.keypoints_perturbed_xy is None:
                continue
            found += 1
            errs["detector"].append(np.linalg.norm(d.detector_keypoints_xy - kp, axis=1) / radius * 100)
            errs["crop"].append(np.linalg.norm(d.keypoints_perturbed_xy[0] - kp, axis=1) / radius * 100)
            errs["crop_median"].append(np.linalg.norm(d.keypoints_xy - kp, axis=1) / radius * 100)
            readings["detector"].append(_read_without_layout(d.detector_keypoints_xy, g, sc.image))
            spec = g.spec.model_copy(update={"layout": None})
            r = read_detection(sc.image, d, spec, Method.AUTO, MEASURING, True, None)
            err = abs(r.value - g.value) / (spec.max_value - spec.min_value) * 100 if r.ok else None
            readings["crop"].append(err)
            gated.append((err, float("inf") if r.spread_fs is None else r.spread_fs, r.risk))
    out = {"n": n, "found": found, "no_layout": {}, "gated": gated}
    for name, rs in readings.items():
        out["no_layout"][name] = reading_rates(rs)
    for name, e in errs.items():
        a = np.array(e).reshape(-1, 5)
        out[name] = {
            "median": np.median(a, axis=0).tolist() if len(a) else [float("nan")] * 5,
            "p90": np.percentile(a, 90, axis=0).tolist() if len(a) else [float("nan")] * 5,
            "within_10": (np.mean(a <= 10, axis=0) * 100).tolist() if len(a) else [float("nan")] * 5,
        }
    return out


def print_real_gate(rows: list[tuple[float, float, float]], params) -> None:
    """The reader's gates on the real development set: read with a nominal scale and
    no layout, kept by a threshold on the perturbed readings' spread (``spread_fs``)
    alone, and by the reader's gates (``params``: the spread cap, then the risk),
    against the needle direction's error (a needle 1 % of a 270° sweep off is 2.7° off)."""
    a = np.array(rows, float).reshape(-1, 3)
    spread, risk, err = a.T
    read = np.isfinite(spread)
    print(
        f"\nThe reader's gates on the real set (nominal 0-1 scale, no layout): {read.sum()} of "
        f"{len(a)} needles give a reading at all"
    )
    print("| keep | kept | kept direction ≤ 3° | kept > 10° (wrong) |")
    print("|---|---|---|---|")
    cap, top = params.max_spread_fs, fitted_max_risk(params)
    ways = [(f"spread ≤ {t:g} %", t, None) for t in (0.5, 1.0, 1.5, 2.0, 3.0, 5.0)]
    ways += [(f"the reader's: spread ≤ {cap} %, risk ≤ {top}", cap, top), ("all", None, None)]
    for label, tau, max_risk in ways:
        keep = read & np.array([passes(s, r, tau, max_risk) for s, r in zip(spread, risk, strict=True)], bool)
        kept = err[keep]
        if not kept.size:
            print(f"| {label} | 0 % | – | – |")
            continue
        print(
            f"| {label} | {keep.sum() / max(len(a), 1) * 100:.0f} % | {np.mean(kept <= 3) * 100:.0f} % "
            f"| {np.mean(kept > 10) * 100:.0f} % |"
        )


def print_at_rest(values: list[float | None], gates: list[tuple[float, float]], params) -> None:
    """Readings (nominal 0-1 scale, no layout) of the needles at rest on their start mark
    (:data:`benchmarks.real_at_rest.AT_REST`, judged by eye): right at 0, wrong where
    more than 5 % of the sweep, with the reader's gates (``params``), the spread
    threshold used before the reliability gate, and none."""
    print(
        f"\nNeedles at rest on the scale's start (judged by eye, {len(AT_REST)}; {len(values)} found "
        "by stage 1), read with a nominal 0-1 scale and no layout: the start mark decides"
    )
    print("| gate | read | right (≤ 3 %) | wrong (> 5 %) |")
    print("|---|---|---|---|")
    cap, top = params.max_spread_fs, fitted_max_risk(params)
    for label, tau, max_risk in (
        (f"the reader's (spread ≤ {cap} %, risk ≤ {top})", cap, top),
        ("spread ≤ 1.5 % alone (the gate before the reliability gate)", 1.5, None),
        ("none", None, None),
    ):
        kept = [
            v
            for v, (s, r) in zip(values, gates, strict=True)
            if v is not None and passes(s, r, tau, max_risk)
        ]
        a = np.array(kept, float)
        print(f"| {label} | {len(a)} | {int(np.sum(a <= 0.03))} | {int(np.sum(a > 0.05))} |")


def print_spread_calibration(pairs: list[tuple[float, float]]) -> None:
    """How the needle direction's spread over the perturbed crops (``PERTURBATIONS``)
    tells its error: per band of spread, and what refusing above a threshold keeps."""
    a = np.array(pairs, float).reshape(-1, 2)
    spread, err = a[:, 0], a[:, 1]
    print(
        "\nSelf-consistency: the needle direction's largest deviation over the 7 perturbed crops "
        "(turned ±8°, scaled 0.9 / 1.1, shifted 4 %) against its error"
    )
    print("| spread | needles | direction ≤ 3° | ≤ 10° | median error ° |")
    print("|---|---|---|---|---|")
    for lo, hi in ((0, 2), (2, 5), (5, 10), (10, 1e9)):
        sel = (spread >= lo) & (spread < hi)
        e = err[sel]
        band = f"{lo}–{hi}°" if hi < 1e9 else f"≥ {lo}°"
        if not e.size:
            print(f"| {band} | 0 | – | – | – |")
            continue
        print(
            f"| {band} | {e.size} | {np.mean(e <= 3) * 100:.0f} % | {np.mean(e <= 10) * 100:.0f} % "
            f"| {np.median(e):.1f} |"
        )
    print("| refuse spread above | kept | kept ≤ 3° | kept > 10° (wrong) |")
    print("|---|---|---|---|")
    for tau in (2, 3, 5, 8):
        kept = err[spread <= tau]
        if kept.size:
            print(
                f"| {tau}° | {kept.size / max(err.size, 1) * 100:.0f} % | {np.mean(kept <= 3) * 100:.0f} % "
                f"| {np.mean(kept > 10) * 100:.0f} % |"
            )
    ranks = lambda x: np.argsort(np.argsort(x))  # noqa: E731
    if err.size > 2:
        rho = np.corrcoef(ranks(spread), ranks(err))[0, 1]
        print(f"rank correlation of spread and error: {rho:+.2f} over {err.size} needles")


def print_pivot_table(res: dict) -> None:
    """The centre against the pivot estimate (not the polygon's wide end), the rows
    that place a centre of their own."""
    r0 = res["crop_median"]
    print(
        f"\nThe centre against the needle's pivot, on the {r0['pivot_n']} needles whose pivot "
        "datasets.real_needles.with_marks_pivots estimates (the marks' centre, else the source's "
        "median offset behind the polygon): % of the labelled needle length"
    )
    print(
        "| keypoints from | centre ≤10 % of the pivot | of the polygon's end "
        "| both ≤10 % (pivot) | median % |"
    )
    print("|---|---|---|---|---|")
    for name, label in (
        ("detector", "detector"),
        ("crop", "crop model on the detector's box"),
        ("crop_median", "crop model, median of 7 perturbed crops (the reader's)"),
        ("crop_median_no_strip", "the same without the needle strip"),
        ("crop_label_box", "crop model on the label's box (reference)"),
    ):
        r = res[name]
        if r["pivot_n"]:
            print(
                f"| {label} | {r['pivot_within_10']:.1f} % | {r['base_within_10_same']:.1f} % "
                f"| {r['pivot_both_within_10']:.1f} % | {r['pivot_median']:.1f} |"
            )


def _print_real(res: dict, real: Path, n_real: int, took: float) -> None:
    """The real development set's tables: the keypoints from each source, the pivot
    table, the spread calibration, the gate and the needles at rest."""
    print(f"\nReal development set ({real}/*/valid, {n_real} needles, {took:.0f} s)")
    print(
        "| keypoints from | found | centre ≤10 % | tip ≤10 % | both ≤10 % | dir ≤3° | dir ≤10° "
        "| centre / tip median % | dir median ° |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name, label in (
        ("detector", "detector (its own keypoints)"),
        ("detector_needle", "needle line fit from the detector's centre (refine.find_needle)"),
        ("crop", "crop model on the detector's box"),
        ("crop_median", "crop model, median of the 7 perturbed crops (the reader's keypoints)"),
        ("crop_median_no_strip", "the same without the needle strip (the crop model and its mask)"),
        ("crop_median_keypoints", "the crop model alone (no needle strip, no mask: its keypoint head)"),
        ("crop_needle", "needle line fit from the crop model's centre"),
        ("crop_polished", "crop model, needle turned to the line fit where they agree within 10°"),
        ("crop_label_box", "crop model on the label's box (reference)"),
    ):
        r = res[name]
        if not r["found"]:
            continue
        print(
            f"| {label} | {r['found']} / {r['n']} | {r['centre_within_10']:.1f} % "
            f"| {r['tip_within_10']:.1f} % | {r['both_within_10']:.1f} % "
            f"| {r['direction_within_3']:.1f} % | {r['direction_within_10']:.1f} % "
            f"| {r['centre_median']:.1f} / {r['tip_median']:.1f} | {r['direction_median']:.1f} |"
        )
    print_pivot_table(res)
    print_spread_calibration(res["spread_vs_error"])
    print_real_gate(res["gate_vs_error"], DEFAULT_PARAMS)
    print_at_rest(*res["at_rest"], DEFAULT_PARAMS)


def _print_synthetic(family: str, res: dict, seed: int, n: int) -> None:
    """One synthetic style's tables: keypoint errors by source, readings without a
    layout, the gate's calibration."""
    print(
        f"\nSynthetic, {family} style (seeds {seed}-{seed + n - 1}; {res['n']} fully visible gauges, "
        f"{res['found']} found by stage 1): error in % of the tick-arc radius, median / p90"
    )
    print("| keypoints from | " + " | ".join(KEYPOINT_NAMES) + " |")
    print("|---|" + "---|" * 5)
    for name, label in (
        ("detector", "detector"),
        ("crop", "crop model, detector's box"),
        ("crop_median", "crop model, detector's box, median of 7 perturbed crops"),
        ("crop_true_box", "crop model, true box"),
    ):
        r = res[name]
        cells = [f"{m:.1f} / {p:.1f}" for m, p in zip(r["median"], r["p90"], strict=True)]
        print(f"| {label} | " + " | ".join(cells) + " |")
    print("\nRead with the scale but no registered layout (virtual points), the found gauges:")
    print("| keypoints from | unavailable | median % FS | p90 % FS | confidently wrong (> 5 % FS) |")
    print("|---|---|---|---|---|")
    for name, label in (
        ("detector", "detector"),
        ("crop", "crop model, detector's box (the reader's path, no gate)"),
    ):
        r = res["no_layout"][name]
        print(
            f"| {label} | {r['unavailable']:.1f} % | {r['median']:.2f} | {r['p90']:.2f} "
            f"| {r['wrong']:.1f} % |"
        )
    print_gate_calibration(res["gated"], DEFAULT_PARAMS.max_spread_fs)


def main(
    *,
    detector_path: Path,
    crop_path: Path,
    real: Path | None,
    n: int,
    seed: int,
    conf: float = 0.05,
    marks_at_peak: bool = False,
    needle_strip: bool = True,
) -> int:
    from datasets.real_needles import load_split
    from datasets.scene import SceneParams, render_scene

    detector = PoseModel(detector_path)
    crop = CropKeypointModel(
        crop_path, marks_at_peak=marks_at_peak, needle_strip=DEFAULT_NEEDLE_MODEL if needle_strip else None
    )
    peak = ", the marks at their heatmaps' peaks" if crop.marks_at_peak else ""
    peak += (
        f", needle strip {crop.needle_strip.path}" if crop.needle_strip is not None else ", no needle strip"
    )
    print(f"stage 1: {detector_path} (conf >= {conf}); stage 2: {crop_path}{peak}")
    if real is not None:
        samples = [
            s
            for src in sorted(Path(real).iterdir())
            if (src / "valid").is_dir()
            for s in load_split(src, "valid")
        ]
        t0 = time.perf_counter()
        res = evaluate_real(detector, crop, samples, conf=conf)
        n_real, took = res["crop"]["n"], time.perf_counter() - t0
        _print_real(res, real, n_real, took)
        print_eye(evaluate_eye(detector, crop, samples, load_eye_labels(Path(real)), conf=conf))
    for family in ("train", "heldout") if n > 0 else ():
        scenes = [render_scene(np.random.default_rng(seed + i), SceneParams(family=family)) for i in range(n)]
        res = evaluate_synthetic(detector, crop, scenes, conf=conf)
        _print_synthetic(family, res, seed, n)
    return 0
