"""The learned reliability gate (pipeline.trust, datasets.trust_fit): its features,
its file, its fit, and the reader refusing with ``low_trust`` above the threshold."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from conftest import IMAGE_WH, perturbed_detection, view_skeleton

import pipeline.inference as inference
from datasets.trust_fit import choose_max_risk, fit_logistic, fit_trust, gate_rates
from pipeline.config import DEFAULT_TRUST_MODEL
from pipeline.detector import Detection
from pipeline.errors import ModelFileError
from pipeline.inference import consistency_gate
from pipeline.reader import ValidityParams, read_skeleton
from pipeline.schema import DialLayout, GaugeSpec, Method, Reason, Status
from pipeline.trust import FEATURES, GATE_METHODS, TrustGates, TrustModel, features, gate_key, load_trust

SPEC = GaugeSpec(min_value=0, max_value=10, unit="bar")
NO_IMAGE_CHECKS = ValidityParams(refine_needle=False, require_needle_confirmation=False, max_risk=0.2)


def _detection(visibility=1.0, jitter=0.2) -> Detection:
    xy = view_skeleton(DialLayout.symmetric(270), 0.3).xy()
    rng = np.random.default_rng(0)
    perturbed = np.stack([xy + rng.uniform(-jitter, jitter, xy.shape) for _ in range(7)])
    return perturbed_detection(perturbed, visibility=visibility, spread_px=np.full(5, 3.0), strip_placed=True)


def _model(weights: np.ndarray, bias: float, max_risk: float = 0.2) -> TrustModel:
    n = len(FEATURES)
    return TrustModel(np.zeros(n), np.ones(n), weights, bias, 3.0, max_risk, {})


def test_features_of_a_clean_frontal_reading():
    x = features(_detection(), SPEC, 0.1)
    assert x.shape == (len(FEATURES),) and np.all(np.isfinite(x))
    f = dict(zip(FEATURES, x, strict=True))
    assert f["radius_ratio"] == pytest.approx(1.0, abs=0.02)
    assert f["sweep_turns"] == pytest.approx(0.75, abs=0.01)  # 270 of 360 degrees
    assert f["log_mid_offset"] < np.log(0.01)  # the mid mark halfway along the sweep
    assert f["log_spread_fs"] == pytest.approx(np.log1p(0.1))
    # Turning the mid mark off the middle, and losing visibility, move their features.
    det = _detection()
    k = det.keypoints_xy.copy()
    c = k[3]
    k[1] = c + (k[0] - c)  # the mid mark on the start mark: a quarter sweep... of 270 off
    moved = features(replace(det, keypoints_xy=k), SPEC, 0.1)
    assert dict(zip(FEATURES, moved, strict=True))["log_mid_offset"] > np.log(0.4)
    dim = dict(zip(FEATURES, features(_detection(visibility=0.5), SPEC, 0.1), strict=True))
    assert dim["log_invisible_start"] == pytest.approx(np.log(0.5))


def test_the_gate_file_round_trips_and_bad_files_are_refused(tmp_path):
    m = _model(np.linspace(-1, 1, len(FEATURES)), -2.0)
    sweep = _model(np.linspace(1, -1, len(FEATURES)), -1.0, max_risk=0.1)
    back = TrustGates.load(
        TrustGates({"virtual_points": m, "virtual_points_sweep": sweep}).save(tmp_path / "g.json")
    )
    x = np.linspace(0, 1, len(FEATURES))
    vp, vps = back.for_method("virtual_points"), back.for_method("virtual_points_sweep")
    assert vp.risk(x) == pytest.approx(m.risk(x)) and vps.risk(x) == pytest.approx(sweep.risk(x))
    assert (vp.max_risk, vps.max_risk) == (0.2, 0.1)
    assert back.for_method("layout") is None and back.for_method(None) is None  # no gate of their own
    js = json.loads((tmp_path / "g.json").read_text())
    one = js["gates"]["virtual_points"]
    for broken in (
        {"gates": {"virtual_points": {**one, "features": one["features"][:-1]}, "virtual_points_sweep": one}},
        {"gates": {"virtual_points": {**one, "weights": one["weights"][:-1]}, "virtual_points_sweep": one}},
        {"gates": {"virtual_points": {**one, "scale": [0.0] * len(FEATURES)}, "virtual_points_sweep": one}},
        {"gates": {"virtual_points": {**one, "bias": "x"}, "virtual_points_sweep": one}},
        {
            "gates": {
                "virtual_points": {k: v for k, v in one.items() if k != "max_risk"},
                "virtual_points_sweep": one,
            }
        },
        {"gates": {"raw": one, "virtual_points_sweep": one}},
        {"gates": {"virtual_points": one}},  # both methods or none
        {"gates": {}},
        {"gates": {"virtual_points": {**one, "max_risk": float("nan")}, "virtual_points_sweep": one}},
        {"gates": {"virtual_points": {**one, "max_risk": 2.0}, "virtual_points_sweep": one}},
        {"gates": {"virtual_points": {**one, "wrong_fs": 0.0}, "virtual_points_sweep": one}},
        one,  # a lone model, not a file of gates
        [1, 2],
    ):
        (tmp_path / "b.json").write_text(json.dumps(broken))
        with pytest.raises(ModelFileError):
            TrustGates.load(tmp_path / "b.json")
    (tmp_path / "c.json").write_text("{not json")
    with pytest.raises(ModelFileError):
        TrustGates.load(tmp_path / "c.json")
    with pytest.raises(ModelFileError):
        TrustGates.load(tmp_path / "missing.json")


def test_the_bundled_gate_loads_with_a_threshold_for_each_method():
    gates = load_trust()
    assert gates is not None and DEFAULT_TRUST_MODEL.is_file()
    assert set(gates.models) == set(GATE_METHODS)
    assert all(0 < m.max_risk < 1 and m.wrong_fs == 3.0 for m in gates.models.values())
    assert ValidityParams().max_risk == "fitted"
    with pytest.raises(ValueError):
        ValidityParams(max_risk=1.5)


def test_the_fit_separates_what_it_was_shown():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(400, len(FEATURES)))
    err = np.where(x[:, 0] + 0.3 * rng.normal(size=400) > 1.0, 8.0, 0.5)  # off when feature 0 is high
    w = fit_logistic(x, (err > 3).astype(float))[2]
    assert np.argmax(np.abs(w)) == 0 and w[0] > 0
    model = fit_trust(x, err, calibration=(x, err), target_wrong=0.5)
    risk = np.array([model.risk(v) for v in x])
    assert risk[err > 3].mean() > 0.5 > risk[err <= 3].mean()
    assert model.max_risk > 0.05 and gate_rates(risk, err, model.max_risk)[0] < 50  # a threshold that reads
    # A feature constant in the fit gets scale 1, not 1e-9: a new value there moves the risk a little.
    x[:, 5] = 2.0
    flat = fit_trust(x, err, calibration=(x, err))
    assert flat.scale[5] == 1.0 and abs(flat.risk(np.r_[x[0, :5], 3.0, x[0, 6:]]) - flat.risk(x[0])) < 0.01


def test_the_threshold_is_the_largest_that_meets_the_target():
    risk = np.array([0.02, 0.05, 0.08, 0.12, 0.3, np.nan])
    err = np.array([0.1, 0.2, 6.0, 0.3, 9.0, np.nan])  # the 0.08 one is confidently wrong
    assert choose_max_risk(risk, err, target_wrong=0.0) == pytest.approx(0.07)
    assert choose_max_risk(risk, err, target_wrong=20.0) == pytest.approx(0.29)
    assert gate_rates(risk, err, None) == pytest.approx((100 / 6, 200 / 6))


def test_the_reader_refuses_above_the_threshold_with_low_trust(monkeypatch):
    det = _detection()
    first = read_skeleton(det.skeleton(), SPEC, image_wh=IMAGE_WH, method=Method.AUTO, params=NO_IMAGE_CHECKS)
    assert first.ok
    w = np.zeros(len(FEATURES))
    for bias, refused in ((3.0, True), (-3.0, False)):  # risk 0.95 / 0.05 whatever the features
        gates = TrustGates({"virtual_points": _model(w, bias)})
        monkeypatch.setattr(inference, "load_trust", lambda gates=gates: gates)
        r = consistency_gate(first, det, SPEC, image_wh=IMAGE_WH, params=NO_IMAGE_CHECKS)
        assert r.risk == pytest.approx(1 / (1 + np.exp(-bias)))
        if refused:
            assert r.status == Status.UNAVAILABLE and r.reason == Reason.LOW_TRUST and r.value is None
            assert "0.95 > 0.2" in r.message and r.spread_fs is not None
        else:
            assert r.ok and r.value == first.value
    # max_risk None measures without refusing; "fitted" takes the gate's own threshold.
    monkeypatch.setattr(inference, "load_trust", lambda: TrustGates({"virtual_points": _model(w, 0.0, 0.6)}))
    loose = NO_IMAGE_CHECKS.model_copy(update={"max_risk": None})
    r = consistency_gate(first, det, SPEC, image_wh=IMAGE_WH, params=loose)
    assert r.ok and r.risk == pytest.approx(0.5)
    assert (
        consistency_gate(first, det, SPEC, image_wh=IMAGE_WH, params=NO_IMAGE_CHECKS).reason
        == Reason.LOW_TRUST
    )
    fitted = NO_IMAGE_CHECKS.model_copy(update={"max_risk": "fitted"})
    assert consistency_gate(first, det, SPEC, image_wh=IMAGE_WH, params=fitted).ok  # 0.5 ≤ 0.6


def test_each_method_has_its_own_fitted_threshold(monkeypatch):
    det = _detection()
    w = np.zeros(len(FEATURES))
    gates = TrustGates({"virtual_points": _model(w, 0.0, 0.6), "virtual_points_sweep": _model(w, 0.0, 0.4)})
    monkeypatch.setattr(inference, "load_trust", lambda: gates)
    fitted = NO_IMAGE_CHECKS.model_copy(update={"max_risk": "fitted"})
    layout = GaugeSpec(min_value=0, max_value=10, unit="bar", layout=DialLayout.symmetric(270))
    for method, spec, ok in ((Method.AUTO, SPEC, True), (Method.VIRTUAL_POINTS_SWEEP, layout, False)):
        first = read_skeleton(det.skeleton(), spec, image_wh=IMAGE_WH, method=method, params=fitted)
        assert first.ok
        r = consistency_gate(first, det, spec, image_wh=IMAGE_WH, params=fitted)
        assert r.risk == pytest.approx(0.5) and r.ok == ok  # 0.5 against 0.6 / 0.4
        assert ok or (r.reason == Reason.LOW_TRUST and "> 0.4" in r.message)


def test_a_reading_the_gate_cannot_score_is_refused(monkeypatch):
    det = _detection()
    det = replace(det, keypoints_spread_px=np.array([3.0, np.nan, 3.0, 3.0, 3.0]))
    first = read_skeleton(det.skeleton(), SPEC, image_wh=IMAGE_WH, method=Method.AUTO, params=NO_IMAGE_CHECKS)
    monkeypatch.setattr(
        inference, "load_trust", lambda: TrustGates({"virtual_points": _model(np.ones(23), -3.0)})
    )
    r = consistency_gate(first, det, SPEC, image_wh=IMAGE_WH, params=NO_IMAGE_CHECKS)
    assert r.reason == Reason.LOW_TRUST and "cannot score" in r.message and r.value is None


def test_where_no_gate_scores_the_reading_the_old_spread_threshold_applies(monkeypatch):
    w = np.zeros(len(FEATURES))
    shaky = _detection(jitter=0.2)
    shaky = replace(shaky, keypoints_perturbed_xy=_turned_tips(shaky.keypoints_perturbed_xy, 10.0))
    cases = (
        ("no gate file", lambda: None, _detection(), shaky),
        ("read without the strip", lambda: TrustGates({"virtual_points": _model(w, -9.0)}), None, None),
    )
    for what, loader, calm, wobbly in cases:
        monkeypatch.setattr(inference, "load_trust", loader)
        calm = calm or replace(_detection(), strip_placed=False)
        wobbly = wobbly or replace(shaky, strip_placed=False)
        for det, ok in ((calm, True), (wobbly, False)):
            first = read_skeleton(
                det.skeleton(), SPEC, image_wh=IMAGE_WH, method=Method.AUTO, params=NO_IMAGE_CHECKS
            )
            r = consistency_gate(first, det, SPEC, image_wh=IMAGE_WH, params=NO_IMAGE_CHECKS)
            assert r.risk is None, what
            if ok:
                assert r.ok and "no_reliability_gate" in r.flags, what
            else:  # 3.7 % of the sweep: under the 5 % cap, over the 1.5 % threshold without a gate
                assert r.reason == Reason.INCONSISTENT and "(ungated)" in r.message, what


def _turned_tips(perturbed: np.ndarray, deg: float) -> np.ndarray:
    """Three of the seven crops' tips turned by ``deg`` about their centre, alternately."""
    out = perturbed.copy()
    for i, sign in ((1, 1), (3, -1), (5, 1)):
        c, t = out[i, 3], out[i, 4] - out[i, 3]
        a = np.radians(sign * deg)
        out[i, 4] = c + [t[0] * np.cos(a) - t[1] * np.sin(a), t[0] * np.sin(a) + t[1] * np.cos(a)]
    return out


