import sqlite3

import pytest

from datasets.review import FlagSettings, flag_reading
from datasets.store import SCHEMA_VERSION, Workspace

OK = {"status": "ok", "confidence": 0.9, "quality": 0.8, "normalized": 0.5}


@pytest.mark.parametrize(
    "reading, previous, expected",
    [
        (OK, None, []),
        ({"status": "unavailable", "reason": "no_gauge"}, None, ["unavailable"]),
        ({**OK, "confidence": 0.2}, None, ["low_confidence"]),
        ({**OK, "quality": 0.1}, None, ["low_quality"]),
        ({**OK, "aruco": {"normalized_difference": 0.03}}, None, ["aruco_disagrees"]),
        ({**OK, "aruco": {"normalized_difference": 0.01}}, None, []),
        (OK, 0.1, ["jump"]),
        ({**OK, "confidence": 0.1, "quality": 0.1}, 0.9, ["low_confidence", "low_quality", "jump"]),
    ],
)
def test_flag_rules(reading, previous, expected):
    assert flag_reading(reading, previous_normalized=previous, settings=FlagSettings()) == expected


def test_thresholds_come_from_the_workspace_and_migrations_upgrade_old_files(tmp_path):
    with Workspace(tmp_path / "ws") as ws:
        ws.set_setting("flags", {"max_jump": 0.5})
        assert FlagSettings.from_workspace(ws).max_jump == 0.5
    # A version-1 database (before review flags) is upgraded in place.
    conn = sqlite3.connect(tmp_path / "old.sqlite")
    from datasets.store import MIGRATIONS, _split_sql

    for stmt in _split_sql(MIGRATIONS[0]):
        conn.execute(stmt)
    conn.execute("PRAGMA user_version = 1")
    conn.commit()
    conn.close()
    (tmp_path / "old").mkdir()
    (tmp_path / "old.sqlite").rename(tmp_path / "old" / "workspace.sqlite")
    with Workspace(tmp_path / "old") as ws:
        assert ws.schema_version() == SCHEMA_VERSION == 2
        cols = [r[1] for r in ws.conn.execute("PRAGMA table_info(readings)")]
        assert "flags_json" in cols
