"""Batch reading into the workspace: every image not yet read by this model gets its
readings stored (one row per gauge, or one ``no_gauge`` / ``bad_image`` row).

Each row carries its review flags (:mod:`datasets.review`).  Resumable: an
interrupted run is started again and skips the images that already have
readings from the same model (the model id is a hash of the ONNX file); each
image's rows are written in one transaction, so an image is either fully read
or not at all.  One bad image never stops the run.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from pathlib import Path

from pipeline.detector import PoseModel
from pipeline.errors import ImageFileError
from pipeline.inference import read_image
from pipeline.report import reading_to_json
from pipeline.schema import GaugeSpec, Reading, Reason, unavailable

from .review import FlagSettings, flag_reading
from .store import Workspace, _now


def model_id(path: Path) -> str:
    return "onnx-" + hashlib.sha256(Path(path).read_bytes()).hexdigest()[:12]


def _row(image_id: int, mid: str, reading: Reading, extra: dict, time_ms: float, flags: list[str]) -> tuple:
    js = reading_to_json(reading, **extra)
    return (
        image_id,
        None,
        None,
        mid,
        js["status"],
        js["reason"],
        js["value"],
        js["normalized"],
        js["confidence"],
        js["method"],
        json.dumps(js),
        time_ms,
        _now(),
        json.dumps(flags),
    )


def read_workspace(
    ws: Workspace,
    model: PoseModel,
    *,
    model_path: Path,
    default_spec: GaugeSpec | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, int]:
    """Read every image of ``ws`` that has no reading from this model yet."""
    mid = model_id(model_path)
    specs = list(ws.gauge_types().values()) or [default_spec or GaugeSpec()]
    done = {
        r[0] for r in ws.conn.execute("SELECT DISTINCT image_id FROM readings WHERE model_id = ?", (mid,))
    }
    todo = [im for im in ws.images() if im.id not in done]
    counts = {"images": 0, "readings": 0, "ok": 0, "unavailable": 0, "flagged": 0, "skipped": len(done)}
    settings = FlagSettings.from_workspace(ws)
    last: dict[str | None, float] = {}  # previous ok normalized reading per gauge type

    def flags_for(reading: Reading) -> list[str]:
        js = reading_to_json(reading)
        out = flag_reading(js, previous_normalized=last.get(reading.spec_id), settings=settings)
        if reading.ok and reading.normalized is not None:
            last[reading.spec_id] = reading.normalized
        return out

    for n, im in enumerate(todo, 1):
        t0 = time.perf_counter()
        rows = []
        try:
            image = ws.load(im.id)
        except ImageFileError as e:
            bad = unavailable(Reason.BAD_IMAGE, str(e))
            rows.append(_row(im.id, mid, bad, {"image": im.file}, 0.0, flags_for(bad)))
        else:
            results = read_image(image, model, specs)
            if not results:
                r = unavailable(Reason.NO_GAUGE, "no gauge found", unit=specs[0].unit)
                rows.append(
                    _row(im.id, mid, r, {"image": im.file}, (time.perf_counter() - t0) * 1000, flags_for(r))
                )
            for i, res in enumerate(results):
                extra = {
                    "image": im.file,
                    "gauge_index": i,
                    "box_xyxy": [float(v) for v in res.detection.box_xyxy],
                }
                rows.append(_row(im.id, mid, res.reading, extra, res.time_ms, flags_for(res.reading)))
        with ws.transaction() as c:
            c.executemany(
                "INSERT INTO readings (image_id, instance_id, inspection_point_id, model_id, status, reason, "
                "value, normalized, confidence, method, reading_json, time_ms, created_at, flags_json) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                rows,
            )
        counts["images"] += 1
        counts["readings"] += len(rows)
        counts["ok"] += sum(1 for r in rows if r[4] == "ok")
        counts["unavailable"] += sum(1 for r in rows if r[4] != "ok")
        counts["flagged"] += sum(1 for r in rows if r[13] != "[]")
        if progress is not None:
            progress(n, len(todo))
    return counts
