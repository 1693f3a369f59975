"""Reading history: the final value of every stored reading (after review), as rows
for CSV / JSON export and as a trend plot per inspection point or gauge type.

Time is when the photo was taken (its EXIF capture time, camera local time), else
when it was imported into the workspace; ``time_source`` says which.  Rows are in
that order.
"""

from __future__ import annotations

import csv
import io
import json
from datetime import datetime

import cv2
import numpy as np

from .review import ReviewItem, reading_items

FIELDS = (
    "reading_id",
    "time",
    "image",
    "gauge_type",
    "inspection_point",
    "status",
    "value",
    "unit",
    "source",
    "model_status",
    "model_value",
    "reason",
    "confidence",
    "method",
    "flags",
    "decision",
    "decided_by",
    "decided_at",
    "time_source",
    "original_file",
)
"""Columns of the CSV / keys of the JSON export (a contract: add, never rename or drop)."""


def history_row(it: ReviewItem) -> dict:
    d = it.decision
    return {
        "reading_id": it.reading_id,
        "time": it.image_time,
        "image": it.image_file,
        "original_file": it.original_file,
        "gauge_type": it.gauge_type,
        "inspection_point": it.point,
        "status": it.final_status,
        "value": it.final_value,
        "unit": it.unit,
        "source": it.source,
        "model_status": it.status,
        "model_value": it.value,
        "reason": it.reason,
        "confidence": it.confidence,
        "method": it.method,
        "flags": list(it.flags),
        "decision": None if d is None else d.action,
        "decided_by": None if d is None else d.author,
        "decided_at": None if d is None else d.created_at,
        "time_source": it.time_source,
    }


def history(ws, *, gauge_type_id: int | None = None, point_id: int | None = None) -> list[dict]:
    items = reading_items(ws, gauge_type_id=gauge_type_id, point_id=point_id)
    items.sort(key=lambda it: (it.image_time, it.reading_id))
    return [history_row(it) for it in items]


FORMULA_START = ("=", "+", "-", "@", "\t", "\r")
"""A spreadsheet runs a cell that starts with one of these as a formula (OWASP)."""


def csv_cell(value: object) -> object:
    """A text cell made inert for spreadsheets: prefixed with ``'`` where it would
    start a formula (OWASP's rule); numbers and None pass unchanged."""
    if isinstance(value, str) and value.startswith(FORMULA_START):
        return "'" + value
    return value


