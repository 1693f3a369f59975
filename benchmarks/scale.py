"""``gauge bench scale``: scale proposals from the dial's numerals (``gauge scale``)
on clear held-out synthetic dials and on the real sample photos.

Clear synthetic dials: the held-out style (numerals outside the tick arc, tick
dots), one gauge a scene, its tick-arc radius a quarter of the shorter image side
or more, tilt at most ``--tilt`` degrees, numerals printed at 1-1.4 x the
renderer's size, the unit printed on the face; linear scales (a non-linear scale
gives no proposal today, :mod:`pipeline.numerals`).  The gauge is found and its
keypoints placed by the bundled models, as ``gauge scale`` does.  Right: min and
max both equal to the registered ones; the layout's start and end angles against
the registered layout (frontal dial degrees; the proposal measures them in the
photo, so tilt bends them).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from pipeline.geometry import circular_distance_deg


def _clear_face(rng: np.random.Generator, family: str):
    """A linear-scale dial of the ``family`` style with legible numerals and its unit printed."""
    from datasets.scene import SceneParams, synthetic_face

    def legible(style, spec, r):
        return type(style)(
            **{
                **style.__dict__,
                "numbers": True,
                "number_scale": float(r.uniform(2.0, 2.8)),
                "labels": (spec.unit.replace("°", ""), *style.labels[1:2]),
            }
        )

    return synthetic_face(rng, SceneParams(family=family, nonlinear_prob=0.0), restyle=legible)


def legible_scene(seed: int, tilt: float = 15.0):
    """The benchmark's scene of ``seed``: one held-out-style dial with legible numerals
    (:func:`_clear_face`), a quarter or more of the image, tilted up to ``tilt`` degrees."""
    from datasets.scene import SceneParams, render_scene

    params = SceneParams(
        family="heldout", max_gauges=1, radius_frac=(0.25, 0.42), max_tilt_deg=tilt, marker_prob=0.0
    )
    return render_scene(np.random.default_rng(seed), params, faces=lambda r: _clear_face(r, "heldout"))


def evaluate_synthetic(n: int, seed: int, tilt: float, detector, crop, ocr) -> dict:
    from datasets.crop_pool import box_holding

    rows = []
    for i in range(n):
        scene = legible_scene(seed + i, tilt)
        g = scene.gauges[0]
        t0 = time.perf_counter()
        dets = crop.refine_detections(scene.image, detector.predict(scene.image, conf=0.05))
        d = box_holding(dets, g.keypoints[3])
        if d is None:
            rows.append({"found": False})
            continue
        p = ocr.propose(scene.image, d.box_xyxy, d.keypoints_xy)
        took = time.perf_counter() - t0
        s = g.spec
        row = {"found": True, "ok": p.ok, "time": took, "reason": p.reason}
        if p.ok:
            row["right"] = bool(np.isclose(p.min_value, s.min_value) and np.isclose(p.max_value, s.max_value))
            row["unit"] = (p.unit or "").replace("°", "").lower() == s.unit.replace("°", "").lower()
            lay = s.layout
            row["start_err"] = float(circular_distance_deg(p.layout.start_deg, lay.start_deg))
            row["end_err"] = float(circular_distance_deg(p.layout.end_deg, lay.end_deg))
            row["direction"] = p.direction == s.direction
        rows.append(row)
    return {"rows": rows}


def _print_synthetic(res: dict, n: int, seed: int, tilt: float) -> None:
    rows = res["rows"]
    found = [r for r in rows if r["found"]]
    ok = [r for r in found if r["ok"]]
    right = [r for r in ok if r["right"]]
    wrong = [r for r in ok if not r["right"]]
    errs = np.array([max(r["start_err"], r["end_err"]) for r in right]) if right else np.array([])
    times = np.array([r["time"] for r in found])
    pct = lambda k: f"{100 * k / max(n, 1):.1f} %"  # noqa: E731
    print(
        f"\nClear held-out synthetic dials (seeds {seed}-{seed + n - 1}, tilt <= {tilt:.0f} deg, {n} dials, "
        f"{len(found)} found by the detector)"
    )
    print(
        "| proposed | min and max right | wrong (proposed, min or max wrong) | unit right (of right) "
        "| layout start/end within 1 deg (of right) | worse end, median / p90 deg "
        "| time a dial, median / p90 s |"
    )
    print("|---|---|---|---|---|---|---|")
    unit_ok = sum(r["unit"] for r in right)
    within = int(np.sum(errs <= 1.0)) if errs.size else 0
    med = f"{np.median(errs):.2f} / {np.percentile(errs, 90):.2f}" if errs.size else "–"
    tm = f"{np.median(times):.2f} / {np.percentile(times, 90):.2f}" if times.size else "–"
    print(
        f"| {pct(len(ok))} | {pct(len(right))} | {pct(len(wrong))} | {unit_ok} / {len(right)} "
        f"| {within} / {len(right)} | {med} | {tm} |"
    )
    _print_reasons(found)


def evaluate_real(real: Path, detector, crop, ocr) -> list[dict]:
    """The proposals on the real development photos (``real``/*/valid) whose scale
    was read by eye (:mod:`datasets.eye_labels`): min and max against the printed
    ones, the unit against the one by eye."""
    from datasets.crop_pool import box_holding
    from datasets.eye_labels import eye_key, load_eye_labels
    from pipeline.images import load_image

    eye = load_eye_labels(real)
    rows = []
    for image_path in sorted(Path(real).glob("*/valid/images/*.jpg")):
        lab = eye.get(eye_key(image_path))
        if lab is None or lab.centre is None or lab.min_value is None or lab.max_value is None:
            continue
        img = load_image(image_path)
        t0 = time.perf_counter()
        d = box_holding(crop.refine_detections(img, detector.predict(img, conf=0.05)), lab.centre)
        row = {"found": d is not None, "ok": False, "clear": lab.quality == "clear"}
        if d is not None:
            p = ocr.propose(img, d.box_xyxy, d.keypoints_xy)
            row |= {"ok": p.ok, "reason": p.reason, "time": time.perf_counter() - t0}
            if p.ok:
                row["right"] = bool(
                    np.isclose(p.min_value, lab.min_value) and np.isclose(p.max_value, lab.max_value)
                )
                row["unit"] = (p.unit or "").lower() == (lab.unit or "").lower()
        rows.append(row)
    return rows


def _print_real(rows: list[dict], real: Path) -> None:
    n = len(rows)
    found = [r for r in rows if r["found"]]
    ok = [r for r in found if r["ok"]]
    right = [r for r in ok if r["right"]]
    clear = [r for r in rows if r["clear"]]
    print(
        f"\nReal development photos ({real}/*/valid) with the scale read by eye "
        f"(datasets/labels/real-needles-eye.jsonl): {n} dials, {len(clear)} labelled 'clear', "
        f"{len(found)} found by the detector"
    )
    print(
        "| dials | proposed | min and max right | wrong | unit right (of right) | right on the 'clear' ones |"
    )
    print("|---|---|---|---|---|---|")
    right_clear = sum(1 for r in right if r["clear"])
    print(
        f"| {n} | {len(ok)} | {len(right)} | {len(ok) - len(right)} | {sum(r['unit'] for r in right)} / "
        f"{len(right)} | {right_clear} / {len(clear)} |"
    )
    _print_reasons(found)


