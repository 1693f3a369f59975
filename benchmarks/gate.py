"""The gates' calibration tables, shared by ``gauge bench crop`` and ``gauge bench
model``: what refusing readings whose perturbed crops spread more than a threshold
(``ValidityParams.max_spread_fs``), or whose estimated risk (:mod:`pipeline.trust`)
is above one (``ValidityParams.max_risk``), does to unavailability and error, and
how the estimated risk compares with the share of readings that are off."""

from __future__ import annotations

import numpy as np

from datasets.trust_fit import WRONG_FS
from pipeline.reader import DEFAULT_PARAMS, ValidityParams

MEASURING = ValidityParams(max_spread_fs=None, max_spread_ungated_fs=None, max_risk=None)
"""The reader's checks with its gates measuring (``spread_fs``, ``risk``), not refusing."""


def reading_rates(errors: list[float | None]) -> dict:
    """Unavailable %, median and p90 error (% FS) of the read ones, confidently wrong
    (> ``WRONG_FS``) as a share of all."""
    ok = np.array([e for e in errors if e is not None])
    return {
        "unavailable": (1 - len(ok) / max(len(errors), 1)) * 100,
        "median": float(np.median(ok)) if len(ok) else float("nan"),
        "p90": float(np.percentile(ok, 90)) if len(ok) else float("nan"),
        "wrong": float(np.sum(ok > WRONG_FS) / max(len(errors), 1) * 100),
    }


Gated = list[tuple[float | None, float, float | None]]
"""Per reading: its error (% FS; None where unavailable before the gates), its
``spread_fs`` (inf where none) and its ``risk`` (None without a gate file)."""


def fitted_max_risk(params: ValidityParams = DEFAULT_PARAMS, method: str = "virtual_points") -> float | None:
    """The threshold ``params`` refuse above for ``method``'s readings (None: no gate)."""
    from pipeline.trust import load_trust

    gates = load_trust()
    model = None if gates is None else gates.for_method(method)
    return None if model is None else model.threshold(params.max_risk)


def passes(spread: float, risk: float | None, max_spread: float | None, max_risk: float | None) -> bool:
    """Whether a reading with ``spread`` (% of the sweep) and ``risk`` (None: not
    scored) is kept by a spread threshold ``max_spread`` and a risk threshold
    ``max_risk`` (either None: not applied)."""
    spread_ok = max_spread is None or spread <= max_spread
    return spread_ok and (max_risk is None or (risk is not None and risk <= max_risk))


def print_gate_calibration(gated: Gated, default: float | None) -> None:
    """What refusing readings whose perturbed crops spread more than a threshold
    (``ValidityParams.max_spread_fs``) does to the readings without a layout; then
    the reliability gate (:func:`print_risk_calibration`)."""
    print(
        "\nSelf-consistency gate: refuse when the 7 perturbed crops' readings deviate from their "
        f"median by more than (% of the sweep; default {default})"
    )
    print("| refuse spread above | unavailable | median % FS | p90 % FS | confidently wrong (> 5 % FS) |")
    print("|---|---|---|---|---|")
    for tau in (0.5, 1.0, 1.5, 2.0, 3.0, 5.0, None):
        rates = reading_rates([e if tau is None or s <= tau else None for e, s, _ in gated])
        label = "no gate" if tau is None else f"{tau:g} %"
        print(
            f"| {label} | {rates['unavailable']:.1f} % | {rates['median']:.2f} | {rates['p90']:.2f} "
            f"| {rates['wrong']:.1f} % |"
        )
    print_risk_calibration(gated)


def print_risk_calibration(gated: Gated) -> None:
    """The reliability gate over thresholds of its risk (with the reader's spread cap,
    ``ValidityParams.max_spread_fs``), and its reliability curve: the estimated risk
    against the share of readings off by more than the gate's ``wrong_fs``."""
    from pipeline.trust import load_trust

    gates, cap = load_trust(), DEFAULT_PARAMS.max_spread_fs
    gate = None if gates is None else gates.for_method("virtual_points")
    if gate is None or not any(r is not None for _, _, r in gated):
        return
    print(
        f"\nReliability gate (pipeline.trust; refuse spread above {cap} %, then risk above): risk = "
        f"the estimated chance of being > {gate.wrong_fs:g} % FS off"
    )
    print("| refuse risk above | unavailable | median % FS | p90 % FS | confidently wrong (> 5 % FS) |")
    print("|---|---|---|---|---|")
    default = fitted_max_risk()
    taus = sorted({0.05, 0.1, 0.15, 0.2, 0.3, 0.5} | ({default} if default is not None else set()))
    for tau in (*taus, None):
        rates = reading_rates([e if e is not None and passes(s, r, cap, tau) else None for e, s, r in gated])
        label = "no gate" if tau is None else f"**{tau:g} (default)**" if tau == default else f"{tau:g}"
        print(
            f"| {label} | {rates['unavailable']:.1f} % | {rates['median']:.2f} | {rates['p90']:.2f} "
            f"| {rates['wrong']:.1f} % |"
        )
    scored = [(e, r) for e, _, r in gated if e is not None and r is not None]
    print(
        f"| risk (no spread cap) | readings | mean risk | off by > {gate.wrong_fs:g} % FS | off by > 5 % FS |"
    )
    print("|---|---|---|---|---|")
    for lo, hi in ((0.0, 0.05), (0.05, 0.1), (0.1, 0.2), (0.2, 0.4), (0.4, 1.01)):
        sel = [(e, r) for e, r in scored if lo <= r < hi]
        if not sel:
            continue
        e, r = np.array(sel).T
        off, wrong = np.mean(e > gate.wrong_fs) * 100, np.mean(e > WRONG_FS) * 100
        print(f"| {lo:g}–{min(hi, 1):g} | {len(sel)} | {r.mean():.2f} | {off:.0f} % | {wrong:.0f} % |")
