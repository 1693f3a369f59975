"""The workspace's readings and review decisions: every SQL statement on the
``readings`` and ``review_decisions`` tables, handing out typed records.

Reached as ``Workspace.readings`` (:class:`ReadingsTable`); batch reading
(:mod:`datasets.patrol`) adds rows, review (:mod:`datasets.review`) reads them
and records decisions.  A reading's ``record`` is its public JSON
(:mod:`pipeline.report`), stored as written.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .store import Workspace


def now_iso() -> str:
    """The time stamps of the workspace: UTC, ISO 8601, milliseconds."""
    return datetime.now(UTC).isoformat(timespec="milliseconds")


@dataclass(frozen=True)
class NewReading:
    """A reading to store: the public JSON ``record`` and what ties it to the workspace."""

    image_id: int
    model_id: str
    record: dict
    time_ms: float
    flags: tuple[str, ...]
    gauge_type_id: int | None = None
    point_id: int | None = None

    @property
    def ok(self) -> bool:
        return self.record["status"] == "ok"


@dataclass(frozen=True)
class StoredReading:
    """One stored reading with its photo's file names and time."""

    id: int
    image_id: int
    instance_id: int | None
    point_id: int | None
    model_id: str
    status: str
    reason: str | None
    value: float | None
    normalized: float | None
    confidence: float | None
    method: str | None
    record: dict
    time_ms: float
    created_at: str
    flags: tuple[str, ...]
    gauge_type_id: int | None
    image_file: str
    original_path: str | None
    image_time: str
    """When the photo was taken (EXIF), else when it was imported."""
    captured: bool
    """Whether ``image_time`` is the photo's own (EXIF) time."""


@dataclass(frozen=True)
class Decision:
    id: int
    action: str
    value: float | None
    keypoints: np.ndarray | None
    """(5, 3) corrected x, y, visibility, for ``correct``."""
    author: str
    created_at: str
    from_gauge_type_id: int | None = None
    """For ``retype``: the type the reading was read with before."""
    to_gauge_type_id: int | None = None
    """For ``retype``: the type it moved to."""


def _decision(row) -> Decision:
    kp = None if row["keypoints_json"] is None else np.array(json.loads(row["keypoints_json"]), np.float64)
    return Decision(
        row["id"],
        row["action"],
        row["value"],
        kp,
        row["author"],
        row["created_at"],
        row["from_gauge_type_id"],
        row["to_gauge_type_id"],
    )


