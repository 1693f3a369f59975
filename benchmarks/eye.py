"""The real development set against its by-eye labels (:mod:`datasets.eye_labels`):
the scale's start and end marks, the pivot and the tip, which the sources' needle
polygons do not give.  Part of ``gauge bench crop --real``.

Each valid photo with by-eye labels is matched to the stage-1 detection whose box
holds the by-eye pivot; the reader's keypoints (the median of its 7 perturbed
crops, the needle strip's centre and tip) are compared with the labels: the marks
in % of the dial's radius (the mean distance of the two marks from the pivot), the
centre and the tip in % of the needle length (pivot to tip, by eye).
"""

from __future__ import annotations

import numpy as np

from benchmarks.gate import MEASURING
from benchmarks.model import direction_err_deg
from datasets.crop_pool import box_holding
from datasets.eye_labels import EyeLabel, eye_key
from pipeline.detector import CropKeypointModel, PoseModel
from pipeline.reader import DEFAULT_PARAMS
from pipeline.schema import Direction, GaugeSpec, Method


def evaluate_eye(
    detector: PoseModel, crop: CropKeypointModel, samples: list, eye: dict[str, EyeLabel], *, conf: float
) -> dict:
    """Errors of the detector's and the reader's keypoints against the by-eye labels
    of the photos in ``samples`` (each a :class:`datasets.real_needles.NeedleSample`)."""
    from pipeline.images import load_image
    from pipeline.inference import read_detection

    rows: dict[str, list[dict[str, float]]] = {"detector": [], "reader": []}
    readings: dict[str, list[tuple[float | None, str | None]]] = {"gate": [], "no gate": []}
    labelled = missed = 0
    for smp in samples:
        lab = eye.get(eye_key(smp.image_path))
        if lab is None or lab.centre is None or lab.quality == "unreadable":
            continue
        labelled += 1
        img = load_image(smp.image_path)
        d = box_holding(detector.predict(img, conf=conf), lab.centre)
        if d is None:
            missed += 1
            continue
        (rd,) = crop.refine_detections(img, [d])
        rows["detector"].append(_errors(lab, d.keypoints_xy))
        rows["reader"].append(_errors(lab, rd.keypoints_xy))
        spec = _spec(lab)
        if spec is not None and lab.value is not None:
            for gate, params in (("gate", DEFAULT_PARAMS), ("no gate", MEASURING)):
                r = read_detection(img, rd, spec, Method.AUTO, params, True, None)
                span = spec.max_value - spec.min_value
                readings[gate].append(
                    (abs(r.value - lab.value) / span * 100, None) if r.ok else (None, str(r.reason))
                )
    return {"labelled": labelled, "missed": missed, "rows": rows, "readings": readings}


def _spec(lab: EyeLabel) -> GaugeSpec | None:
    """The scale by eye (linear, no layout: what ``gauge read --min --max`` gives)."""
    if lab.min_value is None or lab.max_value is None or not lab.min_value < lab.max_value:
        return None
    direction = Direction.COUNTER_CLOCKWISE if lab.direction == "ccw" else Direction.CLOCKWISE
    return GaugeSpec(
        min_value=lab.min_value, max_value=lab.max_value, unit=lab.unit or "", direction=direction
    )


def _errors(lab: EyeLabel, k: np.ndarray) -> dict[str, float]:
    """Marks in % of the dial's radius, centre and tip in % of the needle length."""
    out: dict[str, float] = {}
    marks = [p for p in (lab.start, lab.end) if p is not None]
    if marks:
        radius = float(np.mean([np.linalg.norm(p - lab.centre) for p in marks]))
        for key, i, p in (("start", 0, lab.start), ("end", 2, lab.end)):
            if p is not None and radius > 0:
                out[key] = float(np.linalg.norm(k[i] - p)) / radius * 100
    if lab.tip is not None:
        length = float(np.linalg.norm(lab.tip - lab.centre))
        if length > 0:
            out["centre"] = float(np.linalg.norm(k[3] - lab.centre)) / length * 100
            out["tip"] = float(np.linalg.norm(k[4] - lab.tip)) / length * 100
            out["direction"] = direction_err_deg(k[3], k[4], lab.centre, lab.tip)
    return out


def print_eye(res: dict) -> None:
    n = max(res["labelled"], 1)
    print(
        "\nAgainst the by-eye labels (datasets/labels/real-needles-eye.jsonl): "
        f"{res['labelled']} valid photos, {res['missed']} with no detection holding the pivot; marks in % "
        "of the dial's radius, centre and tip in % of the needle length (by eye); % of the "
        f"{res['labelled']} photos (in brackets: how many had the point labelled)"
    )
    print(
        "| keypoints from | start ≤10 % | end ≤10 % | both marks ≤10 % | start / end median % "
        "| centre ≤10 % | tip ≤10 % | centre and tip ≤10 % | direction ≤3° |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name, label in (
        ("detector", "detector (its own keypoints)"),
        ("reader", "the reader (crop model, strip)"),
    ):
        print(f"| {label} | {_row(res['rows'][name], n)} |")
    if any(res["readings"].values()):
        print(
            "\nRead with the scale by eye (min, max, direction; linear, no layout: `gauge read --min --max`) "
            "against the value read by eye; error in % of the span"
        )
        print("| gate | photos | read | median % | within 2 % | wrong (> 5 %) | unavailable, why |")
        print("|---|---|---|---|---|---|---|")
        print_eye_readings(res)


def _row(recs: list[dict[str, float]], n: int) -> str:
    def col(key: str) -> np.ndarray:
        return np.array([r[key] for r in recs if key in r])

    def pct(key: str) -> str:
        a = col(key)
        return f"{np.sum(a <= 10) / n * 100:.1f} % ({a.size})"

    def both(a: str, b: str) -> str:
        k = sum(1 for r in recs if r.get(a, np.inf) <= 10 and r.get(b, np.inf) <= 10)
        return f"{k / n * 100:.1f} %"

    med = " / ".join(f"{np.median(col(k)):.1f}" if col(k).size else "–" for k in ("start", "end"))
    return (
        f"{pct('start')} | {pct('end')} | {both('start', 'end')} | {med} "
        f"| {pct('centre')} | {pct('tip')} | {both('centre', 'tip')} "
        f"| {np.sum(col('direction') <= 3) / n * 100:.1f} %"
    )


def print_eye_readings(res: dict) -> None:
    """The reader on the valid photos with a scale and a value by eye, read as
    ``gauge read --min --max`` would (no layout): error in % of the scale's span."""
    for gate, recs in res["readings"].items():
        if not recs:
            continue
        errs = np.array([e for e, _ in recs if e is not None])
        n = len(recs)
        why: dict[str, int] = {}
        for _, reason in recs:
            if reason is not None:
                why[reason] = why.get(reason, 0) + 1
        top = ", ".join(f"{k} {v}" for k, v in sorted(why.items(), key=lambda kv: -kv[1]))
        med = f"{np.median(errs):.2f}" if errs.size else "–"
        print(
            f"| {gate} | {n} | {errs.size} ({errs.size / n * 100:.1f} %) | {med} "
            f"| {np.sum(errs <= 2)} | {np.sum(errs > 5)} ({np.sum(errs > 5) / n * 100:.1f} %) | {top} |"
        )
