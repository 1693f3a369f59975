"""The reading's JSON record is one contract: every documented field is in a
``gauge read --json`` line and in a stored reading, and the two records of the
same gauge carry the same fields (pipeline/report.py owns them)."""

from __future__ import annotations

import json
import re

import labeler.cli as cli
from datasets.patrol import read_workspace
from datasets.store import Workspace
from pipeline.config import DEFAULT_CROP_MODEL, DEFAULT_MODEL, SAMPLES_DIR
from pipeline.detector import CropKeypointModel, PoseModel
from pipeline.report import DETECTION_FIELDS, FIELDS

SAMPLE = SAMPLES_DIR / "synthetic-0.jpg"


def documented_fields() -> set[str]:
    """The field names the ``gauge`` command's docstring lists (its literal block)."""
    block = cli.__doc__.split("::", 1)[1].split("\n\n")[1]
    return {
        m.group(1) for m in re.finditer(r"([a-z_]+)(?: \[[^\]]*\]| \{[^}]*\}| \([^)]*\))?[,\s]", block + " ")
    }


def cli_records(capsys, *args: str) -> list[dict]:
    assert cli.main(["read", str(SAMPLE), "--json", *args]) == 0
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


def test_the_documented_list_is_the_record_module_s():
    assert documented_fields() == set(FIELDS) | set(DETECTION_FIELDS) | {"detector_keypoints", "aruco"}


def test_every_documented_field_is_in_a_cli_record_and_a_stored_one(tmp_path, capsys):
    (line, *_) = cli_records(capsys, "--aruco")
    assert documented_fields() <= set(line)
    with Workspace(tmp_path / "ws") as ws:
        ws.import_images([SAMPLE])
        read_workspace(
            ws,
            PoseModel(DEFAULT_MODEL),
            model_path=DEFAULT_MODEL,
            crop_model=CropKeypointModel(DEFAULT_CROP_MODEL),
        )
        stored = [json.loads(r[0]) for r in ws.conn.execute("SELECT reading_json FROM readings ORDER BY id")]
    assert stored and documented_fields() <= set(stored[0])
    assert set(stored[0]) == set(line)
    assert stored[0]["image_size"] == line["image_size"] and stored[0]["box_xyxy"] == line["box_xyxy"]


def test_a_record_without_an_image_still_has_every_common_field(tmp_path, capsys):
    first = (SAMPLES_DIR / "skeletons.jsonl").read_text().splitlines()[0]
    (tmp_path / "k.jsonl").write_text(first + "\n")
    assert cli.main(["read", "--keypoints", str(tmp_path / "k.jsonl"), "--json"]) == 0
    (rec,) = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert set(FIELDS) <= set(rec) and rec["id"] == json.loads(first)["id"] and rec["status"] == "ok"
