"""The learned reliability gate: how likely a reading from the crop model's keypoints
is to be off.

A logistic model over what the reader already knows about a detection: the spread
of its perturbed crops' readings (``Reading.spread_fs``), each keypoint's heatmap
spread and visibility, how far the perturbed crops' keypoints scatter, how far the
needle strip moved the centre and the tip, the detection's score, where the mid
mark sits between the scale's ends, the marks' radius ratio, the needle's length
and the sweep.  Its output, ``Reading.risk``, estimates the chance that the reading
is more than :attr:`TrustModel.wrong_fs` % of the sweep off; the reader refuses
above the threshold fitted with it (``ValidityParams.max_risk``, reason
``low_trust``).  One model per way of reading the keypoints: virtual points (no
layout) and virtual points at a registered sweep (a registered type the dial
refinement cannot find), each fitted on its own readings.

The weights are fitted on synthetic scenes by ``gauge fit-trust``
(:mod:`datasets.trust_fit`) and ship as ``static/models/gauge-trust.json``; numpy
only, no model runtime.  Measured against the self-consistency gate alone (a
threshold on the spread): ``CROP_MODEL_CARD.md``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .config import DEFAULT_TRUST_MODEL
from .errors import ModelFileError
from .schema import Direction, GaugeSpec

if TYPE_CHECKING:
    from .detector import Detection

POINTS = ("start", "mid", "end", "center", "tip")
FEATURES = (
    "log_spread_fs",
    *(f"log_heatmap_spread_{p}" for p in POINTS),
    *(f"log_invisible_{p}" for p in POINTS),
    *(f"log_perturbed_scatter_{p}" for p in POINTS),
    "log_strip_shift_center",
    "log_strip_shift_tip",
    "detection_score",
    "log_mid_offset",
    "radius_ratio",
    "needle_over_radius",
    "sweep_turns",
)
"""The features, in the order of the weights (all from :func:`features`)."""


def features(det: Detection, spec: GaugeSpec, spread_fs: float) -> np.ndarray:
    """The gate's features (len(FEATURES),) of detection ``det`` (read by the crop
    model under perturbations: ``keypoints_perturbed_xy`` and ``keypoints_spread_px``
    set) with ``spec`` (its direction), and the reading's ``spread_fs``.  Lengths are
    in units of the marks' mean radius about the centre, or of the needle."""
    k = np.asarray(det.keypoints_xy, dtype=np.float64)
    c = k[3]
    radii = np.linalg.norm(k[:3] - c, axis=1)
    radius = float(radii.mean()) + 1e-6
    needle = float(np.linalg.norm(k[4] - c)) + 1e-6
    perturbed = np.asarray(det.keypoints_perturbed_xy, dtype=np.float64)
    own = np.median(perturbed, axis=0)
    scatter = np.median(np.linalg.norm(perturbed - own, axis=2), axis=0) / radius
    strip = np.linalg.norm(k[3:5] - own[3:5], axis=1) / needle
    sign = 1.0 if spec.direction == Direction.CLOCKWISE else -1.0

    def angle(p: np.ndarray) -> float:  # clockwise from up, image axes
        return float(np.degrees(np.arctan2(p[0] - c[0], c[1] - p[1])))

    sweep = (sign * (angle(k[2]) - angle(k[0]))) % 360.0
    mid = (sign * (angle(k[1]) - angle(k[0]))) % 360.0
    spread_px = np.asarray(det.keypoints_spread_px, dtype=np.float64)
    visible = np.clip(np.asarray(det.keypoints_conf, dtype=np.float64), 0.0, 1.0 - 1e-4)
    return np.array(
        [
            np.log1p(spread_fs),
            *np.log(spread_px / radius + 1e-3),
            *np.log(1.0 - visible),
            *np.log(scatter + 1e-3),
            *np.log(strip + 1e-3),
            float(det.score),
            np.log(abs(mid - sweep / 2.0) / max(sweep, 1.0) + 1e-3),
            float(radii.min() / max(radii.max(), 1e-6)),
            needle / radius,
            sweep / 360.0,
        ]
    )


GATE_METHODS = ("virtual_points", "virtual_points_sweep")
"""The ways of reading with a gate of their own (a gate file has both): without a
layout (virtual points, or the raw geometry where their aspect ratio is too large:
what ``auto`` does with no layout) and at a registered sweep.  Readings any other
way are not scored (:func:`gate_key`; the reader falls back to the spread threshold
``ValidityParams.max_spread_ungated_fs``)."""


