import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)


def test_pipeline_imports_no_ui_runtime_or_training():
    code = (
        "import sys, pipeline, pipeline.reader, pipeline.aruco, pipeline.layout, labeler.cli\n"
        "heavy = ('viser', 'onnxruntime', 'torch', 'ultralytics', 'albumentations')\n"
        "bad = [m for m in heavy if m in sys.modules]\n"
        "print(bad)"
    )
    proc = _run(code)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


def test_foreign_datasets_package_gives_clear_error(tmp_path):
    fake = tmp_path / "datasets"
    fake.mkdir()
    (fake / "__init__.py").write_text("# someone else's datasets\n")
    code = (
        f"import sys; sys.path.insert(0, {str(tmp_path)!r})\n"
        "from pipeline.compat import require_our_datasets\n"
        "require_our_datasets()\n"
    )
    proc = _run(code)
    assert proc.returncode != 0
    assert "own virtual environment" in proc.stderr


def test_our_datasets_passes_the_guard():
    from pipeline.compat import require_our_datasets

    assert require_our_datasets().GAUGE_READER_DATASETS is True


@pytest.mark.parametrize("module", ["pipeline", "datasets", "labeler", "benchmarks"])
def test_packages_import(module):
    """Each package imports on its own and says what it holds."""
    import importlib

    mod = importlib.import_module(module)
    assert mod.__doc__ and len(mod.__doc__.split()) >= 5
