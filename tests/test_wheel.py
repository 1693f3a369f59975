"""A wheel, not only an editable install, carries the models, the demo and the
samples (``pipeline/static``, found through importlib.resources): built from this
tree, installed into a folder of its own and run from elsewhere, it reads a
sample photo and serves the demo workspace.  Built without build isolation (no
network), with the setuptools the test extra installs (>= 77: the licence string)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from conftest import serves_the_demo

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    # Built from a copy of the tree git would track: an in-tree build would leave build/ behind,
    # and a stale build/ would carry removed modules into later wheels.
    files = ["git", "ls-files", "--cached", "--others", "--exclude-standard"]
    tracked = subprocess.run(files, cwd=ROOT, capture_output=True, text=True, check=True)
    src = tmp / "src"
    for name in tracked.stdout.splitlines():
        s, d = ROOT / name, src / name
        d.parent.mkdir(parents=True, exist_ok=True)
        if s.is_symlink():
            d.symlink_to(os.readlink(s))
        elif s.is_file():
            shutil.copy2(s, d)
    build = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "-q",
            "--no-deps",
            "--no-build-isolation",
            "-w",
            str(tmp),
            str(src),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert build.returncode == 0, build.stderr
    (wheel,) = tmp.glob("gauge_reader-*.whl")
    site = tmp / "site"
    inst = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site), str(wheel)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert inst.returncode == 0, inst.stderr
    # The installed copy comes first on the path, run away from the source tree, and
    # the editable install's import hook (which would quietly supply any module the
    # wheel lacks from the source tree) taken out first.
    (tmp / "launch.py").write_text(LAUNCH)
    env = {**os.environ, "PYTHONPATH": str(site), "HOME": str(tmp / "home")}
    return wheel, site, env, tmp


LAUNCH = """
import runpy, sys
sys.meta_path[:] = [f for f in sys.meta_path if not getattr(f, "__module__", "").startswith("__editable__")]
sys.path_hooks[:] = [h for h in sys.path_hooks if "__editable__" not in getattr(h, "__module__", "")]
sys.path_importer_cache.clear()
for name in [m for m in sys.modules if m.split(".")[0] in ("pipeline", "labeler", "datasets", "benchmarks")]:
    del sys.modules[name]
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__") if sys.argv[0].endswith(".py") else runpy.run_module(
    sys.argv[0], run_name="__main__", alter_sys=True
)
"""
"""Runs a module (``-m`` style) or a script with the editable install's finder removed."""


def run(cmd: list[str], env: dict, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=cwd, timeout=120)


def test_the_wheel_holds_the_bundled_assets(installed):
    wheel, *_ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    for asset in (
        "pipeline/static/models/gauge-pose.onnx",
        "pipeline/static/models/gauge-crop.onnx",
        "pipeline/static/models/gauge-needle.onnx",
        "pipeline/static/models/gauge-trust.json",  # without it the reliability gate is off
        "pipeline/static/demo/demo.json",
        "pipeline/static/samples/real-0.jpg",
    ):
        assert asset in names
    assert not any(n.endswith(".pt") for n in names), "training checkpoints stay out of the wheel"


def test_installed_wheel_reads_a_sample_with_its_own_models(installed):
    _, site, env, tmp = installed
    (tmp / "where.py").write_text(
        "import json, pipeline, pipeline.config as c, pipeline.dial, labeler.cli\n"
        "where = [pipeline.__file__, str(c.DEFAULT_MODEL), str(c.SAMPLES_DIR), pipeline.dial.__file__]\n"
        "print(json.dumps(where))\n"
    )
    out = run([sys.executable, "launch.py", "where.py"], env, tmp)
    assert out.returncode == 0, out.stderr
    pkg, model, samples, dial = json.loads(out.stdout)
    assert all(p.startswith(str(site)) for p in (pkg, model, dial))
    sample = str(Path(samples) / "synthetic-0.jpg")
    read = run([sys.executable, "launch.py", "labeler.cli", "read", sample, "--json"], env, tmp)
    assert read.returncode == 0, read.stderr
    rows = [json.loads(line) for line in read.stdout.splitlines()]
    assert rows and all(r["image"].endswith("synthetic-0.jpg") for r in rows)


def test_installed_wheel_serves_the_demo(installed):
    _, _, env, tmp = installed
    cmd = [sys.executable, "launch.py", "labeler.cli", "app", "--port", "0"]
    serves_the_demo(cmd, cwd=tmp, home=tmp / "home", env=env)
