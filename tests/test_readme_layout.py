"""The README's layout table names every module of the packages it describes, and
only modules that exist."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def layout_rows() -> dict[str, str]:
    text = (ROOT / "README.md").read_text()
    table = text.split("## Layout", 1)[1].split("\n## ", 1)[0]
    return {m.group(1): m.group(2) for m in re.finditer(r"^\| `([a-z_]+)/` \| (.*) \|$", table, re.M)}


def test_the_layout_table_matches_the_tree():
    rows = layout_rows()
    assert {"pipeline", "datasets", "labeler", "benchmarks", "static", "tests"} <= set(rows)
    for pkg in ("pipeline", "labeler"):
        named = set(re.findall(r"`([a-z_]+)`", rows[pkg]))
        modules = {f.stem for f in (ROOT / pkg).glob("*.py") if f.stem != "__init__"}
        assert modules <= named, f"{pkg}: not in the README's layout table: {sorted(modules - named)}"
        extra = {n for n in named - modules if not (ROOT / pkg / n).exists()}
        assert not extra, f"{pkg}: the README names modules that do not exist: {sorted(extra)}"
