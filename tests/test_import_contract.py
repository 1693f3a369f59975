"""The import contract: dependencies point one way, and no import cycles.

Floors, lowest first: ``pipeline`` (the reading engine) ← ``datasets`` (workspace,
datasets, training) ← ``labeler`` (the app) ← ``benchmarks`` ← ``labeler.cli`` and its
``labeler.cli_*`` command modules (the ``gauge`` command, the top floor).  A module
may import its own floor and those below.  Every import counts, also one inside a
function (a lazy import must not hide a cycle); only ``if TYPE_CHECKING:`` blocks (annotations) are left out.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pipeline", "datasets", "labeler", "benchmarks")
TOP = "labeler.cli"


def floor(module: str) -> int:
    if module == TOP or module.startswith(TOP + "_"):
        return 4
    return {"pipeline": 0, "datasets": 1, "labeler": 2, "benchmarks": 3}[module.split(".")[0]]


def project_modules(root: Path = ROOT) -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            if "static" in f.relative_to(root).parts:
                continue
            parts = f.relative_to(root).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = f
    return out


def _type_checking_lines(tree: ast.AST) -> set[int]:
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            t = node.test
            if (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
                isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"
            ):
                for sub in node.body:
                    lines.update(range(sub.lineno, (sub.end_lineno or sub.lineno) + 1))
    return lines


def import_graph(modules: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the project modules it imports (anywhere in the file)."""

    def owner(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for mod, path in modules.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        skip = _type_checking_lines(tree)
        deps: set[str] = set()
        for node in ast.walk(tree):
            if getattr(node, "lineno", None) in skip:
                continue
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".")
                    if path.name != "__init__.py":
                        base = base[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    prefix = ".".join([*base, *([node.module] if node.module else [])])
                else:
                    prefix = node.module or ""
                # ``from pkg import mod`` imports the module; ``from mod import name``, the module.
                targets = [
                    f"{prefix}.{a.name}" if f"{prefix}.{a.name}" in modules else prefix for a in node.names
                ]
            else:
                continue
            for t in targets:
                o = owner(t)
                if o is not None and o != mod:
                    deps.add(o)
        graph[mod] = deps
    return graph


def upward_imports(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    return sorted((m, d) for m, deps in graph.items() for d in deps if floor(d) > floor(m))


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


PIPELINE_FLOORS = {
    "reading": ("pipeline", "pipeline.reader", "pipeline.report", "pipeline.aruco"),
    "detection and dial": ("pipeline.detector", "pipeline.refine", "pipeline.dial"),
    "inference": ("pipeline.inference",),
}
"""Inside the engine: geometry (every other module: schema, geometry, rectify, value,
needle, layout, crop, images, config ...) <- reading <- detection and dial <- inference."""


def pipeline_floor(module: str) -> int:
    for i, prefixes in enumerate(PIPELINE_FLOORS.values(), start=1):
        if any(module == p or module.startswith(p + ".") for p in prefixes if p != "pipeline") or (
            module == "pipeline" and "pipeline" in prefixes
        ):
            return i
    return 0


def test_inside_the_engine_dependencies_point_one_way():
    graph = import_graph(project_modules())
    up = [
        (m, d)
        for m, deps in graph.items()
        if m.startswith("pipeline")
        for d in deps
        if d.startswith("pipeline") and pipeline_floor(d) > pipeline_floor(m)
    ]
    assert pipeline_floor("pipeline.dial.view") == 2 and pipeline_floor("pipeline.geometry") == 0
    assert up == []


def test_dependencies_point_one_way():
    graph = import_graph(project_modules())
    assert "pipeline.reader" in graph and "labeler.cli" in graph
    assert upward_imports(graph) == []


def test_no_import_cycles_even_through_lazy_imports():
    assert cycles(import_graph(project_modules())) == []


def test_the_checker_sees_an_upward_import_and_a_lazy_cycle(tmp_path):
    """The contract's own check, on a tree built to break it."""
    (tmp_path / "pipeline").mkdir()
    (tmp_path / "datasets").mkdir()
    (tmp_path / "labeler").mkdir()
    (tmp_path / "benchmarks").mkdir()
    for pkg in PACKAGES:
        (tmp_path / pkg / "__init__.py").write_text("")
    (tmp_path / "pipeline" / "a.py").write_text("def f():\n    from datasets import b\n")
    (tmp_path / "datasets" / "b.py").write_text("from pipeline import a\n")
    (tmp_path / "labeler" / "c.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from labeler.cli import x\n"
    )
    (tmp_path / "labeler" / "cli.py").write_text("from . import c\n")
    graph = import_graph(project_modules(tmp_path))
    assert upward_imports(graph) == [("pipeline.a", "datasets.b")]
    assert cycles(graph) == [["datasets.b", "pipeline.a"]]


def test_the_store_owns_all_sql():
    """SQL is written in the workspace store only (datasets: store, readings, migrations)."""
    owners = {"datasets.store", "datasets.readings", "datasets.migrations"}
    writers = []
    for mod, path in project_modules().items():
        if mod in owners:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            call = isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
            if call and node.func.attr in ("execute", "executemany", "executescript"):
                writers.append(f"{mod}:{node.lineno}")
    assert writers == []