def to_csv(rows: list[dict]) -> str:
    """The rows as CSV, every text cell made inert (:func:`csv_cell`); numbers stay numbers."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=FIELDS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: csv_cell(v) for k, v in {**r, "flags": ";".join(r["flags"])}.items()})
    return buf.getvalue()


def to_json(rows: list[dict]) -> str:
    return json.dumps(rows, indent=1) + "\n"


def _parse_time(s: str) -> float:
    return datetime.fromisoformat(s).timestamp()


def _time_labels(img: np.ndarray, rows: list[dict], span: tuple[float, float], margins) -> None:
    """Dates under the axis: five across a time span (one per reading when they share
    a time), each "YYYY-MM-DD HH:MM" in the plot's own scale, none cut at the edges."""
    h, w = img.shape[:2]
    left, right, bottom = margins
    t_lo, t_hi = span
    font = cv2.FONT_HERSHEY_SIMPLEX
    scale = max(0.38, min(0.6, w / 2000))
    if t_hi > t_lo:
        tz = datetime.fromisoformat(rows[0]["time"]).tzinfo  # as parsed: same zone back
        ticks = [(k / 4, datetime.fromtimestamp(t_lo + (t_hi - t_lo) * k / 4, tz=tz)) for k in range(5)]
        labels = [(frac, d.strftime("%Y-%m-%d %H:%M")) for frac, d in ticks]
    else:
        labels = [(0.5, rows[0]["time"][:16].replace("T", " "))]
    for frac, label in labels:
        (tw, _), _ = cv2.getTextSize(label, font, scale, 1)
        x = int(left + 10 + frac * (w - left - right - 20))
        x = min(max(0, x - tw // 2), w - tw - 2)
        cv2.putText(img, label, (x, h - bottom + 22), font, scale, (0, 0, 0), 1, cv2.LINE_AA)


def _marks_and_legend(img: np.ndarray, rows: list[dict], fx, fy, ok, margins) -> None:
    """Each reading's mark (dot, square for corrected or manual, ring when flagged, a
    cross on the time axis when it has no value) and the legend under the plot."""
    h = img.shape[0]
    left, bottom = margins
    font = cv2.FONT_HERSHEY_SIMPLEX
    base = h - bottom - 6
    for r, x, y, good in zip(rows, fx, fy, ok, strict=True):
        if not good:
            cv2.drawMarker(img, (int(round(x)), base), (40, 39, 214), cv2.MARKER_TILTED_CROSS, 10, 2)
            continue
        p = (int(round(x)), int(round(y)))
        if r["source"] in ("corrected", "manual"):
            cv2.rectangle(img, (p[0] - 5, p[1] - 5), (p[0] + 5, p[1] + 5), (44, 160, 44), -1)
        else:
            cv2.circle(img, p, 4, (180, 119, 31), -1, cv2.LINE_AA)
        if r["flags"]:
            cv2.circle(img, p, 8, (14, 127, 255), 2, cv2.LINE_AA)
    legend = (
        ("reading", (180, 119, 31)),
        ("flagged", (14, 127, 255)),
        ("corrected / manual", (44, 160, 44)),
        ("unavailable / rejected", (40, 39, 214)),
    )
    x = left + 10
    for label, colour in legend:
        cv2.circle(img, (x, h - 14), 5, colour, -1)
        cv2.putText(img, label, (x + 10, h - 10), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        x += 20 + 9 * len(label)


def trend_plot(
    rows: list[dict], *, title: str, value_range: tuple[float, float] | None = None, wh=(900, 360)
) -> np.ndarray:
    """BGR trend plot of final values over time: a line through the ok readings, dots
    for model readings, rings around flagged ones, squares for corrected or manual
    values, and red crosses on the time axis for unavailable or rejected readings."""
    w, h = wh
    img = np.full((h, w, 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    left, right, top, bottom = 70, 20, 40, 50
    cv2.putText(img, title, (left, 24), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.rectangle(img, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
    if not rows:
        cv2.putText(img, "no readings yet", (w // 2 - 70, h // 2), font, 0.6, (90, 90, 90), 1, cv2.LINE_AA)
        return img
    t = np.array([_parse_time(r["time"]) for r in rows])
    vals = np.array([np.nan if r["value"] is None else float(r["value"]) for r in rows])
    ok = np.isfinite(vals)
    if value_range is not None:
        lo, hi = value_range
    elif ok.any():
        lo, hi = float(vals[ok].min()), float(vals[ok].max())
    else:
        lo, hi = 0.0, 1.0
    if hi - lo < 1e-9:
        lo, hi = lo - 0.5, hi + 0.5
    # One slot per reading when times coincide (a batch imported at once): keep their order.
    t_lo, t_hi = float(t.min()), float(t.max())
    xs = (
        (t - t_lo) / (t_hi - t_lo)
        if t_hi > t_lo
        else np.linspace(0, 1, len(t))
        if len(t) > 1
        else np.zeros(1)
    )
    fx = left + 10 + xs * (w - left - right - 20)
    fy = top + (1 - (np.clip(vals, lo, hi) - lo) / (hi - lo)) * (h - top - bottom)
    for k in range(5):
        v = lo + (hi - lo) * k / 4
        y = int(top + (1 - k / 4) * (h - top - bottom))
        cv2.line(img, (left, y), (w - right, y), (225, 225, 225), 1)
        cv2.putText(img, f"{v:.4g}", (6, y + 4), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    _time_labels(img, rows, (t_lo, t_hi), (left, right, bottom))
    unit = next((r["unit"] for r in rows if r["unit"]), "")
    cv2.putText(img, unit, (6, top - 8), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    pts = np.stack([fx[ok], fy[ok]], axis=1).round().astype(np.int32)
    if len(pts) > 1:
        cv2.polylines(img, [pts], False, (180, 119, 31), 2, cv2.LINE_AA)
    _marks_and_legend(img, rows, fx, fy, ok, (left, bottom))
    return img