def test_the_reason_and_the_field_are_documented():
    from pathlib import Path

    readme = (Path(__file__).parents[1] / "README.md").read_text()
    assert "| `low_trust` |" in readme and "`risk`" in readme


def test_gauge_read_stops_on_a_broken_gate_file_before_reading(tmp_path, monkeypatch):
    from conftest import gauge_main

    import pipeline.trust as trust

    broken = tmp_path / "gauge-trust.json"
    broken.write_text('{"gates": {"virtual_points": {"features": []}}}')
    monkeypatch.setattr(trust, "DEFAULT_TRUST_MODEL", broken)
    load_trust.cache_clear()
    try:
        rc, out, err = gauge_main("read", "static/samples/real-0.jpg", "--min", "0", "--max", "10")
    finally:
        load_trust.cache_clear()
    assert rc == 2 and "not a reliability gate" in err and out == ""


def test_which_gate_scores_which_reading():
    vp = "virtual_points"
    assert gate_key("auto", vp) == gate_key(vp, vp) == vp
    assert gate_key("auto", "raw") == vp  # no layout, the virtual points' aspect ratio too large
    assert gate_key("virtual_points_sweep", "virtual_points_sweep") == "virtual_points_sweep"
    assert gate_key("virtual_points_sweep", "raw") == "virtual_points_sweep"
    assert gate_key("auto", "layout") is None and gate_key("layout", "layout") is None  # a registered layout
    assert gate_key("raw", "raw") is None and gate_key(None, None) is None