def _print_reasons(found: list[dict]) -> None:
    """Why the found dials got no proposal: the first words of each reason, counted."""
    reasons: dict[str, int] = {}
    for r in found:
        if not r["ok"]:
            key = (r["reason"] or "").split(":")[0][:70]
            reasons[key] = reasons.get(key, 0) + 1
    if reasons:
        print("\nNo proposal, why (first words of the reason):")
        for k, v in sorted(reasons.items(), key=lambda kv: -kv[1]):
            print(f"- {v} x {k}")


def main(
    *,
    detector_path: Path,
    crop_path: Path,
    n: int,
    seed: int,
    tilt: float = 15.0,
    real: Path | None = None,
    numeral_ring: bool = True,
) -> int:
    from pipeline.detector import CropKeypointModel, PoseModel
    from pipeline.numerals import DialOcr

    detector, crop, ocr = PoseModel(detector_path), CropKeypointModel(crop_path), DialOcr(ring=numeral_ring)
    ring = "" if numeral_ring else ", not round the ring"
    print(f"stage 1: {detector_path}; stage 2: {crop_path}; OCR: rapidocr's bundled PP-OCR models{ring}")
    if n > 0:
        res = evaluate_synthetic(n, seed, tilt, detector, crop, ocr)
        _print_synthetic(res, n, seed, tilt)
    if real is not None:
        _print_real(evaluate_real(real, detector, crop, ocr), real)
    return 0
