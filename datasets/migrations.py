"""The workspace database's schema: one migration a schema version, applied in order
by :meth:`datasets.store.Workspace.migrate` (each in one transaction)."""

from __future__ import annotations

MIGRATIONS: tuple[str, ...] = (
    # 1: the first schema.
    """
    CREATE TABLE images (
        id INTEGER PRIMARY KEY,
        sha256 TEXT NOT NULL UNIQUE,
        file TEXT NOT NULL,
        original_path TEXT NOT NULL,
        width INTEGER NOT NULL,
        height INTEGER NOT NULL,
        imported_at TEXT NOT NULL
    );
    CREATE TABLE gauge_types (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL UNIQUE,
        spec_json TEXT NOT NULL,
        created_at TEXT NOT NULL,
        updated_at TEXT NOT NULL
    );
    CREATE TABLE gauge_instances (
        id INTEGER PRIMARY KEY,
        image_id INTEGER NOT NULL REFERENCES images(id) ON DELETE CASCADE,
        gauge_type_id INTEGER REFERENCES gauge_types(id) ON DELETE SET NULL,
        keypoints_json TEXT NOT NULL,
        box_json TEXT NOT NULL,
        box_manual INTEGER NOT NULL DEFAULT 0,
        source TEXT NOT NULL DEFAULT 'human',
        author TEXT NOT NULL DEFAULT '',
        created_at TEXT NOT NULL,
        updated_at TEXT NOT NULL
    );
    CREATE INDEX gauge_instances_image ON gauge_instances(image_id);
    CREATE TABLE inspection_points (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL UNIQUE,
        place TEXT NOT NULL DEFAULT '',
        gauge_type_id INTEGER REFERENCES gauge_types(id) ON DELETE SET NULL,
        marker_id INTEGER UNIQUE
    );
    CREATE TABLE readings (
        id INTEGER PRIMARY KEY,
        image_id INTEGER NOT NULL REFERENCES images(id) ON DELETE CASCADE,
        instance_id INTEGER REFERENCES gauge_instances(id) ON DELETE SET NULL,
        inspection_point_id INTEGER REFERENCES inspection_points(id) ON DELETE SET NULL,
        model_id TEXT NOT NULL DEFAULT '',
        status TEXT NOT NULL,
        reason TEXT,
        value REAL,
        normalized REAL,
        confidence REAL,
        method TEXT,
        reading_json TEXT NOT NULL,
        time_ms REAL,
        created_at TEXT NOT NULL
    );
    CREATE INDEX readings_image ON readings(image_id);
    CREATE TABLE settings (key TEXT PRIMARY KEY, value_json TEXT NOT NULL);
    """,
    # 2: review flags on readings, and review decisions.
    """
    ALTER TABLE readings ADD COLUMN flags_json TEXT NOT NULL DEFAULT '[]';
    CREATE TABLE review_decisions (
        id INTEGER PRIMARY KEY,
        reading_id INTEGER NOT NULL REFERENCES readings(id) ON DELETE CASCADE,
        action TEXT NOT NULL,
        value REAL,
        keypoints_json TEXT,
        author TEXT NOT NULL DEFAULT '',
        created_at TEXT NOT NULL
    );
    """,
    # 3: the gauge type each reading was read with (history per type).
    """
    ALTER TABLE readings ADD COLUMN gauge_type_id INTEGER REFERENCES gauge_types(id) ON DELETE SET NULL;
    CREATE INDEX review_decisions_reading ON review_decisions(reading_id);
    """,
    # 4: when each photo was taken (EXIF), for the reading history.
    """
    ALTER TABLE images ADD COLUMN captured_at TEXT;
    """,
    # 5: a version per gauge instance (a write names the version it read, so a stale
    # tab cannot overwrite or delete another's work), and the keypoints of a model
    # proposal nobody has confirmed yet.
    """
    ALTER TABLE gauge_instances ADD COLUMN version INTEGER NOT NULL DEFAULT 1;
    ALTER TABLE gauge_instances ADD COLUMN unverified_json TEXT NOT NULL DEFAULT '[]';
    """,
    # 6: which batch run is reading an image (two runs at once split the work).
    """
    CREATE TABLE reading_claims (
        image_id INTEGER NOT NULL REFERENCES images(id) ON DELETE CASCADE,
        model_id TEXT NOT NULL,
        pid INTEGER NOT NULL,
        host TEXT NOT NULL,
        claimed_at TEXT NOT NULL,
        PRIMARY KEY (image_id, model_id)
    );
    """,
    # 7: a review decision that moves a reading to another gauge type keeps both types.
    """
    ALTER TABLE review_decisions ADD COLUMN from_gauge_type_id INTEGER;
    ALTER TABLE review_decisions ADD COLUMN to_gauge_type_id INTEGER;
    """,
)


def split_sql(script: str) -> list[str]:
    return [s.strip() for s in script.split(";") if s.strip()]