def gate_key(requested: str | None, method: str | None) -> str | None:
    """Which gate scores a reading asked for with ``requested`` and read with
    ``method`` (both :class:`pipeline.schema.Method` values), or None."""
    if requested == "virtual_points_sweep":
        return "virtual_points_sweep"
    if requested in ("auto", "virtual_points") and method in ("virtual_points", "raw"):
        return "virtual_points"
    return None


@dataclass(frozen=True)
class TrustModel:
    """Standardised logistic regression: risk = σ(bias + weights · (x − mean) / scale)."""

    mean: np.ndarray
    scale: np.ndarray
    weights: np.ndarray
    bias: float
    wrong_fs: float
    """The error (% of the sweep) the risk is the chance of exceeding."""
    max_risk: float
    """The threshold chosen when it was fitted (used where ``ValidityParams.max_risk``
    is ``"fitted"``, the default)."""
    meta: dict

    def threshold(self, max_risk: float | str | None) -> float | None:
        """The risk above which the reader refuses, for ``ValidityParams.max_risk``:
        ``"fitted"`` is this gate's own :attr:`max_risk`; a number or None as given."""
        return self.max_risk if max_risk == "fitted" else max_risk

    def risk(self, x: np.ndarray) -> float:
        z = self.bias + float(np.dot(self.weights, (np.asarray(x) - self.mean) / self.scale))
        return float(1.0 / (1.0 + np.exp(-np.clip(z, -50.0, 50.0))))

    def to_json(self) -> dict:
        return {
            "features": list(FEATURES),
            "mean": self.mean.tolist(),
            "scale": self.scale.tolist(),
            "weights": self.weights.tolist(),
            "bias": self.bias,
            "wrong_fs": self.wrong_fs,
            "max_risk": self.max_risk,
            "meta": self.meta,
        }

    @classmethod
    def from_json(cls, js: dict) -> TrustModel:
        """Raises ValueError, KeyError or TypeError for a record that is not one."""
        if js["features"] != list(FEATURES):
            raise ValueError(f"its features {js['features']} are not this reader's {list(FEATURES)}")
        arrays = [np.asarray(js[k], dtype=np.float64) for k in ("mean", "scale", "weights")]
        if any(a.shape != (len(FEATURES),) or not np.all(np.isfinite(a)) for a in arrays):
            raise ValueError(f"mean, scale and weights must be {len(FEATURES)} finite numbers each")
        if np.any(arrays[1] <= 0):
            raise ValueError("scale must be positive")
        mean, scale, weights = arrays
        bias, wrong_fs, max_risk = (float(js[k]) for k in ("bias", "wrong_fs", "max_risk"))
        if not (np.isfinite(bias) and np.isfinite(wrong_fs) and wrong_fs > 0 and 0 <= max_risk <= 1):
            raise ValueError(f"bias {bias}, wrong_fs {wrong_fs} (> 0), max_risk {max_risk} (0-1): bad")
        return cls(mean, scale, weights, bias, wrong_fs, max_risk, dict(js.get("meta", {})))


@dataclass(frozen=True)
class TrustGates:
    """The gate file: a :class:`TrustModel` per reading method (:data:`GATE_METHODS`)."""

    models: dict[str, TrustModel]

    def for_method(self, method: str | None) -> TrustModel | None:
        """The gate named ``method`` (:data:`GATE_METHODS`), or None."""
        return self.models.get(str(method)) if method is not None else None

    def for_reading(self, requested: str | None, method: str | None) -> TrustModel | None:
        """The gate of a reading asked for with ``requested``, read with ``method``."""
        return self.for_method(gate_key(requested, method))

    def save(self, path: Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        js = {"gates": {k: m.to_json() for k, m in self.models.items()}}
        path.write_text(json.dumps(js, indent=1) + "\n")
        return path

    @classmethod
    def load(cls, path: Path) -> TrustGates:
        """Raises ModelFileError for a file that is not a gate of these features."""
        try:
            js = json.loads(Path(path).read_text())
            if sorted(js["gates"]) != sorted(GATE_METHODS):
                raise ValueError(f"gates must be {GATE_METHODS}, got {sorted(js['gates'])}")
            return cls({k: TrustModel.from_json(v) for k, v in js["gates"].items()})
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
            raise ModelFileError(f"{path}: not a reliability gate: {e}") from e


@lru_cache(maxsize=4)
def load_trust(path: Path | None = None) -> TrustGates | None:
    """The gate at ``path`` (default: the bundled one; None where that is missing)."""
    if path is None:
        if not DEFAULT_TRUST_MODEL.is_file():
            return None
        path = DEFAULT_TRUST_MODEL
    return TrustGates.load(path)
