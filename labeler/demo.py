"""The bundled demo workspace: a few photos of one registered gauge type, some labelled.

``static/demo/`` holds the photos and ``demo.json`` (the gauge type and the labels);
:func:`open_demo_workspace` builds a real workspace from them in a writable folder
the first time, so the shipped files are never modified.  :func:`write_demo_assets`
regenerates ``static/demo`` (a developer's tool).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from datasets.store import Workspace
from pipeline.config import DEMO_DIR
from pipeline.schema import GaugeSpec

DEFAULT_HOME = Path.home() / ".local" / "share" / "gauge-reader"


def open_demo_workspace(home: Path | None = None, *, model: Path | None = None) -> Path:
    """Path of a ready demo workspace under ``home`` (built on first use).  With
    ``model`` (an ONNX file) its photos are also read by that model once, so the
    review tab has a queue to show."""
    root = (home or DEFAULT_HOME) / "demo-workspace"
    if (root / "workspace.sqlite").is_file():
        if model is not None:
            _read_once(root, model)
        return root
    manifest = json.loads((DEMO_DIR / "demo.json").read_text())
    with Workspace(root) as ws:
        type_id = ws.add_gauge_type(GaugeSpec.model_validate(manifest["gauge_type"]))
        for item in manifest["images"]:
            report = ws.import_images([DEMO_DIR / item["file"]])
            if not report.added or item.get("keypoints") is None:
                continue
            image_id = ws.images()[-1].id
            ws.save_instance(
                image_id, np.array(item["keypoints"], float), gauge_type_id=type_id, author="demo"
            )
    if model is not None:
        _read_once(root, model)
    return root


def _read_once(root: Path, model: Path) -> None:
    """Read the demo photos with ``model`` unless that model already has (resumable)."""
    from datasets.patrol import read_workspace
    from pipeline.detector import PoseModel

    if not Path(model).is_file():
        return
    with Workspace(root) as ws:
        read_workspace(ws, PoseModel(model), model_path=Path(model))


def write_demo_assets(dest: Path = DEMO_DIR, *, n: int = 6, labelled: int = 3) -> None:
    """Render the demo photos (one gauge type, varied readings and views) and demo.json."""
    import cv2

    from datasets.scene import random_background
    from datasets.synthetic import DialStyle, face_to_image_homography, place_face, render_face
    from pipeline.schema import DialLayout

    dest.mkdir(parents=True, exist_ok=True)
    spec = GaugeSpec(
        id="boiler-16bar",
        name="Boiler pressure",
        unit="bar",
        min_value=0,
        max_value=16,
        layout=DialLayout.symmetric(270),
    )
    style = DialStyle(
        face_bgr=(238, 240, 240),
        needle_bgr=(30, 30, 190),
        bezel="chrome",
        major_ticks=8,
        minor_per_major=5,
        labels=("bar", "GAUGEWORKS"),
        bands=((0.8, 1.0, (30, 30, 210)),),
        tail_frac=0.25,
    )
    rng = np.random.default_rng(2026)
    items = []
    for i in range(n):
        value = float(rng.uniform(1, 15))
        face = render_face(layout=spec.layout, position=value / 16.0, spec=spec, size_px=512, style=style)
        H = face_to_image_homography(
            face,
            image_wh=(960, 720),
            radius_px=float(rng.uniform(150, 230)),
            focal_px=1100.0,
            pitch_deg=float(rng.uniform(-35, 35)),
            yaw_deg=float(rng.uniform(-35, 35)),
            roll_deg=float(rng.uniform(-10, 10)),
            offset_px=(float(rng.uniform(-120, 120)), float(rng.uniform(-60, 60))),
        )
        img, kpts = place_face(face, H, random_background(rng, (960, 720)))
        name = f"boiler-{i}.jpg"
        cv2.imwrite(str(dest / name), img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        kp = [[round(float(x), 2), round(float(y), 2), 2] for x, y in kpts] if i < labelled else None
        items.append({"file": name, "true_value": round(value, 3), "keypoints": kp})
    (dest / "demo.json").write_text(
        json.dumps({"gauge_type": spec.model_dump(mode="json"), "images": items}, indent=1) + "\n"
    )
