"""Fit the reliability gate (:mod:`pipeline.trust`) on synthetic scenes: ``gauge fit-trust``.

Renders training-style scenes (:mod:`datasets.scene`), reads every fully visible
gauge the detector finds from the crop model's keypoints (its perturbed crops, the
needle strip; :func:`pipeline.inference.read_detection` with the gates measuring,
not refusing) both ways the reader reads them: without a layout (virtual points)
and with the registered sweep (``virtual_points_sweep``, the fallback of a type the
dial refinement cannot find), and records the gate's features and each reading's
error.  Per method, the first half of the scenes fits a logistic regression
(numpy, Newton's method with an L2 penalty) to "more than ``wrong_fs`` % of the
sweep off"; the second half picks the threshold: the largest risk that leaves at
most ``target_wrong`` % of its gauges confidently wrong (> 5 % of the sweep).  The
held-out style and the real photos are never used here: ``gauge bench crop``
measures the gate on them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from pipeline.trust import FEATURES, GATE_METHODS, TrustModel, features

WRONG_FS = 5.0
"""Confidently wrong: ok and more than this far off (% of the sweep)."""
RISK_FS = 3.0
"""The gate estimates the chance of a reading being more than this far off (% of the sweep)."""
TARGET_WRONG = 1.0
"""The threshold allows at most this share (% of gauges) confidently wrong."""


Readings = dict[str, tuple[np.ndarray, np.ndarray]]
"""Per method (:data:`pipeline.trust.GATE_METHODS`): features (N, F) and the error
(% of the sweep; NaN where the reading is unavailable before any gate)."""


def collect(
    detector,
    crop,
    *,
    seed: int,
    n: int,
    family: str = "train",
    log: Callable[[str], None] = print,
) -> Readings:
    """The gauges of scenes ``seed`` … ``seed + n - 1`` read each way."""
    from datasets.crop_pool import box_holding
    from datasets.scene import SceneParams, render_scene
    from pipeline.config import DETECTION_CONF
    from pipeline.inference import read_detection
    from pipeline.reader import ValidityParams
    from pipeline.schema import Method

    measure = ValidityParams(max_spread_fs=None, max_spread_ungated_fs=None, trust_gate=False)
    rows: dict[str, tuple[list, list]] = {m: ([], []) for m in GATE_METHODS}
    gauges = 0
    for i in range(n):
        sc = render_scene(np.random.default_rng(seed + i), SceneParams(family=family))
        dets = crop.refine_detections(sc.image, detector.predict(sc.image, conf=DETECTION_CONF))
        for g in sc.gauges:
            d = box_holding(dets, g.keypoints[3]) if np.all(g.visibility > 0) else None
            if d is None or d.keypoints_perturbed_xy is None:
                continue
            gauges += 1
            ways = (("virtual_points", g.spec.model_copy(update={"layout": None}), Method.AUTO),)
            if g.spec.layout is not None:
                ways += (("virtual_points_sweep", g.spec, Method.VIRTUAL_POINTS_SWEEP),)
            for name, spec, method in ways:
                r = read_detection(sc.image, d, spec, method, measure, False, None)
                xs, errs = rows[name]
                if r.spread_fs is None:  # geometry refused it, or most perturbed crops did
                    xs.append(np.full(len(FEATURES), np.nan))
                    errs.append(np.nan)
                    continue
                xs.append(features(d, spec, r.spread_fs))
                errs.append(abs(r.value - g.value) / (spec.max_value - spec.min_value) * 100)
        if (i + 1) % 50 == 0 or i + 1 == n:
            read = ", ".join(f"{k} {int(np.isfinite(v[1]).sum())}" for k, v in rows.items())
            log(f"scenes {i + 1}/{n}: {gauges} gauges found, read: {read}")
    return {
        k: (np.array(x).reshape(-1, len(FEATURES)), np.array(e, dtype=np.float64))
        for k, (x, e) in rows.items()
    }


def fit_logistic(
    x: np.ndarray, y: np.ndarray, l2: float = 1.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(mean, scale, weights, bias) of a logistic regression of ``y`` (0 / 1) on the
    standardised ``x``; the penalty ``l2`` spares the bias."""
    mean, std = x.mean(axis=0), x.std(axis=0)
    scale = np.where(std > 1e-6, std, 1.0)  # a feature constant here: weight ~0, not x / 1e-9
    z = np.c_[np.ones(len(x)), (x - mean) / scale]
    w = np.zeros(z.shape[1])
    penalty = l2 * np.diag(np.r_[0.0, np.ones(z.shape[1] - 1)])
    for _ in range(100):
        p = 1.0 / (1.0 + np.exp(-np.clip(z @ w, -50, 50)))
        grad = z.T @ (p - y) + penalty @ w
        hess = (z * (p * (1 - p))[:, None]).T @ z + penalty
        step = np.linalg.solve(hess, grad)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    return mean, scale, w[1:], float(w[0])


def risks(model: TrustModel, x: np.ndarray, err: np.ndarray) -> np.ndarray:
    """Each reading's risk under ``model`` (NaN where ``err`` is: no reading to score)."""
    return np.array([model.risk(v) if np.isfinite(e) else np.nan for v, e in zip(x, err, strict=True)])


def gate_rates(risk: np.ndarray, err: np.ndarray, max_risk: float | None) -> tuple[float, float]:
    """(unavailable %, confidently wrong %) of all ``err``'s gauges when refusing risk
    above ``max_risk`` (NaN errors: unavailable anyway)."""
    ok = np.isfinite(err) & (True if max_risk is None else np.nan_to_num(risk, nan=np.inf) <= max_risk)
    n = max(len(err), 1)
    return (1 - ok.sum() / n) * 100, float(np.sum(ok & (np.nan_to_num(err) > WRONG_FS)) / n * 100)


def choose_max_risk(risk: np.ndarray, err: np.ndarray, target_wrong: float) -> float:
    """The largest threshold on ``risk`` whose confidently wrong share is ≤ ``target_wrong`` %."""
    best = 0.0
    for tau in np.round(np.arange(0.01, 0.61, 0.01), 2):
        if gate_rates(risk, err, float(tau))[1] <= target_wrong:
            best = float(tau)
    return best


def fit_trust(
    x: np.ndarray,
    err: np.ndarray,
    *,
    calibration: tuple[np.ndarray, np.ndarray],
    wrong_fs: float = RISK_FS,
    target_wrong: float = TARGET_WRONG,
    l2: float = 1.0,
    meta: dict | None = None,
) -> TrustModel:
    """The gate fitted on (``x``, ``err``), its threshold chosen on ``calibration``."""
    keep = np.isfinite(err)
    mean, scale, weights, bias = fit_logistic(x[keep], (err[keep] > wrong_fs).astype(np.float64), l2)
    model = TrustModel(mean, scale, weights, bias, wrong_fs, 1.0, dict(meta or {}))
    cx, cerr = calibration
    return replace(model, max_risk=choose_max_risk(risks(model, cx, cerr), cerr, target_wrong))
