"""Inference cost of the two architectures (`gauge bench arch`; needs the train extra).

The paper's P2 model (`datasets/models/yolo11-pose-p2.yaml`: a P2 head, no P5) and
the standard YOLO11n-pose (P3-P5), each built from its yaml, exported to ONNX at
each input size and timed with onnxruntime on this machine (the reader's own
session settings).  Inference time does not depend on the weights, so untrained
models measure it; accuracy is another matter (the ablation needs training).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np


def _build(kind: str, work: Path):
    """The architecture with our head (one class, five keypoints, as training makes
    it), from its yaml: ours for P2, Ultralytics' own for the baseline."""
    import re

    import ultralytics
    from ultralytics import YOLO

    from datasets.training import MODEL_YAMLS, MODELS_DIR

    cfg = work / MODEL_YAMLS[kind]  # the scale letter ("n") comes from the file name
    if kind == "p2":
        text = (MODELS_DIR / "yolo11-pose-p2.yaml").read_text()
    else:
        text = (Path(ultralytics.__file__).parent / "cfg" / "models" / "11" / "yolo11-pose.yaml").read_text()
        text = re.sub(r"(?m)^nc: .*$", "nc: 1", text)
        text = re.sub(r"(?m)^kpt_shape: .*$", "kpt_shape: [5, 3]", text)
    cfg.write_text(text)
    return YOLO(str(cfg), task="pose")


def main(*, sizes: tuple[int, ...] = (320, 640), n: int = 30, threads: int = 2) -> int:
    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ.setdefault("YOLO_AUTOINSTALL", "0")
    try:
        import ultralytics  # noqa: F401
    except ImportError:
        raise SystemExit("bench arch needs the train extra (torch, ultralytics)") from None
    from pipeline.detector import PoseModel

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        os.environ.setdefault("YOLO_CONFIG_DIR", str(work / ".ultralytics"))
        for kind in ("baseline", "p2"):
            yolo = _build(kind, work)
            params = sum(p.numel() for p in yolo.model.parameters())
            for size in sizes:
                path = Path(yolo.export(format="onnx", imgsz=size, opset=17, simplify=True))
                dest = work / f"{kind}-{size}.onnx"
                shutil.move(path, dest)
                model = PoseModel(dest, threads=threads)
                blob = np.random.default_rng(0).random((1, 3, size, size), dtype=np.float32)
                for _ in range(3):
                    model.infer(blob)
                times = []
                for _ in range(n):
                    t0 = time.perf_counter()
                    model.infer(blob)
                    times.append(time.perf_counter() - t0)
                rows.append((kind, size, params, dest.stat().st_size, 1000 * float(np.median(times))))
    print("| model | input | parameters | ONNX size | bare inference (median) |")
    print("|---|---|---|---|---|")
    for kind, size, params, nbytes, ms in rows:
        name = "P2 (P2-P4 heads, paper)" if kind == "p2" else "baseline (P3-P5)"
        print(f"| {name} | {size} | {params / 1e6:.2f} M | {nbytes / 1e6:.1f} MB | {ms:.1f} ms |")
    return 0
