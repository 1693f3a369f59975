import sqlite3
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import run_gauge, run_python
from test_images import _jpeg, with_exif_orientation

from datasets.store import SCHEMA_VERSION, Workspace, WorkspaceError
from pipeline.schema import DialLayout, GaugeSpec

ROOT = Path(__file__).resolve().parents[1]
KP = np.array([[10, 50, 2], [30, 10, 2], [50, 50, 2], [30, 30, 2], [40, 20, 1]], float)


@pytest.fixture
def photos(tmp_path):
    d = tmp_path / "photos"
    d.mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):
        cv2.imwrite(str(d / f"p{i}.png"), rng.integers(0, 255, (40, 60, 3), np.uint8))
    (d / "copy.png").write_bytes((d / "p0.png").read_bytes())
    (d / "broken.jpg").write_bytes(b"\xff\xd8not really")
    half = np.zeros((40, 80, 3), np.uint8)
    (d / "sideways.jpg").write_bytes(with_exif_orientation(_jpeg(half), 6))
    return d


def test_import_skips_duplicates_reports_bad_files_and_applies_exif(tmp_path, photos):
    with Workspace(tmp_path / "ws") as ws:
        rep = ws.import_images([photos])
        assert len(rep.added) == 4 and len(rep.duplicates) == 1
        assert [p.name for p, _ in rep.failed] == ["broken.jpg"]
        sizes = {Path(r.original_path).name: (r.width, r.height) for r in ws.images()}
        assert sizes["sideways.jpg"] == (40, 80)
        again = ws.import_images([photos])
        assert len(again.added) == 0 and len(again.duplicates) == 5
        assert ws.load(ws.images()[0].id).shape == (40, 60, 3)


def test_schema_version_and_wal(tmp_path):
    with Workspace(tmp_path / "ws") as ws:
        assert ws.schema_version() == SCHEMA_VERSION
        assert ws.conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    conn = sqlite3.connect(tmp_path / "ws" / "workspace.sqlite")
    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    conn.close()
    with pytest.raises(WorkspaceError, match="newer than this program"):
        Workspace(tmp_path / "ws")


def test_instances_save_update_delete_and_box(tmp_path, photos):
    with Workspace(tmp_path / "ws") as ws:
        ws.import_images([photos / "p1.png"])
        img = ws.images()[0]
        iid = ws.save_instance(img.id, KP, author="ana")
        row = ws.instances(img.id)[0]
        assert np.array_equal(row.keypoints, KP) and not row.box_manual and row.author == "ana"
        assert row.box_xyxy[0] >= 0 and row.box_xyxy[2] <= img.width
        ws.save_instance(img.id, KP + [1, 0, 0], instance_id=iid, box_xyxy=np.array([1, 2, 30, 40.0]))
        row = ws.instances(img.id)[0]
        assert row.keypoints[0, 0] == 11 and row.box_manual and row.box_xyxy.tolist() == [1, 2, 30, 40]
        ws.delete_instance(iid)
        assert ws.instances(img.id) == []
        with pytest.raises(WorkspaceError, match="no gauge instance"):
            ws.save_instance(img.id, KP, instance_id=999)


def test_gauge_type_registry_refuses_duplicate_names(tmp_path):
    with Workspace(tmp_path / "ws") as ws:
        spec = GaugeSpec(
            name="boiler", unit="bar", min_value=0, max_value=10, layout=DialLayout.symmetric(270)
        )
        tid = ws.add_gauge_type(spec)
        assert ws.gauge_types()[tid] == spec
        with pytest.raises(WorkspaceError, match="name: a gauge type named 'boiler'"):
            ws.add_gauge_type(spec)


def test_paths_never_escape_the_images_folder(tmp_path):
    with Workspace(tmp_path / "ws") as ws:
        for bad in ("../workspace.sqlite", "/etc/passwd", "a/../../x.png", ""):
            with pytest.raises(WorkspaceError, match="outside"):
                ws.safe_image_file(bad)


def test_second_connection_sees_changes_and_a_killed_writer_loses_nothing(tmp_path, photos):
    ws_dir = tmp_path / "ws"
    with Workspace(ws_dir) as ws:
        ws.import_images([photos / "p2.png"])
        image_id = ws.images()[0].id
    code = (
        "import os, numpy as np\n"
        "from datasets.store import Workspace\n"
        f"ws = Workspace({str(ws_dir)!r})\n"
        "for i in range(20):\n"
        f"    ws.save_instance({image_id}, np.full((5, 3), i + 1.0))\n"
        "os._exit(9)  # killed: no close, no checkpoint\n"
    )
    proc = run_python(code)
    assert proc.returncode == 9, proc.stderr
    with Workspace(ws_dir) as a, Workspace(ws_dir) as b:
        assert len(a.instances(image_id)) == 20
        a.save_instance(image_id, KP)
        assert len(b.instances(image_id)) == 21
        assert a.conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def test_gauge_import_command(tmp_path, photos):
    proc = run_gauge("import", tmp_path / "ws", photos)
    assert proc.returncode == 1  # one file could not be read
    assert "broken.jpg" in proc.stdout and "4 added, 1 duplicates skipped, 1 failed" in proc.stdout