class ReadingsTable:
    """The readings of one open workspace (``Workspace.readings``)."""

    def __init__(self, ws: Workspace) -> None:
        self.ws = ws

    def add(self, readings: list[NewReading]) -> list[int]:
        """Store ``readings`` in one transaction; their ids."""
        ids = []
        with self.ws.transaction() as c:
            for r in readings:
                js = r.record
                cur = c.execute(
                    "INSERT INTO readings (image_id, instance_id, inspection_point_id, model_id, status, "
                    "reason, value, normalized, confidence, method, reading_json, time_ms, created_at, "
                    "flags_json, gauge_type_id) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (
                        r.image_id,
                        None,
                        r.point_id,
                        r.model_id,
                        js["status"],
                        js["reason"],
                        js["value"],
                        js["normalized"],
                        js["confidence"],
                        js["method"],
                        json.dumps(js),
                        r.time_ms,
                        now_iso(),
                        json.dumps(list(r.flags)),
                        r.gauge_type_id,
                    ),
                )
                ids.append(int(cur.lastrowid))
        return ids

    def images_read_by(self, model_id: str) -> set[int]:
        """Ids of the images that have a reading from ``model_id``."""
        rows = self.ws.conn.execute("SELECT DISTINCT image_id FROM readings WHERE model_id = ?", (model_id,))
        return {int(r[0]) for r in rows}

    def last_ok_normalized_by_point(self) -> dict[int, float]:
        """Each inspection point's latest ok reading, as a fraction of its scale."""
        rows = self.ws.conn.execute(
            "SELECT inspection_point_id, normalized FROM readings "
            "WHERE status = 'ok' AND inspection_point_id IS NOT NULL ORDER BY id"
        )
        return {int(point): norm for point, norm in rows}

    def stored(
        self,
        *,
        gauge_type_id: int | None = None,
        point_id: int | None = None,
        reading_id: int | None = None,
    ) -> list[StoredReading]:
        """Stored readings in the order they were stored, filtered."""
        sql = (
            "SELECT r.*, i.file AS image_file, i.original_path AS original_path, "
            "COALESCE(i.captured_at, i.imported_at) AS image_time, "
            "i.captured_at IS NOT NULL AS captured FROM readings r "
            "JOIN images i ON i.id = r.image_id WHERE 1 = 1"
        )
        args: list = []
        for column, value in (
            ("r.gauge_type_id", gauge_type_id),
            ("r.inspection_point_id", point_id),
            ("r.id", reading_id),
        ):
            if value is not None:
                sql += f" AND {column} = ?"
                args.append(value)
        return [
            StoredReading(
                id=r["id"],
                image_id=r["image_id"],
                instance_id=r["instance_id"],
                point_id=r["inspection_point_id"],
                model_id=r["model_id"],
                status=r["status"],
                reason=r["reason"],
                value=r["value"],
                normalized=r["normalized"],
                confidence=r["confidence"],
                method=r["method"],
                record=json.loads(r["reading_json"]),
                time_ms=r["time_ms"],
                created_at=r["created_at"],
                flags=tuple(json.loads(r["flags_json"])),
                gauge_type_id=r["gauge_type_id"],
                image_file=r["image_file"],
                original_path=r["original_path"],
                image_time=r["image_time"],
                captured=bool(r["captured"]),
            )
            for r in self.ws.conn.execute(sql + " ORDER BY r.id", args)
        ]

    def latest_decisions(self, reading_id: int | None = None) -> dict[int, Decision]:
        """Each reading's latest review decision (reading id -> decision)."""
        only = "" if reading_id is None else " WHERE reading_id = ?"
        rows = self.ws.conn.execute(
            f"SELECT * FROM review_decisions{only} ORDER BY id", () if reading_id is None else (reading_id,)
        )
        return {r["reading_id"]: _decision(r) for r in rows}

    def instance_of(self, reading_id: int) -> int | None:
        """The labelled gauge a reading was corrected into, if any."""
        row = self.ws.conn.execute("SELECT instance_id FROM readings WHERE id = ?", (reading_id,)).fetchone()
        return None if row is None else row[0]

    def add_decision(
        self,
        reading_id: int,
        action: str,
        *,
        value: float | None,
        keypoints_json: str | None,
        author: str,
        moved: tuple[int | None, int | None] = (None, None),
        instance_id: int | None = None,
    ) -> Decision:
        """Record one decision in one transaction: with ``instance_id`` the reading is
        tied to that labelled gauge; a ``retype`` (``moved``: from, to) moves the
        reading and its labelled gauge to the new type."""
        with self.ws.transaction() as c:
            cur = c.execute(
                "INSERT INTO review_decisions (reading_id, action, value, keypoints_json, author, "
                "created_at, from_gauge_type_id, to_gauge_type_id) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (reading_id, action, value, keypoints_json, author, now_iso(), *moved),
            )
            if instance_id is not None:
                c.execute("UPDATE readings SET instance_id = ? WHERE id = ?", (instance_id, reading_id))
            if action == "retype":
                c.execute("UPDATE readings SET gauge_type_id = ? WHERE id = ?", (moved[1], reading_id))
                c.execute(
                    "UPDATE gauge_instances SET gauge_type_id = ?, version = version + 1 WHERE id = "
                    "(SELECT instance_id FROM readings WHERE id = ?)",
                    (moved[1], reading_id),
                )
            row = c.execute("SELECT * FROM review_decisions WHERE id = ?", (cur.lastrowid,)).fetchone()
        return _decision(row)
