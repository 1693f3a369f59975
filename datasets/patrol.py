"""Batch reading into the workspace: every image not yet read by this model gets its
readings stored (one row per gauge, or one ``no_gauge`` / ``bad_image`` row).

Each row carries its review flags (:mod:`datasets.review`).  Resumable: an
interrupted run is started again and skips the images that already have
readings from the same model (the model id is a hash of the ONNX file); each
image's rows are written in one transaction, so an image is either fully read
or not at all.  One bad image never stops the run.

Each gauge is also read through the ArUco marker nearest it when there is one (the
review's third panel and the ``aruco_disagrees`` flag); a marker registered to an
inspection point ties the reading to that point.  The ``jump`` flag compares with
the previous ok reading of the same inspection point only (readings with no point
are not compared: they may be different gauges).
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
from pipeline.report import reading_to_json, result_to_json
from pipeline.schema import GaugeSpec, Reading, Reason, unavailable

from .review import FlagSettings, flag_reading
from .store import Workspace, WorkspaceError, _now


def model_id(path: Path) -> str:
    return "onnx-" + hashlib.sha256(Path(path).read_bytes()).hexdigest()[:12]


def _row(
    image_id: int,
    mid: str,
    js: dict,
    time_ms: float,
    flags: list[str],
    *,
    type_id: int | None = None,
    point_id: int | None = None,
) -> tuple:
    """One readings-table row from a reading's public JSON ``js``."""
    return (
        image_id,
        None,
        point_id,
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
        type_id,
    )


def _insert(ws: Workspace, rows: list[tuple]) -> list[int]:
    ids = []
    with ws.transaction() as c:
        for r in rows:
            cur = c.execute(
                "INSERT INTO readings (image_id, instance_id, inspection_point_id, model_id, status, reason, "
                "value, normalized, confidence, method, reading_json, time_ms, created_at, flags_json, "
                "gauge_type_id) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                r,
            )
            ids.append(int(cur.lastrowid))
    return ids


def store_reading(
    ws: Workspace,
    image_id: int,
    reading: Reading,
    *,
    source: str,
    type_id: int | None = None,
    point_id: int | None = None,
    extra: dict | None = None,
    time_ms: float = 0.0,
) -> int:
    """Store one reading made elsewhere (e.g. from keypoints given by another tool),
    flagged like the batch run's; ``source`` goes where the model id goes."""
    extra = {"image": ws.image(image_id).file, **(extra or {})}
    js = reading_to_json(reading, **extra)
    flags = flag_reading(js, previous_normalized=None, settings=FlagSettings.from_workspace(ws))
    row = _row(image_id, source, js, time_ms, flags, type_id=type_id, point_id=point_id)
    return _insert(ws, [row])[0]


def read_workspace(
    ws: Workspace,
    model: PoseModel,
    *,
    model_path: Path,
    default_spec: GaugeSpec | None = None,
    progress: Callable[[int, int], None] | None = None,
    crop_model=None,
) -> dict[str, int]:
    """Read every image of ``ws`` that has no reading from this model yet (with the
    second-stage ``crop_model`` when given: :func:`pipeline.inference.read_image`)."""
    mid = model_id(model_path)
    if crop_model is not None:  # the pair of models is what read the images
        mid += "+crop-" + model_id(crop_model.path)[5:]
    types = ws.gauge_types()
    specs = list(types.values()) or [default_spec or GaugeSpec()]
    type_of = {id(spec): tid for tid, spec in types.items()}
    points_by_marker = {p.marker_id: p for p in ws.inspection_points() if p.marker_id is not None}
    done = {
        r[0] for r in ws.conn.execute("SELECT DISTINCT image_id FROM readings WHERE model_id = ?", (mid,))
    }
    todo = [im for im in ws.images() if im.id not in done]
    counts = {"images": 0, "readings": 0, "ok": 0, "unavailable": 0, "flagged": 0, "skipped": len(done)}
    settings = FlagSettings.from_workspace(ws)
    # The previous ok reading of each inspection point: a jump is a change of one
    # physical gauge, so readings with no point (no marker) are not compared at all
    # (two gauges of one type on a site differ by design).
    last: dict[int, float] = {}
    for point_id, norm in ws.conn.execute(
        "SELECT inspection_point_id, normalized FROM readings "
        "WHERE status = 'ok' AND inspection_point_id IS NOT NULL ORDER BY id"
    ):
        last[point_id] = norm

    def flags_for(reading: Reading, js: dict, type_id: int | None, point_id: int | None) -> list[str]:
        previous = last.get(point_id) if point_id is not None else None
        out = flag_reading(js, previous_normalized=previous, settings=settings)
        if point_id is not None and reading.ok and reading.normalized is not None:
            last[point_id] = reading.normalized
        return out

    def record_row(im, reading, js, time_ms, *, type_id=None, point_id=None):
        flags = flags_for(reading, js, type_id, point_id)
        return _row(im.id, mid, js, time_ms, flags, type_id=type_id, point_id=point_id)

    def row(im, reading, extra, time_ms):
        return record_row(im, reading, reading_to_json(reading, **extra), time_ms)

    for n, im in enumerate(todo, 1):
        # Another run on the same workspace may be reading it: claim it first.
        if not ws.claim_image(im.id, mid):
            counts["skipped"] += 1
            if progress is not None:
                progress(n, len(todo))
            continue
        t0 = time.perf_counter()
        rows = []
        try:
            image = ws.load(im.id)
        except (ImageFileError, WorkspaceError) as e:  # unreadable, or a stored path outside images/
            rows.append(row(im, unavailable(Reason.BAD_IMAGE, str(e)), {"image": im.file}, 0.0))
        else:
            h, w = image.shape[:2]
            results = read_image(image, model, specs, aruco=True, crop_model=crop_model)
            if not results:
                r = unavailable(Reason.NO_GAUGE, "no gauge found", unit=specs[0].unit)
                found = {"image": im.file, "image_size": [w, h]}
                rows.append(row(im, r, found, (time.perf_counter() - t0) * 1000))
            for i, res in enumerate(results):
                js = result_to_json(res, image=im.file, gauge_index=i, image_wh=(w, h))
                marker = None if res.aruco is None or res.aruco.marker is None else res.aruco.marker.id
                point = points_by_marker.get(marker)
                rows.append(
                    record_row(
                        im,
                        res.reading,
                        js,
                        res.time_ms,
                        type_id=type_of.get(id(res.spec)),
                        point_id=None if point is None else point.id,
                    )
                )
        _insert(ws, rows)
        ws.release_claim(im.id, mid)
        counts["images"] += 1
        counts["readings"] += len(rows)
        counts["ok"] += sum(1 for r in rows if r[4] == "ok")
        counts["unavailable"] += sum(1 for r in rows if r[4] != "ok")
        counts["flagged"] += sum(1 for r in rows if r[13] != "[]")
        if progress is not None:
            progress(n, len(todo))
    return counts
