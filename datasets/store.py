"""The workspace: a folder with the images and one SQLite database (WAL mode).

This module owns the database schema.  Layout of a workspace folder::

    WORKSPACE/
      workspace.sqlite     the database (plus -wal / -shm while open)
      images/              imported image files, named by content hash

Tables (schema version :data:`SCHEMA_VERSION`, migrations in :data:`datasets.migrations.MIGRATIONS`):
``images``, ``gauge_types`` (the registry), ``gauge_instances`` (five
keypoints with visibility, a box derived from the points or set by hand),
``inspection_points``, ``readings``, ``settings``.

Every write is its own transaction, so a killed process loses at most the
change in flight and never leaves a half-written row.  File names stored in the
database are resolved inside ``images/`` only; anything that would escape it is
refused.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from pipeline.errors import GaugeError, ImageFileError
from pipeline.images import exif_capture_time, iter_image_paths, load_image
from pipeline.layout import derive_box
from pipeline.schema import GaugeSpec

from .migrations import MIGRATIONS, split_sql
from .readings import ReadingsTable, now_iso

DB_NAME = "workspace.sqlite"
IMAGES_DIR = "images"

CLAIM_LEASE_S = 900.0
"""A claim by a process on another machine lapses after this long without a reading."""
SCHEMA_VERSION = len(MIGRATIONS)


class WorkspaceError(GaugeError):
    """A workspace operation that cannot be done (bad path, duplicate name, unknown id)."""


class StaleWriteError(WorkspaceError):
    """A write that names a version of a gauge instance that is no longer the stored one
    (changed or deleted meanwhile, e.g. in another browser tab): nothing was written."""


@dataclass(frozen=True)
class ImageRow:
    id: int
    sha256: str
    file: str
    original_path: str
    width: int
    height: int


@dataclass(frozen=True)
class InstanceRow:
    id: int
    image_id: int
    gauge_type_id: int | None
    keypoints: np.ndarray
    """(5, 3): x, y, visibility."""
    box_xyxy: np.ndarray
    box_manual: bool
    source: str
    """``human``, ``model`` (a pre-label: see ``unverified``), ``review``, ``import``."""
    author: str
    updated_at: str
    version: int = 1
    """Incremented by every write; writes from the app name the version they read."""
    unverified: tuple[int, ...] = ()
    """Keypoint indices of a model proposal nobody has confirmed (empty: all confirmed)."""

    @property
    def verified(self) -> bool:
        return not self.unverified


@dataclass(frozen=True)
class InstanceWrite:
    """One gauge instance to insert (``instance_id`` None) or to update from the
    version ``expected_version`` (see :meth:`Workspace.write_instances`)."""

    keypoints: np.ndarray
    """(5, 3): x, y, visibility."""
    gauge_type_id: int | None = None
    source: str = "human"
    author: str = ""
    unverified: tuple[int, ...] = ()
    instance_id: int | None = None
    expected_version: int | None = None
    box_xyxy: np.ndarray | None = None
    """A box drawn by hand; None derives it from the keypoints."""


@dataclass(frozen=True)
class InspectionPoint:
    id: int
    name: str
    place: str
    gauge_type_id: int | None
    marker_id: int | None


@dataclass(frozen=True)
class ImportReport:
    added: list[Path]
    duplicates: list[Path]
    failed: list[tuple[Path, str]]


class Workspace:
    """An open workspace.  Use as a context manager or call :meth:`close`."""

    def __init__(self, root: str | Path, *, create: bool = True) -> None:
        self.root = Path(root).resolve()
        if not self.root.exists():
            if not create:
                raise WorkspaceError(f"no workspace at {self.root}")
            self.root.mkdir(parents=True)
        (self.root / IMAGES_DIR).mkdir(exist_ok=True)
        self.db_path = self.root / DB_NAME
        self.conn = sqlite3.connect(self.db_path, timeout=30.0, isolation_level=None, check_same_thread=False)
        self.conn.row_factory = sqlite3.Row
        self.conn.execute("PRAGMA journal_mode=WAL")
        self.conn.execute("PRAGMA foreign_keys=ON")
        self.conn.execute("PRAGMA synchronous=NORMAL")
        self.migrate()
        self.readings = ReadingsTable(self)
        """The readings and review decisions (:mod:`datasets.readings`)."""

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> Workspace:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        self.conn.execute("BEGIN IMMEDIATE")
        try:
            yield self.conn
        except BaseException:
            self.conn.execute("ROLLBACK")
            raise
        self.conn.execute("COMMIT")

    # -- schema ---------------------------------------------------------------------------------
    def schema_version(self) -> int:
        return int(self.conn.execute("PRAGMA user_version").fetchone()[0])

    def migrate(self) -> None:
        current = self.schema_version()
        if current > SCHEMA_VERSION:
            raise WorkspaceError(
                f"{self.db_path} has schema version {current}, newer than this program's {SCHEMA_VERSION}"
            )
        for version in range(current, SCHEMA_VERSION):
            with self.transaction() as c:
                for stmt in split_sql(MIGRATIONS[version]):
                    c.execute(stmt)
                c.execute(f"PRAGMA user_version = {version + 1}")

    # -- images ---------------------------------------------------------------------------------
    def image_path(self, row: ImageRow) -> Path:
        """The file of an image row, guaranteed inside the workspace's images folder."""
        return self.safe_image_file(row.file)

    def safe_image_file(self, name: str) -> Path:
        base = (self.root / IMAGES_DIR).resolve()
        p = (base / name).resolve()
        if not p.is_relative_to(base) or p == base:
            raise WorkspaceError(f"image file {name!r} is outside the workspace's images folder")
        return p

    def import_images(self, paths: list[str | Path], *, progress=None) -> ImportReport:
        """Copy images into the workspace.  Duplicates (same content hash) are skipped;
        a file that cannot be read is reported and nothing else is affected."""
        added, dups, failed = [], [], []
        files = iter_image_paths(paths)
        for n, p in enumerate(files, 1):
            if progress is not None:
                progress(n, len(files), p)
            try:
                data = Path(p).read_bytes()
            except OSError as e:
                failed.append((Path(p), f"failed to read: {e}"))
                continue
            digest = hashlib.sha256(data).hexdigest()
            if self.conn.execute("SELECT 1 FROM images WHERE sha256 = ?", (digest,)).fetchone():
                dups.append(Path(p))
                continue
            try:
                img = load_image(p)  # validates, and applies EXIF orientation for the size
            except ImageFileError as e:
                failed.append((Path(p), str(e)))
                continue
            suffix = Path(p).suffix.lower() or ".img"
            name = f"{digest[:20]}{suffix}"
            dest = self.safe_image_file(name)
            tmp = dest.with_suffix(dest.suffix + ".part")
            tmp.write_bytes(data)
            tmp.replace(dest)
            h, w = img.shape[:2]
            with self.transaction() as c:
                c.execute(
                    "INSERT INTO images (sha256, file, original_path, width, height, imported_at, "
                    "captured_at) VALUES (?, ?, ?, ?, ?, ?, ?)",
                    (digest, name, str(Path(p).resolve()), w, h, now_iso(), exif_capture_time(data)),
                )
            added.append(Path(p))
        return ImportReport(added, dups, failed)

    def images(self) -> list[ImageRow]:
        rows = self.conn.execute("SELECT * FROM images ORDER BY id").fetchall()
        return [
            ImageRow(r["id"], r["sha256"], r["file"], r["original_path"], r["width"], r["height"])
            for r in rows
        ]

    def image(self, image_id: int) -> ImageRow:
        r = self.conn.execute("SELECT * FROM images WHERE id = ?", (image_id,)).fetchone()
        if r is None:
            raise WorkspaceError(f"no image with id {image_id}")
        return ImageRow(r["id"], r["sha256"], r["file"], r["original_path"], r["width"], r["height"])

    def image_with_sha256(self, digest: str) -> ImageRow | None:
        """The image whose content has this SHA-256 (hex), or None."""
        r = self.conn.execute("SELECT * FROM images WHERE sha256 = ?", (digest,)).fetchone()
        return (
            None
            if r is None
            else ImageRow(r["id"], r["sha256"], r["file"], r["original_path"], r["width"], r["height"])
        )

    def load(self, image_id: int) -> np.ndarray:
        return load_image(self.image_path(self.image(image_id)))

    # -- batch reading claims -------------------------------------------------------------------
    def claim_image(self, image_id: int, model_id: str) -> bool:
        """Claim an image for reading with ``model_id`` (atomically): False if it already
        has a reading from that model or a live run holds it.  A claim of a process that
        is gone (this host) or older than :data:`CLAIM_LEASE_S` (another host) is taken over."""
        me, host = os.getpid(), socket.gethostname()
        with self.transaction() as c:
            if c.execute(
                "SELECT 1 FROM readings WHERE image_id = ? AND model_id = ? LIMIT 1", (image_id, model_id)
            ).fetchone():
                return False
            r = c.execute(
                "SELECT pid, host, claimed_at FROM reading_claims WHERE image_id = ? AND model_id = ?",
                (image_id, model_id),
            ).fetchone()
            if r is not None and not (r["pid"] == me and r["host"] == host):
                if r["host"] == host:
                    alive = _pid_alive(r["pid"])
                else:
                    age = datetime.now(UTC) - datetime.fromisoformat(r["claimed_at"])
                    alive = age.total_seconds() < CLAIM_LEASE_S
                if alive:
                    return False
            c.execute(
                "INSERT OR REPLACE INTO reading_claims (image_id, model_id, pid, host, claimed_at) "
                "VALUES (?, ?, ?, ?, ?)",
                (image_id, model_id, me, host, now_iso()),
            )
            return True

    def release_claim(self, image_id: int, model_id: str) -> None:
        with self.transaction() as c:
            c.execute("DELETE FROM reading_claims WHERE image_id = ? AND model_id = ?", (image_id, model_id))

    # -- gauge types ----------------------------------------------------------------------------
    def add_gauge_type(self, spec: GaugeSpec) -> int:
        try:
            with self.transaction() as c:
                cur = c.execute(
                    "INSERT INTO gauge_types (name, spec_json, created_at, updated_at) VALUES (?, ?, ?, ?)",
                    (spec.name, spec.model_dump_json(), now_iso(), now_iso()),
                )
                return int(cur.lastrowid)
        except sqlite3.IntegrityError as e:
            raise WorkspaceError(f"name: a gauge type named {spec.name!r} already exists") from e

    def update_gauge_type(self, type_id: int, spec: GaugeSpec) -> None:
        try:
            with self.transaction() as c:
                cur = c.execute(
                    "UPDATE gauge_types SET name = ?, spec_json = ?, updated_at = ? WHERE id = ?",
                    (spec.name, spec.model_dump_json(), now_iso(), type_id),
                )
                if cur.rowcount == 0:
                    raise WorkspaceError(f"no gauge type with id {type_id}")
        except sqlite3.IntegrityError as e:
            raise WorkspaceError(f"name: a gauge type named {spec.name!r} already exists") from e

    def gauge_types(self) -> dict[int, GaugeSpec]:
        rows = self.conn.execute("SELECT id, spec_json FROM gauge_types ORDER BY id").fetchall()
        return {r["id"]: GaugeSpec.model_validate_json(r["spec_json"]) for r in rows}

    # -- gauge instances ------------------------------------------------------------------------
    @staticmethod
    def _insert_instance(
        c: sqlite3.Connection,
        image_id: int,
        kp: np.ndarray,
        box: np.ndarray,
        *,
        manual: bool,
        gauge_type_id: int | None,
        source: str,
        author: str,
        unverified: tuple[int, ...] = (),
    ) -> int:
        cur = c.execute(
            "INSERT INTO gauge_instances (image_id, gauge_type_id, keypoints_json, box_json, box_manual, "
            "source, author, created_at, updated_at, unverified_json) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (image_id, gauge_type_id, *_instance_values(kp, box, manual, source, author, unverified)),
        )
        return int(cur.lastrowid)

    @staticmethod
    def _update_instance(
        c: sqlite3.Connection,
        instance_id: int,
        kp: np.ndarray,
        box: np.ndarray,
        *,
        manual: bool,
        gauge_type_id: int | None,
        source: str,
        author: str,
        unverified: tuple[int, ...],
        expected_version: int | None,
        image_id: int | None = None,
    ) -> bool:
        """Update one row (and increment its version); False if no row matched."""
        kp_json, box_json, manual_i, source, author, _created, updated, unv_json = _instance_values(
            kp, box, manual, source, author, unverified
        )
        sql = (
            "UPDATE gauge_instances SET gauge_type_id = ?, keypoints_json = ?, box_json = ?, box_manual = ?, "
            "source = ?, author = ?, updated_at = ?, unverified_json = ?, version = version + 1 WHERE id = ?"
        )
        args: list = [
            gauge_type_id,
            kp_json,
            box_json,
            manual_i,
            source,
            author,
            updated,
            unv_json,
            instance_id,
        ]
        if expected_version is not None:
            sql += " AND version = ?"
            args.append(expected_version)
        if image_id is not None:
            sql += " AND image_id = ?"
            args.append(image_id)
        return c.execute(sql, args).rowcount > 0

    def save_instance(
        self,
        image_id: int,
        keypoints: np.ndarray,
        *,
        instance_id: int | None = None,
        gauge_type_id: int | None = None,
        box_xyxy: np.ndarray | None = None,
        source: str = "human",
        author: str = "",
        unverified: tuple[int, ...] = (),
    ) -> int:
        """Insert or update one gauge instance; ``keypoints`` (5, 3) x, y, visibility.
        Without ``box_xyxy`` the box is derived from the labelled points.  Every update
        increments the row's version (a tab's stale write is then refused:
        :meth:`write_instances`)."""
        kp = np.asarray(keypoints, dtype=np.float64).reshape(5, 3)
        manual = box_xyxy is not None
        box = np.asarray(box_xyxy, float) if manual else _derived_box(kp, self.image(image_id))
        fields = dict(manual=manual, gauge_type_id=gauge_type_id, source=source, author=author)
        with self.transaction() as c:
            if instance_id is None:
                return self._insert_instance(c, image_id, kp, box, unverified=unverified, **fields)
            if not self._update_instance(
                c, instance_id, kp, box, unverified=unverified, expected_version=None, **fields
            ):
                raise WorkspaceError(f"no gauge instance with id {instance_id}")
            return instance_id

    def write_instances(
        self, image_id: int, writes: list[InstanceWrite], deletes: list[tuple[int, int]]
    ) -> list[tuple[int, int]]:
        """Apply one edit of an image's gauges in one transaction: ``writes`` insert
        (``instance_id`` None) or update a named version of an instance, ``deletes``
        are (instance id, version read).  If any row changed or vanished meanwhile,
        :class:`StaleWriteError` and nothing is written.  Returns (id, new version)
        per write, in order.  Instances not named are never touched."""
        image = self.image(image_id)
        out = []
        with self.transaction() as c:
            for iid, version in deletes:
                cur = c.execute(
                    "DELETE FROM gauge_instances WHERE id = ? AND version = ? AND image_id = ?",
                    (iid, version, image_id),
                )
                if cur.rowcount == 0:
                    raise _stale(iid, version)
            for w in writes:
                kp = np.asarray(w.keypoints, dtype=np.float64).reshape(5, 3)
                fields = dict(
                    manual=w.box_xyxy is not None,
                    gauge_type_id=w.gauge_type_id,
                    source=w.source,
                    author=w.author,
                    unverified=w.unverified,
                )
                box = _derived_box(kp, image) if w.box_xyxy is None else _checked_box(w.box_xyxy, image)
                if w.instance_id is None:
                    out.append((self._insert_instance(c, image_id, kp, box, **fields), 1))
                    continue
                if not self._update_instance(
                    c,
                    w.instance_id,
                    kp,
                    box,
                    expected_version=w.expected_version,
                    image_id=image_id,
                    **fields,
                ):
                    raise _stale(w.instance_id, w.expected_version)
                out.append((w.instance_id, int(w.expected_version) + 1))
        return out

    def add_instances(
        self, rows: list[tuple[int, np.ndarray, np.ndarray | None, int | None]], *, source: str, author: str
    ) -> list[int]:
        """Insert gauges (image id, keypoints (5, 3), box xyxy or None, gauge type id)
        in one transaction: all of them or, on any error, none."""
        out = []
        with self.transaction() as c:
            for image_id, keypoints, box, type_id in rows:
                kp = np.asarray(keypoints, dtype=np.float64).reshape(5, 3)
                manual = box is not None
                b = np.asarray(box, float) if manual else _derived_box(kp, self.image(image_id))
                out.append(
                    self._insert_instance(
                        c, image_id, kp, b, manual=manual, gauge_type_id=type_id, source=source, author=author
                    )
                )
        return out

    def delete_instance(self, instance_id: int) -> None:
        with self.transaction() as c:
            c.execute("DELETE FROM gauge_instances WHERE id = ?", (instance_id,))

    def instances(self, image_id: int | None = None) -> list[InstanceRow]:
        q = (
            "SELECT * FROM gauge_instances"
            + (" WHERE image_id = ?" if image_id is not None else "")
            + " ORDER BY id"
        )
        rows = self.conn.execute(q, () if image_id is None else (image_id,)).fetchall()
        return [
            InstanceRow(
                r["id"],
                r["image_id"],
                r["gauge_type_id"],
                np.array(json.loads(r["keypoints_json"]), float),
                np.array(json.loads(r["box_json"]), float),
                bool(r["box_manual"]),
                r["source"],
                r["author"],
                r["updated_at"],
                int(r["version"]),
                tuple(json.loads(r["unverified_json"])),
            )
            for r in rows
        ]

    # -- settings -------------------------------------------------------------------------------
    # -- inspection points ----------------------------------------------------------------------
    def add_inspection_point(
        self, name: str, *, place: str = "", gauge_type_id: int | None = None, marker_id: int | None = None
    ) -> int:
        if not name.strip():
            raise WorkspaceError("name: an inspection point needs a name")
        if gauge_type_id is not None and gauge_type_id not in self.gauge_types():
            raise WorkspaceError(f"gauge type: no gauge type with id {gauge_type_id}")
        try:
            with self.transaction() as c:
                cur = c.execute(
                    "INSERT INTO inspection_points (name, place, gauge_type_id, marker_id) "
                    "VALUES (?, ?, ?, ?)",
                    (name.strip(), place, gauge_type_id, marker_id),
                )
                return int(cur.lastrowid)
        except sqlite3.IntegrityError as e:
            raise WorkspaceError(
                f"an inspection point named {name!r} or with marker {marker_id} already exists"
            ) from e

    def inspection_points(self) -> list[InspectionPoint]:
        rows = self.conn.execute("SELECT * FROM inspection_points ORDER BY id").fetchall()
        return [
            InspectionPoint(r["id"], r["name"], r["place"], r["gauge_type_id"], r["marker_id"]) for r in rows
        ]

    def set_setting(self, key: str, value: object) -> None:
        with self.transaction() as c:
            c.execute(
                "INSERT OR REPLACE INTO settings (key, value_json) VALUES (?, ?)", (key, json.dumps(value))
            )

    def setting(self, key: str, default: object = None) -> object:
        r = self.conn.execute("SELECT value_json FROM settings WHERE key = ?", (key,)).fetchone()
        return default if r is None else json.loads(r["value_json"])


