"""A gauge's scale from the numerals printed on its dial (``gauge scale``).

Steps: OCR on the dial's crop and round its ring (:class:`DialOcr`, rapidocr's bundled PP-OCR models on
onnxruntime; nothing is downloaded), each token parsed as a number or a unit word (:func:`parse_number`,
:func:`parse_unit`), each number placed at its dial angle about the centre, and value against angle fitted
robustly (:func:`fit_scale`): a straight line by RANSAC over every pair of numerals and every place the
scale may start (the gaps between numerals), the numerals off the line (a serial number, a year, the brand,
a second scale in another unit) left out. From the fit: min and max (the extreme numerals on it), the dial
angles of min, mid and max (the registered layout) and the direction. A fit with too few numerals, too small
a span or numerals at scattered radii gives no proposal: a wrong scale is a wrong reading.

Limits (today): one linear scale (a non-linear scale's numerals do not fit one line and give no proposal);
angles are measured in the photo, not on a rectified face, so an oblique view bends them (a few degrees at
30° of tilt).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from itertools import combinations

import cv2
import numpy as np

from .errors import ModelFileError
from .geometry import circular_distance_deg, cw_delta_deg, dial_angle_deg, dial_point, signed_delta_deg
from .schema import DialLayout, Direction, GaugeSpec

_NUMBER = re.compile(r"^[+-]?(\d+([.,]\d+)?|[.,]\d+)$")
_THOUSANDS = re.compile(r"^[+-]?[1-9]\d{0,2}(,\d{3})+$")

_UNIT_NAMES = (
    "bar",
    "mbar",
    "psi",
    "kPa",
    "MPa",
    "Pa",
    "°C",
    "°F",
    "kg/cm²",
    "kgf/cm²",
    "inHg",
    "mmHg",
    "mH2O",
)
UNITS = {u.lower(): u for u in (*_UNIT_NAMES, "A", "V", "%")} | {
    "℃": "°C",
    "℉": "°F",
    "kg/cm2": "kg/cm²",
    "kgf/cm2": "kgf/cm²",
}
"""Unit words as OCR reads them (lower case) → the unit a gauge type registers."""


def parse_number(text: str) -> float | None:
    """The number a token spells (signs, decimals, a comma as decimal mark or as the
    thousands' separator of ``1,000``), or None for anything else."""
    t = text.strip().replace(" ", "").replace("−", "-").replace("–", "-").strip("·•'\"`:;")
    if _THOUSANDS.match(t):
        return float(t.replace(",", ""))
    if not _NUMBER.match(t):
        return None
    return float(t.replace(",", "."))


def parse_unit(text: str) -> str | None:
    """The unit a token names (:data:`UNITS`; the first of its words that is one), or None."""
    for word in text.strip().lower().replace("(", " ").replace(")", " ").split():
        if word in UNITS:
            return UNITS[word]
    return None


@dataclass(frozen=True)
class Token:
    """One OCR result: its text, its centre in image pixels and the recogniser's score."""

    text: str
    xy: np.ndarray
    score: float


@dataclass(frozen=True)
class ScaleFit:
    """Value against dial angle: ``value = slope * (angle - cut) % 360 + intercept``."""

    cut_deg: float
    """The dial angle the unwrapping starts from (in the gap where the scale is not)."""
    slope: float
    """Value per degree clockwise (negative: the values rise counter-clockwise)."""
    intercept: float
    inliers: np.ndarray
    """Indices of the numerals on the line."""
    residual_deg: float
    """Their RMS distance from the line, in degrees."""

    def angle_of(self, value: float) -> float:
        """The dial angle (degrees, 0-360) where ``value`` lies on the fitted scale."""
        return float((self.cut_deg + (value - self.intercept) / self.slope) % 360.0)

    def value_at(self, angle_deg: float) -> float:
        """The value the fitted scale gives at dial angle ``angle_deg`` (unwrapped from
        the cut, as the fit was)."""
        return float(self.slope * ((angle_deg - self.cut_deg) % 360.0) + self.intercept)


MIN_NUMERALS = 3
"""A scale needs at least this many numerals on its line."""
MIN_SPAN_DEG = 90.0
"""... spanning at least this much of the dial."""
TOL_DEG = 4.0
"""A numeral is on the line when its angle is within this of the line's angle for its
value, about the centre the fit settles on."""
SEARCH_TOL_DEG = 9.0
"""... and, in the search about the given centre (a crop model's centre is a few % of
the radius off, which bends the numerals' angles by several degrees), this."""
END_TOL_DEG = 15.0
"""The lowest and highest numerals must lie within this of the scale's start and end
marks where those are known (keypoints): otherwise the numerals read stop short of
an end (a "0" under the needle, a last numeral missed) and min or max is unknown."""
EXTEND_STEPS = 1
"""Where the lowest numeral read stops short of the start mark, the scale is carried
on to the mark (by the fitted line) when the value there is 0, within
:data:`EXTEND_TOL` of a step, at most this many steps on: the "0" a needle at rest
covers, or that the OCR misses alone.  A person reading the dial does the same.
Only to 0: carried to other values (the end, a vacuum or differential range) it
proposed a wrong range on 2 of 72 real dials (a compound gauge's -30 inHg start
stays wrong even so: its vacuum part is spaced otherwise)."""
EXTEND_TOL = 0.2
"""... within this fraction of a step (a fifth of the angle between numerals)."""
CENTRE_PRIOR = 0.1
"""A shift of the given centre by this fraction of the numerals' radius weighs as much
as one degree of a numeral off the line."""
MAX_CENTRE_SHIFT = 0.25
"""The fit may move the centre by at most this fraction of the numerals' median radius."""
RADIUS_SPREAD = 0.3
"""The line's numerals lie within this fraction of their median radius from it."""


def _line(t: np.ndarray, v: np.ndarray, i: int, j: int) -> tuple[float, float] | None:
    if abs(t[j] - t[i]) < 5.0 or v[j] == v[i]:
        return None
    b = (v[j] - v[i]) / (t[j] - t[i])
    return b, v[i] - b * t[i]


def fit_scale(
    values: np.ndarray, angles_deg: np.ndarray, radii: np.ndarray, *, tol_deg: float = TOL_DEG
) -> ScaleFit | None:
    """The straight scale the most numerals (``values`` at dial ``angles_deg`` and ``radii`` about the
    centre) lie on, or None when none holds :data:`MIN_NUMERALS` numerals over :data:`MIN_SPAN_DEG`. Every
    gap between neighbouring numerals is tried as the place the scale does not cover (the unwrap's cut),
    every pair of numerals as the line; the best line (most numerals within ``tol_deg``, then the smallest
    residual) is refitted by least squares on its numerals."""
    v = np.asarray(values, float)
    a = np.asarray(angles_deg, float) % 360.0
    r = np.asarray(radii, float)
    n = len(v)
    if n < MIN_NUMERALS:
        return None
    order = np.sort(a)
    cuts = (order + np.diff(np.append(order, order[0] + 360.0)) / 2) % 360.0
    best = None
    for cut in cuts:
        t = cw_delta_deg(cut, a)
        for i, j in combinations(range(n), 2):
            line = _line(t, v, i, j)
            if line is None:
                continue
            b, c = line
            off = np.abs(t - (v - c) / b)
            inl = np.flatnonzero(off <= tol_deg)
            if len(inl) < MIN_NUMERALS:
                continue
            med_r = float(np.median(r[inl]))
            inl = inl[np.abs(r[inl] - med_r) <= RADIUS_SPREAD * med_r]
            if len(inl) < MIN_NUMERALS or len(np.unique(v[inl])) < len(inl):
                continue
            res = float(np.sqrt(np.mean(off[inl] ** 2)))
            key = (len(inl), -res)
            if best is None or key > best[0]:
                best = (key, cut, inl)
    if best is None:
        return None
    _, cut, inl = best
    t = cw_delta_deg(cut, a[inl])
    if np.ptp(t) < MIN_SPAN_DEG:
        return None
    # Least squares of angle on value (the values are exact, the angles measured).
    A = np.stack([v[inl], np.ones(len(inl))], 1)
    (k, t0), *_ = np.linalg.lstsq(A, t, rcond=None)
    if abs(k) < 1e-12:
        return None
    res = float(np.sqrt(np.mean((A @ np.array([k, t0]) - t) ** 2)))
    return ScaleFit(cut_deg=float(cut), slope=1.0 / k, intercept=-t0 / k, inliers=inl, residual_deg=res)


@dataclass(frozen=True)
class Numeral:
    """A token read as a number: where it is and whether the fitted scale uses it."""

    text: str
    value: float
    xy: np.ndarray
    score: float
    used: bool

    def to_json(self) -> dict:
        return {
            "text": self.text,
            "value": self.value,
            "xy": [round(float(c), 2) for c in self.xy],
            "confidence": round(self.score, 4),
            "used": self.used,
        }


@dataclass(frozen=True)
class ScaleProposal:
    """What the numerals say about one gauge's scale (``gauge scale``'s record)."""

    status: str
    """``ok`` or ``unavailable``."""
    reason: str | None = None
    min_value: float | None = None
    max_value: float | None = None
    unit: str | None = None
    direction: Direction | None = None
    layout: DialLayout | None = None
    ticks: list[tuple[float, float]] = field(default_factory=list)
    """(value, dial angle) of the numerals the fit used, by value."""
    numerals: list[Numeral] = field(default_factory=list)
    confidence: float = 0.0
    second_scale: bool = False
    """The numerals the fit left out form a second scale (another unit): said, not used."""
    extended: tuple[str, ...] = ()
    """``("start",)`` where no numeral read gives the minimum: the fitted scale carried
    on to the start mark, at 0 (:data:`EXTEND_STEPS`)."""

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def spec(self) -> GaugeSpec | None:
        """The gauge spec this proposal registers (range, unit, direction, layout), or
        None where nothing is proposed."""
        if not self.ok:
            return None
        return GaugeSpec(
            id="auto",
            name="scale from numerals",
            unit=self.unit or "",
            min_value=self.min_value,
            max_value=self.max_value,
            direction=self.direction,
            layout=self.layout,
        )  # propose_scale gives min < max and a layout that validates

    def to_json(self) -> dict:
        lay = self.layout
        return {
            "status": self.status,
            "reason": self.reason,
            "min": self.min_value,
            "max": self.max_value,
            "unit": self.unit,
            "direction": None if self.direction is None else self.direction.value,
            "layout": None
            if lay is None
            else {"start_deg": lay.start_deg, "mid_deg": lay.mid_deg, "end_deg": lay.end_deg},
            "ticks": [{"value": v, "angle_deg": round(a, 2)} for v, a in self.ticks],
            "numerals": [n.to_json() for n in self.numerals],
            "confidence": round(self.confidence, 3),
            "second_scale": self.second_scale,
            "extended": list(self.extended),
        }


def _settle_centre(values: np.ndarray, xy: np.ndarray, centre: np.ndarray, fit: ScaleFit) -> np.ndarray:
    """The centre about which the fit's numerals lie closest to one straight scale (Gauss-Newton on the
    centre and the line, numeric Jacobian): a linear scale's numerals are evenly spread in angle about the
    true centre only. The given centre is a prior (:data:`CENTRE_PRIOR`): numerals on an arc fit a far centre
    and a small sweep nearly as well, and nothing else holds the centre there."""
    inl = fit.inliers
    v, p = values[inl], xy[inl]
    r0 = float(np.median(np.linalg.norm(p - centre, axis=1)))

    def residuals(q: np.ndarray) -> np.ndarray:
        t = cw_delta_deg(fit.cut_deg, dial_angle_deg(p, q[:2]))
        return np.concatenate([t - (q[2] * v + q[3]), (q[:2] - centre) / (CENTRE_PRIOR * r0)])

    q = np.array([centre[0], centre[1], 1.0 / fit.slope, -fit.intercept / fit.slope])
    for _ in range(10):
        r = residuals(q)
        J = np.empty((len(r), 4))
        for k in range(4):
            dq = np.zeros(4)
            dq[k] = 1e-3 * (r0 if k < 2 else max(abs(q[k]), 1e-3))
            J[:, k] = (residuals(q + dq) - r) / dq[k]
        step = np.linalg.lstsq(J, -r, rcond=None)[0]
        q = q + step
        if np.linalg.norm(step[:2]) < 1e-3 * r0:
            break
    if not np.all(np.isfinite(q)) or np.linalg.norm(q[:2] - centre) > MAX_CENTRE_SHIFT * r0:
        return centre
    return q[:2]


def _ends_refusal(
    values: np.ndarray, used: np.ndarray, rest: np.ndarray, ends, centre: np.ndarray
) -> str | None:
    """Why the fitted scale's ends are not trusted, or None: ``ends`` gives, for start and end, the mark
    (keypoint, or None), the fit's angle and the value there; the extreme numerals must lie at the marks
    (:data:`END_TOL_DEG`), and no numeral left out (``rest``) may continue the scale's steps (then the fit
    cannot tell where it ends)."""
    for name, (mark, angle, value) in zip(("start", "end"), ends, strict=True):
        if mark is None:
            continue
        off = float(circular_distance_deg(dial_angle_deg(np.asarray(mark, float)[None], centre)[0], angle))
        if off > END_TOL_DEG:
            return (
                f"the numerals read stop short of the scale's {name}: {value:g} lies {off:.0f} degrees "
                f"from the {name} mark (its numeral not read)"
            )
    lo, hi = ends[0][2], ends[1][2]
    step = float(np.median(np.diff(np.unique(values[used]))))
    beyond = [
        float(values[k]) for k in rest if np.isclose(values[k], lo - step) or np.isclose(values[k], hi + step)
    ]
    if beyond:
        return (
            f"{beyond[0]:g} continues the scale's numerals ({lo:g} to {hi:g}, step {step:g}) but lies off "
            "their line: the fit cannot tell where the scale ends"
        )
    return None


def propose_scale(
    tokens: list[Token],
    centre_xy: np.ndarray,
    start_xy: np.ndarray | None = None,
    end_xy: np.ndarray | None = None,
) -> ScaleProposal:
    """The scale the numerals among ``tokens`` spell about the dial's ``centre_xy``
    (searched about it with :data:`SEARCH_TOL_DEG`, then the centre settled where a
    straight scale fits its numerals best, :data:`TOL_DEG` there).  With the scale's
    ``start_xy`` and ``end_xy`` marks (keypoints), the extreme numerals must lie at
    them (:data:`END_TOL_DEG`)."""
    units = [u for u in (parse_unit(t.text) for t in tokens) if u is not None]
    unit = max(units, key=units.count) if units else None  # a tie: the first read
    nums = [(t, parse_number(t.text)) for t in tokens]
    nums = [(t, v) for t, v in nums if v is not None]
    if not nums:
        return ScaleProposal("unavailable", "no numerals read on the dial", unit=unit)
    xy = np.array([t.xy for t, _ in nums], float)
    values = np.array([v for _, v in nums])
    c = np.asarray(centre_xy, float)
    fit = fit_scale(values, dial_angle_deg(xy, c), np.linalg.norm(xy - c, axis=1), tol_deg=SEARCH_TOL_DEG)
    if fit is not None and len(fit.inliers) >= 4:  # four numerals fix the centre and the line
        c = _settle_centre(values, xy, c, fit)
    angles = dial_angle_deg(xy, c)
    radii = np.linalg.norm(xy - c, axis=1)
    fit = fit_scale(values, angles, radii)
    used_set = set() if fit is None else set(fit.inliers.tolist())
    numerals = [Numeral(t.text, v, t.xy, t.score, used=k in used_set) for k, (t, v) in enumerate(nums)]

    def refuse(reason: str) -> ScaleProposal:
        return ScaleProposal("unavailable", reason, unit=unit, numerals=numerals)

    if fit is None:
        return refuse(
            f"the {len(nums)} numerals read do not fit one scale "
            f"(needs {MIN_NUMERALS} on a line over {MIN_SPAN_DEG:.0f} degrees)"
        )
    used = fit.inliers
    lo, hi = float(values[used].min()), float(values[used].max())
    lo, extended_start = _carried_to_zero(fit, values[used], lo, start_xy, c)
    extended = ("start",) if extended_start else ()
    start, end = fit.angle_of(lo), fit.angle_of(hi)
    mid = fit.angle_of((lo + hi) / 2)
    # The registered layout's angles, with the mid mark at 0 (only the angles between
    # the marks matter to a reading; a photo's roll turns them all).
    rel = [float(signed_delta_deg(mid, a_)) for a_ in (start, end)]
    try:
        layout = DialLayout(
            start_deg=round(rel[0], 2), mid_deg=0.0, end_deg=round(rel[1], 2), source="numerals"
        )
    except ValueError as e:
        return refuse(f"the fitted layout is degenerate: {e}")
    rest = np.setdiff1d(np.arange(len(values)), used)
    why = _ends_refusal(values, used, rest, ((start_xy, start, lo), (end_xy, end, hi)), c)
    if why is not None:
        return refuse(why)
    second = len(rest) >= MIN_NUMERALS and fit_scale(values[rest], angles[rest], radii[rest]) is not None
    span = float(np.ptp(cw_delta_deg(fit.cut_deg, angles[used])))
    confidence = (
        min(1.0, len(used) / 5) * min(1.0, span / 180.0) * max(0.0, 1.0 - fit.residual_deg / TOL_DEG)
    ) * (len(used) / len(values)) ** 0.5
    confidence *= 0.8 ** len(extended)
    ticks = sorted((float(values[k]), float(angles[k])) for k in used)
    return ScaleProposal(
        "ok",
        None,
        min_value=lo,
        max_value=hi,
        unit=unit,
        direction=layout.direction,
        layout=layout,
        ticks=ticks,
        numerals=numerals,
        confidence=float(confidence),
        second_scale=bool(second),
        extended=extended,
    )


def _carried_to_zero(
    fit: ScaleFit, used_values: np.ndarray, lo: float, start_xy, centre: np.ndarray
) -> tuple[float, bool]:
    """The scale's minimum: ``lo`` (the lowest numeral on the line), or 0 where the line reaches 0 at the
    ``start_xy`` mark one step on (:data:`EXTEND_STEPS`, :data:`EXTEND_TOL`); and whether it was carried.
    ``lo`` itself where the numeral lies at the mark or the mark is not known."""
    if start_xy is None:
        return lo, False
    mark_deg = float(dial_angle_deg(np.asarray(start_xy, float)[None], centre)[0])
    if circular_distance_deg(mark_deg, fit.angle_of(lo)) <= END_TOL_DEG:
        return lo, False
    steps = np.diff(np.unique(used_values))
    if not steps.size:
        return lo, False
    step = float(np.min(steps))
    if abs(fit.value_at(mark_deg)) > EXTEND_TOL * step or not 0.5 < lo / step <= EXTEND_STEPS + 1e-9:
        return lo, False
    return 0.0, True


OCR_SIDE = 480
"""The dial crop's longer side for the OCR's text detector, pixels."""
UPRIGHT_TOL_DEG = 10.0
"""A dial turned by more than this in the photo is also read turned upright."""
CROP_MARGIN = 0.08
"""The crop round a gauge's box, a fraction of its side each way (numerals printed
outside the tick arc stay in)."""
RING_RADII = (1.45, 0.6)
"""The numeral ring's outer and inner radius (its top and bottom row unwrapped), in the marks' radius."""
RING_PIECES, RING_OVERLAP_DEG = 3, 15.0
"""The ring is read in this many arcs from the scale's gap, each this much longer at both ends, stacked."""


class DialOcr:
    """rapidocr (PP-OCR detection and recognition, bundled ONNX models, onnxruntime) on dial crops. Raises
    ModelFileError when rapidocr or its bundled models are missing; never downloads."""

    def __init__(self, *, ring: bool = True) -> None:
        import logging

        self.ring = ring
        """Also read the numerals round the ring (:meth:`read_ring`)."""
        try:
            from rapidocr import RapidOCR
        except ImportError as e:
            raise ModelFileError(
                f"reading numerals needs rapidocr: pip install 'gauge-reader[ocr]' (or rapidocr): {e}"
            ) from e
        logging.getLogger("RapidOCR").setLevel(logging.WARNING)
        self._check_bundled()
        self.engine = RapidOCR(
            params={
                "Global.use_cls": False,
                "Global.log_level": "warning",
                "Det.limit_side_len": OCR_SIDE,
                "Det.limit_type": "max",
            }
        )

    @staticmethod
    def _check_bundled() -> None:
        from importlib.resources import files

        models = files("rapidocr") / "models"
        for name in ("PP-OCRv6_det_small.onnx", "PP-OCRv6_rec_small.onnx"):
            if not (models / name).is_file():
                raise ModelFileError(
                    f"rapidocr's bundled model {name} is missing from {models} (it would be downloaded: "
                    "reinstall rapidocr from its wheel)"
                )

    def read(self, image_bgr: np.ndarray, box_xyxy: np.ndarray, rotation_deg: float = 0.0) -> list[Token]:
        """Tokens in the square crop about ``box_xyxy`` (its longer side plus :data:`CROP_MARGIN`), turned by
        ``rotation_deg`` counter-clockwise first (so that numerals printed upright on a dial photographed
        turned read upright); their centres in image pixels."""
        x0, y0, x1, y1 = (float(v) for v in box_xyxy)
        side = max(x1 - x0, y1 - y0) * (1 + 2 * CROP_MARGIN)
        if not np.isfinite(side) or side < 8:
            return []
        s = OCR_SIDE / side
        # Image -> crop: about the box's centre, turned, scaled to OCR_SIDE.
        A = cv2.getRotationMatrix2D(((x0 + x1) / 2, (y0 + y1) / 2), rotation_deg, s)
        A[:, 2] += OCR_SIDE / 2 - np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        crop = cv2.warpAffine(
            image_bgr,
            A,
            (OCR_SIDE, OCR_SIDE),
            flags=cv2.INTER_AREA if s < 1 else cv2.INTER_CUBIC,
            borderMode=cv2.BORDER_REPLICATE,
        )
        out = self.engine(crop)
        if out.boxes is None or out.txts is None:
            return []
        back = cv2.invertAffineTransform(A)
        return [
            Token(text=str(t), xy=back[:, :2] @ np.asarray(b, float).mean(0) + back[:, 2], score=float(sc))
            for b, t, sc in zip(out.boxes, out.txts, out.scores, strict=True)
        ]

    def read_dial(
        self, image_bgr: np.ndarray, box_xyxy: np.ndarray, centre_xy: np.ndarray, up_xy: np.ndarray | None
    ) -> list[Token]:
        """Tokens of one dial: read with the dial turned upright (``up_xy``, the scale's mid mark, straight
        above ``centre_xy``) and, when that turn exceeds :data:`UPRIGHT_TOL_DEG`, also as photographed;
        tokens of the same text within a tenth of the box of each other counted once."""
        turns = [0.0]
        if up_xy is not None:
            up = dial_angle_deg(np.asarray(up_xy, float)[None], np.asarray(centre_xy, float))[0]
            roll = float(signed_delta_deg(0.0, up))
            if abs(roll) > UPRIGHT_TOL_DEG:
                turns = [roll, 0.0]
        tokens: list[Token] = []
        for turn in turns:
            # cv2's angle turns the image counter-clockwise: a roll of +r (mid mark r degrees
            # clockwise of up) is undone by turning the crop r counter-clockwise.
            _merge(tokens, self.read(image_bgr, box_xyxy, rotation_deg=turn), box_xyxy)
        return tokens

    def read_ring(self, image_bgr: np.ndarray, centre_xy: np.ndarray, radius_px: float, gap_deg: float):
        """Tokens of numerals printed round the dial (along the ring, tops outward): the ring
        :data:`RING_RADII` × ``radius_px`` about ``centre_xy`` unwrapped from the dial angle ``gap_deg``
        clockwise, so such numerals stand upright, in :data:`RING_PIECES` arcs stacked into one image; their
        centres in image pixels."""
        c = np.asarray(centre_xy, float)
        if not (np.isfinite(radius_px) and radius_px >= 8 and np.all(np.isfinite(c))):
            return []
        (r_out, r_in), w, sep = RING_RADII, OCR_SIDE, 8
        span = 360.0 / RING_PIECES + 2 * RING_OVERLAP_DEG
        h = int(round((r_out - r_in) * w / ((r_out + r_in) / 2 * np.radians(span))))  # rows as columns

        def at(u, v, piece):  # ring pixels -> image pixels
            a = gap_deg - RING_OVERLAP_DEG + piece * 360.0 / RING_PIECES + span * (u + 0.5) / w
            return dial_point(a.ravel(), radius_px * (r_out - (r_out - r_in) * (v.ravel() + 0.5) / h), c)

        half, (ih, iw) = r_out * radius_px + 2, image_bgr.shape[:2]
        x0, y0 = max(int(c[0] - half), 0), max(int(c[1] - half), 0)
        x1, y1 = min(int(c[0] + half) + 2, iw), min(int(c[1] + half) + 2, ih)
        if x1 <= x0 or y1 <= y0:
            return []
        k = min(1.0, 1.5 * w / (np.radians(span) * radius_px * r_out))  # outer columns skip no pixel
        region = image_bgr[y0:y1, x0:x1]
        small = cv2.resize(region, None, fx=k, fy=k, interpolation=cv2.INTER_AREA) if k < 1 else region
        (v, u), pieces = np.mgrid[:h, :w].astype(np.float64), []
        for p in range(RING_PIECES):
            m = ((at(u, v, p) - [x0, y0]) * k + 0.5 * (k - 1)).reshape(h, w, 2).astype(np.float32)
            pieces.append(
                cv2.remap(small, m[..., 0], m[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            )
            pieces.append(np.full((sep, w, 3), 255, np.uint8))
        out = self.engine(np.vstack(pieces[:-1]))
        if out.boxes is None or out.txts is None:
            return []
        tokens, edge = [], RING_OVERLAP_DEG / span * w
        for b, t, sc in zip(out.boxes, out.txts, out.scores, strict=True):
            x, y = np.asarray(b, float).mean(0)
            if not edge <= x + 0.5 < w - edge:  # in an overlap: read whole (or cut) in the next arc
                continue
            p = min(int(y // (h + sep)), RING_PIECES - 1)
            xy = at(np.array([x]), np.array([min(y - p * (h + sep), h - 1.0)]), p)[0]
            tokens.append(Token(text=str(t), xy=xy, score=float(sc)))
        return tokens

    def propose(self, image_bgr: np.ndarray, box_xyxy: np.ndarray, keypoints_xy: np.ndarray) -> ScaleProposal:
        """The scale proposal of one gauge from its box and its five keypoints
        (:data:`~pipeline.schema.KEYPOINT_NAMES` order): read upright by the mid mark and round the ring
        (:meth:`read_ring`), fitted about the centre, the ends checked at the start and end marks."""
        start, mid, end, centre, _ = np.asarray(keypoints_xy, float)
        tokens = self.read_dial(image_bgr, box_xyxy, centre, mid)
        if self.ring:
            radius = float(np.mean(np.linalg.norm(np.stack([start, mid, end]) - centre, axis=1)))
            gap = float(dial_angle_deg(mid[None], centre)[0]) + 180.0
            _merge(tokens, self.read_ring(image_bgr, centre, radius, gap), box_xyxy)
        return propose_scale(tokens, centre, start_xy=start, end_xy=end)


def _merge(tokens: list[Token], new: list[Token], box_xyxy: np.ndarray) -> None:
    """Append to ``tokens`` those of ``new`` not already read (the same text within a tenth of the box)."""
    near = 0.1 * float(max(box_xyxy[2] - box_xyxy[0], box_xyxy[3] - box_xyxy[1]))
    for t in new:
        if not any(u.text == t.text and np.linalg.norm(u.xy - t.xy) < near for u in tokens):
            tokens.append(t)
