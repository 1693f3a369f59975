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
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pipeline.detector import PoseModel
from pipeline.errors import ImageFileError
from pipeline.inference import ReadConfig, read_image
from pipeline.report import reading_to_json, result_to_json
from pipeline.schema import GaugeSpec, Reading, Reason, unavailable

from .readings import NewReading
from .review import FlagSettings, flag_reading
from .store import Workspace, WorkspaceError

BATCH_READ = ReadConfig(aruco=True)
"""Batch reading reads each gauge through its ArUco marker too (review's third panel)."""


def model_id(path: Path) -> str:
    return "onnx-" + hashlib.sha256(Path(path).read_bytes()).hexdigest()[:12]


def reader_id(model_path: Path, crop_model=None) -> str:
    """The id of the models that read an image (the ``readings`` rows' ``model_id``):
    the detector's, with the crop model's and its needle strip's where they are used,
    so that a workspace is read again when any of them changes."""
    mid = model_id(model_path)
    if crop_model is not None:
        mid += "+crop-" + model_id(crop_model.path)[5:]
        if crop_model.needle_strip is not None:
            mid += "+needle-" + model_id(crop_model.needle_strip.path)[5:]
    return mid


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
    new = NewReading(image_id, source, js, time_ms, tuple(flags), gauge_type_id=type_id, point_id=point_id)
    return ws.readings.add([new])[0]


@dataclass
class _Recorder:
    """The rows of one batch reading: each reading's flags, the jump check against
    the previous ok reading of its inspection point (a jump is a change of one
    physical gauge, so readings with no point are not compared at all: two gauges of
    one type on a site differ by design)."""

    model_id: str
    settings: FlagSettings
    last: dict

    def record(self, im, reading: Reading, js: dict, time_ms: float, *, type_id=None, point_id=None):
        previous = self.last.get(point_id) if point_id is not None else None
        flags = flag_reading(js, previous_normalized=previous, settings=self.settings)
        if point_id is not None and reading.ok and reading.normalized is not None:
            self.last[point_id] = reading.normalized
        return NewReading(
            im.id, self.model_id, js, time_ms, tuple(flags), gauge_type_id=type_id, point_id=point_id
        )

    def refusal(self, im, reading: Reading, extra: dict, time_ms: float):
        return self.record(im, reading, reading_to_json(reading, **extra), time_ms)


def _image_rows(
    ws: Workspace, im, model: PoseModel, specs: list, crop_model, rec: _Recorder, lookups
) -> list:
    """The rows of one image: a refusal when it cannot be loaded or holds no gauge,
    else one a gauge found (``lookups``: type id by spec, inspection point by marker)."""
    type_of, points_by_marker = lookups
    t0 = time.perf_counter()
    try:
        image = ws.load(im.id)
    except (ImageFileError, WorkspaceError) as e:  # unreadable, or a stored path outside images/
        return [rec.refusal(im, unavailable(Reason.BAD_IMAGE, str(e)), {"image": im.file}, 0.0)]
    h, w = image.shape[:2]
    results = read_image(image, model, specs, BATCH_READ, crop_model=crop_model)
    if not results:
        r = unavailable(Reason.NO_GAUGE, "no gauge found", unit=specs[0].unit)
        found = {"image": im.file, "image_size": [w, h]}
        return [rec.refusal(im, r, found, (time.perf_counter() - t0) * 1000)]
    rows = []
    for i, res in enumerate(results):
        js = result_to_json(res, image=im.file, gauge_index=i, image_wh=(w, h))
        marker = None if res.aruco is None or res.aruco.marker is None else res.aruco.marker.id
        point = points_by_marker.get(marker)
        point_id = None if point is None else point.id
        rows.append(
            rec.record(im, res.reading, js, res.time_ms, type_id=type_of.get(id(res.spec)), point_id=point_id)
        )
    return rows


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
    mid = reader_id(model_path, crop_model)
    types = ws.gauge_types()
    specs = list(types.values()) or [default_spec or GaugeSpec()]
    lookups = (
        {id(spec): tid for tid, spec in types.items()},
        {p.marker_id: p for p in ws.inspection_points() if p.marker_id is not None},
    )
    done = ws.readings.images_read_by(mid)
    todo = [im for im in ws.images() if im.id not in done]
    counts = {"images": 0, "readings": 0, "ok": 0, "unavailable": 0, "flagged": 0, "skipped": len(done)}
    rec = _Recorder(mid, FlagSettings.from_workspace(ws), ws.readings.last_ok_normalized_by_point())
    for n, im in enumerate(todo, 1):
        # Another run on the same workspace may be reading it: claim it first.
        if not ws.claim_image(im.id, mid):
            counts["skipped"] += 1
        else:
            rows = _image_rows(ws, im, model, specs, crop_model, rec, lookups)
            ws.readings.add(rows)
            ws.release_claim(im.id, mid)
            counts["images"] += 1
            counts["readings"] += len(rows)
            counts["ok"] += sum(1 for r in rows if r.ok)
            counts["unavailable"] += sum(1 for r in rows if not r.ok)
            counts["flagged"] += sum(1 for r in rows if r.flags)
        if progress is not None:
            progress(n, len(todo))
    return counts