def _stale(instance_id: int, version: int | None) -> StaleWriteError:
    return StaleWriteError(f"gauge instance {instance_id} changed or was deleted since version {version}")


def _instance_values(kp, box, manual: bool, source: str, author: str, unverified) -> tuple:
    """keypoints, box, box_manual, source, author, created, updated, unverified: as stored."""
    now = now_iso()
    return (
        json.dumps([[float(x), float(y), int(v)] for x, y, v in kp]),
        json.dumps([float(v) for v in box]),
        int(manual),
        source,
        author,
        now,
        now,
        json.dumps(sorted({int(k) for k in unverified})),
    )


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def _checked_box(box_xyxy, image: ImageRow) -> np.ndarray:
    """A hand-drawn box clipped to the image; WorkspaceError if it is empty or not finite."""
    box = np.clip(np.asarray(box_xyxy, float).reshape(4), 0, [image.width, image.height] * 2)
    if not np.all(np.isfinite(box)) or box[2] - box[0] < 1 or box[3] - box[1] < 1:
        raise WorkspaceError(f"a gauge box must be at least 1 px inside the image, got {list(box_xyxy)}")
    return box


def _derived_box(keypoints: np.ndarray, image: ImageRow) -> np.ndarray:
    """The box of a gauge nobody drew one for (:func:`pipeline.layout.derive_box`)."""
    return derive_box(keypoints, (image.width, image.height))
