"""Small line plots drawn with OpenCV (no plotting library needed to run the benchmarks)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

COLOURS_BGR = [
    (180, 119, 31),
    (14, 127, 255),
    (44, 160, 44),
    (40, 39, 214),
    (189, 103, 148),
    (75, 86, 140),
    (194, 119, 227),
    (127, 127, 127),
]


@dataclass(frozen=True)
class Series:
    label: str
    x: np.ndarray
    y: np.ndarray


def _nice_ticks(lo: float, hi: float, n: int = 5) -> np.ndarray:
    span = max(hi - lo, 1e-9)
    step = 10 ** np.floor(np.log10(span / n))
    for m in (1, 2, 5, 10):
        if span / (step * m) <= n:
            step *= m
            break
    return np.arange(np.ceil(lo / step) * step, hi + step * 0.5, step)


def line_plot(
    panels: list[tuple[str, list[Series]]],
    *,
    xlabel: str,
    ylabel: str,
    panel_wh: tuple[int, int] = (560, 420),
    log_y: bool = False,
) -> np.ndarray:
    """Draw panels side by side; each is (title, series).  Returns a BGR image."""
    pw, ph = panel_wh
    img = np.full((ph, pw * len(panels), 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    all_y = np.concatenate([s.y[np.isfinite(s.y)] for _, ss in panels for s in ss] or [np.zeros(1)])
    all_x = np.concatenate([s.x for _, ss in panels for s in ss] or [np.zeros(1)])
    x_lo, x_hi = float(all_x.min()), float(all_x.max())
    if log_y:
        pos = all_y[all_y > 0]
        y_lo = 10 ** np.floor(np.log10(pos.min())) if pos.size else 1e-3
        y_hi = 10 ** np.ceil(np.log10(pos.max())) if pos.size else 1.0
    else:
        y_lo, y_hi = 0.0, float(all_y.max()) * 1.05 if all_y.size else 1.0
    left, right, top, bottom = 70, 20, 52, 55

    def fy(v: np.ndarray) -> np.ndarray:
        if log_y:
            v = np.log10(np.clip(v, y_lo, None))
            lo, hi = np.log10(y_lo), np.log10(y_hi)
        else:
            lo, hi = y_lo, y_hi
        return top + (1 - (v - lo) / (hi - lo)) * (ph - top - bottom)

    for k, (title, series) in enumerate(panels):
        x0 = k * pw

        def fx(v: np.ndarray, x0: int = x0) -> np.ndarray:
            return x0 + left + (v - x_lo) / max(x_hi - x_lo, 1e-9) * (pw - left - right)

        cv2.rectangle(img, (x0 + left, top), (x0 + pw - right, ph - bottom), (0, 0, 0), 1)
        yt = 10.0 ** np.arange(np.log10(y_lo), np.log10(y_hi) + 0.5) if log_y else _nice_ticks(y_lo, y_hi)
        for t in yt:
            y = int(fy(np.array(t)))
            cv2.line(img, (x0 + left, y), (x0 + pw - right, y), (225, 225, 225), 1)
            cv2.putText(img, f"{t:g}", (x0 + 8, y + 4), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        for t in _nice_ticks(x_lo, x_hi):
            x = int(fx(np.array(t)))
            cv2.putText(img, f"{t:g}", (x - 8, ph - bottom + 16), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, title, (x0 + left, 20), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, xlabel, (x0 + pw // 2 - 40, ph - 15), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        if k == 0:
            cv2.putText(img, ylabel, (x0 + 5, top - 10), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        for i, s in enumerate(series):
            colour = COLOURS_BGR[i % len(COLOURS_BGR)]
            ok = np.isfinite(s.y)
            pts = np.stack([fx(s.x[ok]), fy(s.y[ok])], axis=1).round().astype(np.int32)
            if len(pts) > 1:
                cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
            for p in pts:
                cv2.circle(img, tuple(int(v) for v in p), 3, colour, -1, cv2.LINE_AA)
            ly = top + 15 + 16 * i
            cv2.line(img, (x0 + left + 10, ly - 4), (x0 + left + 30, ly - 4), colour, 2)
            cv2.putText(img, s.label, (x0 + left + 35, ly), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return img
