"""By-eye labels of the real needle photos: the scale's start and end marks, the
needle's pivot, its tip, and the printed scale range, which the sources lack.

The sources (``../shared/data/real-needles``, :mod:`datasets.real_needles`) label
the needle only, so the crop model never saw a real scale mark and the real
development set could not measure one.  ``labels/real-needles-eye.jsonl`` holds,
for every valid photo and for one copy of every train photo (Roboflow's three
augmented copies differ only by flips and photometric changes), points placed by
eye on a gridded view of the photo at 2 ×, each checked on a 6 × zoom, in the
photo's own pixels.  They were placed on 2026-12-22 by this project's helper
sessions (AI agents looking at the rendered views, eight batches), not by plant
staff, and checked on contact sheets of 32 photos; most are marked ``unsure`` (a
start mark hidden under a needle at rest, estimated along it; heavy noise on the
train copies).  Fields:

- ``start`` / ``end``: on the tick arc (the outer ends of the tick marks) at the
  scale's minimum / maximum, the outermost scale where a dial has two;
- ``centre``: the needle's pivot;
- ``tip``: the main needle's tip (valid photos; train photos from a later pass);
- ``min``, ``max``, ``unit``, ``direction`` (``cw`` / ``ccw`` as the photo shows
  it), ``quality`` (``clear`` / ``unsure`` / ``unreadable``), ``note``;
- ``value``: what the needle reads, by eye on that scale (valid photos; read in a
  second pass that saw none of the points).

A point is null where it was hidden or not legible.  The other two copies of a
train photo take its labels through the flip that maps its needle labels onto
theirs (:func:`load_eye_labels`).  Attribution of the photos: see
:mod:`datasets.real_needles`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from pipeline.errors import AnnotationFileError

EYE_LABELS = Path(__file__).parent / "labels" / "real-needles-eye.jsonl"
POINTS = ("start", "end", "centre", "tip")


@dataclass(frozen=True)
class EyeLabel:
    """One photo's by-eye labels (pixels of that photo; None where not given)."""

    key: str
    """``<source>/<split>/images/<file>``, relative to the real-needles folder."""
    start: np.ndarray | None
    end: np.ndarray | None
    centre: np.ndarray | None
    tip: np.ndarray | None
    min_value: float | None
    max_value: float | None
    unit: str | None
    direction: str | None
    quality: str
    note: str = ""
    value: float | None = None
    """The value the main needle shows, read by eye on that scale (valid photos; a
    second, separate pass over the photos)."""
    flip: tuple[bool, bool] = (False, False)
    """(x, y) flips from the photo labelled by eye to this one (its augmented copy)."""

    def flipped(self, key: str, fx: bool, fy: bool, wh: tuple[int, int]) -> EyeLabel:
        def f(p):
            return None if p is None else _flipped(p, fx, fy, wh)

        direction = self.direction
        if direction in ("cw", "ccw") and fx != fy:  # one mirror turns the sweep round
            direction = "ccw" if direction == "cw" else "cw"
        return replace(
            self,
            key=key,
            start=f(self.start),
            end=f(self.end),
            centre=f(self.centre),
            tip=f(self.tip),
            direction=direction,
            flip=(fx, fy),
        )

    @property
    def has_marks(self) -> bool:
        return self.start is not None and self.end is not None and self.quality != "unreadable"


def _flipped(p: np.ndarray, fx: bool, fy: bool, wh: tuple[int, int]) -> np.ndarray:
    """Point ``p`` in a copy of a ``wh`` photo flipped in x (``fx``) and / or y (``fy``)."""
    return np.array([wh[0] - p[0] if fx else p[0], wh[1] - p[1] if fy else p[1]])


def _point(v, where: str) -> np.ndarray | None:
    if v is None:
        return None
    p = np.asarray(v, float)
    if p.shape != (2,) or not np.all(np.isfinite(p)):
        raise AnnotationFileError(f"{where}: a point must be [x, y], got {v!r}")
    return p


def _number(v, where: str) -> float | None:
    if v is None:
        return None
    try:
        return float(v)
    except (TypeError, ValueError) as e:
        raise AnnotationFileError(f"{where}: not a number: {v!r}") from e


def read_eye_labels(path: Path = EYE_LABELS) -> dict[str, EyeLabel]:
    """The labels as written (the photos labelled by eye), by key.  Raises
    AnnotationFileError naming the line for a malformed one."""
    out: dict[str, EyeLabel] = {}
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip():
            continue
        where = f"{path}:{n}"
        try:
            d = json.loads(line)
            key = str(d["key"])
        except (json.JSONDecodeError, KeyError, TypeError) as e:
            raise AnnotationFileError(f"{where}: not a label line ({e})") from e
        out[key] = EyeLabel(
            key=key,
            **{p: _point(d.get(p), where) for p in POINTS},
            min_value=_number(d.get("min"), where),
            max_value=_number(d.get("max"), where),
            unit=d.get("unit"),
            direction=d.get("direction"),
            quality=str(d.get("quality", "unsure")),
            note=str(d.get("note", "")),
            value=_number(d.get("value"), where),
        )
    return out


def copy_group(key: str) -> str:
    """The photo a Roboflow copy was made from (``name_jpg.rf.<hash>.jpg`` -> ``name_jpg``)."""
    folder, _, name = key.rpartition("/")
    return f"{folder}/{name.split('.rf.')[0]}"


def flip_between(a: list[np.ndarray], b: list[np.ndarray], wh: tuple[int, int]) -> tuple[bool, bool, float]:
    """The (x, y) flips that map needle points ``a`` (each (2, 2): centre, tip) onto
    ``b`` best, and the largest point distance left (pixels)."""
    best = (False, False, float("inf"))
    for fx in (False, True):
        for fy in (False, True):
            moved = [np.stack([_flipped(p, fx, fy, wh) for p in n]) for n in a]
            err = max(min(float(np.abs(m - o).max()) for o in b) for m in moved) if a and b else float("inf")
            if err < best[2]:
                best = (fx, fy, err)
    return best


def load_eye_labels(
    root: Path, path: Path = EYE_LABELS, *, max_flip_error_px: float = 3.0
) -> dict[str, EyeLabel]:
    """Every real photo's by-eye labels, by key: those labelled and their augmented
    copies (through :func:`flip_between` on the sources' needle labels; a copy whose
    needles no flip maps within ``max_flip_error_px`` is left out)."""
    from .real_needles import load_split

    eye = read_eye_labels(path)
    by_group = {copy_group(k): lab for k, lab in eye.items()}
    out = dict(eye)
    root = Path(root)
    for source in sorted(p for p in root.iterdir() if p.is_dir()):
        for split in ("train", "valid"):
            if not (source / split).is_dir():
                continue
            samples = {
                f"{source.name}/{split}/images/{s.image_path.name}": s for s in load_split(source, split)
            }
            for key, smp in samples.items():
                lab = by_group.get(copy_group(key))
                if key in out or lab is None or lab.key not in samples:
                    continue
                fx, fy, err = flip_between(_needles(samples[lab.key]), _needles(smp), smp.image_wh)
                if err <= max_flip_error_px:
                    out[key] = lab.flipped(key, fx, fy, smp.image_wh)
    return out


def _needles(sample) -> list[np.ndarray]:
    return [lbl.keypoints[3:5] for lbl in sample.labels]


def eye_key(image_path: Path) -> str:
    """The key of a real-needles photo: its last four path parts but the file's folder
    (``<source>/<split>/images/<file>``)."""
    p = Path(image_path)
    return "/".join(p.parts[-4:])
