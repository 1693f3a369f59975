"""Batch reading into the workspace: stored rows, resume without duplicates, bad images."""

from pathlib import Path

from conftest import run_gauge, run_python

from datasets.patrol import model_id, read_workspace
from datasets.store import Workspace
from labeler.demo import open_demo_workspace
from pipeline.detector import PoseModel

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "fixtures" / "detector" / "tiny-pose.onnx"


def test_reads_every_image_once_and_resumes(tmp_path):
    root = open_demo_workspace(tmp_path)
    model = PoseModel(TINY, threads=1)
    with Workspace(root) as ws:
        first = read_workspace(ws, model, model_path=TINY)
        assert first["images"] == 6 and first["readings"] >= 6
        again = read_workspace(ws, model, model_path=TINY)
        assert again["images"] == 0 and again["skipped"] == 6
        rows = ws.conn.execute("SELECT image_id, model_id, status, flags_json FROM readings").fetchall()
        assert {r["model_id"] for r in rows} == {model_id(TINY)}
        # The tiny test model reads nothing it can confirm: every row is flagged unavailable.
        assert all(r["status"] == "ok" or "unavailable" in r["flags_json"] for r in rows)
        assert first["flagged"] >= first["unavailable"]
        assert {r["image_id"] for r in rows} == {im.id for im in ws.images()}


def test_the_needle_strip_is_part_of_what_read_an_image(tmp_path):
    from datasets.patrol import reader_id
    from pipeline.config import DEFAULT_CROP_MODEL
    from pipeline.detector import CropKeypointModel

    root = open_demo_workspace(tmp_path)
    model = PoseModel(TINY, threads=1)
    without = CropKeypointModel(DEFAULT_CROP_MODEL, needle_strip=None, threads=1)
    with_strip = CropKeypointModel(DEFAULT_CROP_MODEL, threads=1)
    assert reader_id(TINY, without) != reader_id(TINY, with_strip)
    assert reader_id(TINY, with_strip).startswith(reader_id(TINY, without) + "+needle-")
    with Workspace(root) as ws:
        assert read_workspace(ws, model, model_path=TINY, crop_model=without)["images"] == 6
        assert read_workspace(ws, model, model_path=TINY, crop_model=with_strip)["images"] == 6  # read again
        ids = {r["model_id"] for r in ws.conn.execute("SELECT model_id FROM readings").fetchall()}
        assert ids == {reader_id(TINY, without), reader_id(TINY, with_strip)}


def test_an_interrupted_run_resumes_without_duplicates(tmp_path):
    root = open_demo_workspace(tmp_path)
    code = (
        "import os\n"
        "from pathlib import Path\n"
        "from datasets.patrol import read_workspace\n"
        "from datasets.store import Workspace\n"
        "from pipeline.detector import PoseModel\n"
        f"tiny = Path({str(TINY)!r})\n"
        f"ws = Workspace({str(root)!r})\n"
        "def stop(n, total):\n"
        "    if n == 3:\n"
        "        os._exit(7)  # killed after the third image\n"
        "read_workspace(ws, PoseModel(tiny, threads=1), model_path=tiny, progress=stop)\n"
    )
    proc = run_python(code)
    assert proc.returncode == 7, proc.stderr
    with Workspace(root) as ws:
        done = {r[0] for r in ws.conn.execute("SELECT DISTINCT image_id FROM readings")}
        assert len(done) == 3
        rest = read_workspace(ws, PoseModel(TINY, threads=1), model_path=TINY)
        assert rest["images"] == 3 and rest["skipped"] == 3
        per_image = ws.conn.execute(
            "SELECT image_id, COUNT(DISTINCT created_at) FROM readings GROUP BY image_id"
        )
        assert all(n == 1 for _, n in per_image.fetchall())


def test_a_bad_image_is_stored_as_bad_image_and_the_rest_read(tmp_path):
    root = open_demo_workspace(tmp_path)
    with Workspace(root) as ws:
        victim = ws.images()[0]
        ws.image_path(victim).write_bytes(b"\xff\xd8 broken")
        counts = read_workspace(ws, PoseModel(TINY, threads=1), model_path=TINY)
        assert counts["images"] == 6
        (row,) = ws.conn.execute("SELECT reason FROM readings WHERE image_id = ?", (victim.id,)).fetchall()
        assert row["reason"] == "bad_image"


def test_gauge_read_store_command(tmp_path):
    root = open_demo_workspace(tmp_path)
    proc = run_gauge("read", root, "--store", "--model", TINY)
    assert proc.returncode == 0, proc.stderr
    assert "images 6" in proc.stdout and "reading: 6/6" in proc.stderr


def test_readings_without_an_inspection_point_are_not_compared_for_jumps(tmp_path):
    """Issue 18: the demo's six photos of one gauge type read 0.5-14 bar; with no
    inspection point (no marker) they may be six different gauges, so none is a jump."""
    from pipeline.config import DEFAULT_MODEL

    root = open_demo_workspace(tmp_path)
    with Workspace(root) as ws:
        assert not ws.inspection_points()
        read_workspace(ws, PoseModel(DEFAULT_MODEL, threads=1), model_path=DEFAULT_MODEL)
        rows = ws.conn.execute("SELECT status, normalized, flags_json FROM readings").fetchall()
        values = [r["normalized"] for r in rows if r["status"] == "ok"]
        assert len(values) >= 2 and max(values) - min(values) > 0.2  # they would have been jumps
        assert not any("jump" in r["flags_json"] for r in rows)


def test_two_runs_at_once_split_the_work(tmp_path):
    """Issue 21.4: two `gauge read WS --store` at once read every photo once between them."""
    import subprocess
    import sys

    root = open_demo_workspace(tmp_path)
    cmd = [sys.executable, "-m", "labeler.cli", "read", str(root), "--store", "--model", str(TINY)]
    procs = [
        subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE) for _ in range(2)
    ]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err.decode()
    with Workspace(root) as ws:
        per_image = ws.conn.execute(
            "SELECT image_id, COUNT(DISTINCT created_at) AS runs FROM readings GROUP BY image_id"
        ).fetchall()
        assert len(per_image) == 6 and all(r["runs"] == 1 for r in per_image)


def test_a_claim_of_a_killed_run_is_taken_over(tmp_path):
    root = open_demo_workspace(tmp_path)
    with Workspace(root) as ws:
        im = ws.images()[0]
        ws.conn.execute(
            "INSERT INTO reading_claims (image_id, model_id, pid, host, claimed_at) VALUES (?, ?, ?, ?, ?)",
            (
                im.id,
                model_id(TINY),
                2**22 + 12345,
                __import__("socket").gethostname(),
                "2026-01-01T00:00:00+00:00",
            ),
        )
        assert ws.claim_image(im.id, model_id(TINY))  # that pid is not running
        counts = read_workspace(ws, PoseModel(TINY, threads=1), model_path=TINY)
        assert counts["images"] == 6
        assert not ws.claim_image(im.id, model_id(TINY))  # read now


def test_a_stored_path_outside_the_workspace_is_a_bad_image_and_the_batch_goes_on(tmp_path):
    root = open_demo_workspace(tmp_path)
    with Workspace(root) as ws:
        victim = ws.images()[0]
        ws.conn.execute("UPDATE images SET file = '../../etc/passwd' WHERE id = ?", (victim.id,))
        counts = read_workspace(ws, PoseModel(TINY, threads=1), model_path=TINY)
        assert counts["images"] == 6
        (row,) = ws.conn.execute("SELECT reason FROM readings WHERE image_id = ?", (victim.id,)).fetchall()
        assert row["reason"] == "bad_image"
