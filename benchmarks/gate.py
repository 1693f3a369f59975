"""The self-consistency gate's calibration table, shared by ``gauge bench crop`` and
``gauge bench model``: what refusing readings whose perturbed crops spread more than a
threshold (``ValidityParams.max_spread_fs``) does to unavailability and error."""

from __future__ import annotations

import numpy as np

WRONG_FS = 5.0
"""A reading more than this far off (% FS) and still ok is confidently wrong."""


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


def print_gate_calibration(gated: list[tuple[float | None, float]], default: float | None) -> None:
    """What refusing readings whose perturbed crops spread more than a threshold
    (``ValidityParams.max_spread_fs``) does to the readings without a layout."""
    print(
        "\nSelf-consistency gate: refuse when the 7 perturbed crops' readings deviate from their "
        f"median by more than (% of the sweep; default {default})"
    )
    print("| refuse spread above | unavailable | median % FS | p90 % FS | confidently wrong (> 5 % FS) |")
    print("|---|---|---|---|---|")
    for tau in (0.5, 1.0, 1.5, 2.0, 3.0, 5.0, None):
        rates = reading_rates([e if tau is None or s <= tau else None for e, s in gated])
        label = "no gate" if tau is None else f"{tau:g} %"
        print(
            f"| {label} | {rates['unavailable']:.1f} % | {rates['median']:.2f} | {rates['p90']:.2f} "
            f"| {rates['wrong']:.1f} % |"
        )
