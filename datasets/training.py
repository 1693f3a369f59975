"""Training data and the training recipe (the ``train`` extra: torch, ultralytics).

Nothing here is imported to read gauges; ultralytics is imported inside
:func:`train` only.

Recipe (seed paper, adapted to CPU): YOLO11-pose with a P2 head and no P5 head
(``models/yolo11-pose-p2.yaml``, ``--model p2``) or the standard P3–P5 model
(``--model baseline``: the bundled detector, v4, and its onboarding fine-tunes);
AdamW at lr0 1e-3; close_mosaic 10; fliplr 0 (a mirrored dial runs the other
way); explicit kpt_oks_sigmas (wide ones for the loss, see
:data:`TRAIN_KPT_SIGMAS`); fully offline (no downloads, no pretrained weights,
amp off); ONNX export at opset 17 with the keypoint names in the
metadata.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from pipeline.schema import FLIP_IDX, KEYPOINT_NAMES

from .scene import FaceSource, SceneParams, render_scene
from .yolo_pose import PoseLabel, format_pose_line

MODELS_DIR = Path(__file__).resolve().parent / "models"
KPT_OKS_SIGMAS = (0.07, 0.07, 0.07, 0.05, 0.05)
"""Per-keypoint OKS sigmas for *evaluation* (OKS-AP in ``gauge bench model``; COCO uses
0.025–0.107): centre and tip are sharper than the marks."""
TRAIN_KPT_SIGMAS = (0.2, 0.2, 0.2, 0.05, 0.2)
"""The ``kpt_oks_sigmas`` written to data.yaml, which shape Ultralytics' keypoint loss
1 − exp(−d² / (8 σ² area)).  With the evaluation sigmas in the loss, a mark or the tip
predicted near the box centre, d ≈ 0.45 of the box side, gives e ≈ 5: the loss is
saturated and its gradient ≈ 0, so the far points never move — model v1 was trained
that way and learnt the centre (near its anchor) but not the marks or the tip.  At
0.2 (Ultralytics' own default for a non-COCO skeleton), e ≈ 0.6 there.  The centre
sits next to the anchor, so it keeps a tight 0.05: at 0.2 for every point the centre
error doubled (model v2, 25 epochs); 8 more epochs at 0.05 for it brought it back
(v2b; the bundled v4 descends from it: static/models/MODEL_CARD.md)."""
FINETUNE_KPT_SIGMAS = (0.07, 0.07, 0.07, 0.05, 0.07)
"""The loss's sigmas when trained weights are fine-tuned (``train(init_weights=...)``).
From trained weights the marks and the tip are a fifth to a third of the radius off,
where the loose :data:`TRAIN_KPT_SIGMAS` leave the loss almost flat (e ≈ 0.04 at a
quarter of the radius: it stops pulling them closer) and these tight ones do not
saturate it (e ≈ 0.3; it saturates past three quarters of the radius).  Measured on
the onboarding benchmark (3 new types, from v4;
docs/experiments/2026-12-13-onboarding-v4-reruns.md): after 10 epochs
the new types' marks 38 / 30 / 36 → 24 / 23 / 24 % of the radius off (loose sigmas:
32 / 27 / 28), OKS-AP 0.21 → 0.31 (loose 0.26), the old types' OKS-AP 0.26 → 0.27
(loose 0.22); after 30 epochs 22 / 19 / 20 %, OKS-AP 0.36, the old types' 0.31."""
FINETUNE_WARMUP_EPOCHS = 1.0
"""Warmup of a fine-tune, without Ultralytics' bias warmup (its lr of 0.1 for the
biases, meant for weights from scratch, undoes part of what trained weights know)."""
MODEL_YAMLS = {"p2": "yolo11n-pose-p2.yaml", "baseline": "yolo11n-pose.yaml"}


def data_yaml_text(root: Path, names: dict[int, str], *, splits: tuple[str, ...] = ("train", "val")) -> str:
    """Ultralytics data.yaml for a YOLO-pose set under ``root`` (images/{split})."""
    lines = [f"path: {root.resolve()}", *[f"{sp}: images/{sp}" for sp in splits], "names:"]
    lines += [f"  {k}: {json.dumps(v)}" for k, v in names.items()]
    lines += [
        "kpt_shape: [5, 3]",
        f"flip_idx: {list(FLIP_IDX)}",
        f"kpt_names:\n  0: [{', '.join(KEYPOINT_NAMES)}]",
        f"kpt_oks_sigmas: {list(TRAIN_KPT_SIGMAS)}",
    ]
    return "\n".join(lines) + "\n"


def _progress(done: int, total: int, t0: float, what: str) -> None:
    rate = done / max(time.perf_counter() - t0, 1e-9)
    eta = (total - done) / max(rate, 1e-9)
    print(
        f"\r{what}: {done}/{total} ({rate:.1f}/s, {eta:.0f} s left)   ", end="", file=sys.stderr, flush=True
    )
    if done == total:
        print(file=sys.stderr)


def write_synthetic(
    out: Path,
    *,
    n: int,
    seed: int,
    split: str,
    params: SceneParams | None = None,
    start_index: int = 0,
    crops_per_gauge: int = 0,
    progress: Callable[[int, int, float, str], None] | None = _progress,
    faces: FaceSource | None = None,
    prefix: str = "syn",
    augment_prob: float = 0.0,
) -> int:
    """Render ``n`` scenes into ``out/images/split`` and ``out/labels/split`` (YOLO-pose)
    and append their ground truth to ``out/gt_{split}.jsonl``.  Scene i uses seed
    (seed, i), so a dataset can be extended or resumed without changing what exists.
    ``crops_per_gauge`` adds that many gauge-centred crops of each scene (see
    :func:`gauge_crops`), the view the second pass of two-pass inference sees.
    ``faces`` draws the gauges (default: procedural dials; see :mod:`datasets.clone`).
    ``augment_prob``: share of scenes also passed through the shared augmentation
    recipe (perspective, colour, blur, noise, occlusion); their label files follow
    the augmented image, their ground-truth line stays the rendered scene's.
    Returns the number of gauge instances written (scenes only, not crops)."""
    (out / "images" / split).mkdir(parents=True, exist_ok=True)
    (out / "labels" / split).mkdir(parents=True, exist_ok=True)
    p = params or SceneParams()
    count = 0
    t0 = time.perf_counter()
    with (out / f"gt_{split}.jsonl").open("a") as gt:
        for i in range(start_index, start_index + n):
            name = f"{prefix}_{seed}_{i:06d}"
            scene = render_scene(np.random.default_rng([seed, i]), p, faces=faces)
            labels = [
                PoseLabel(class_id=0, box_xyxy=g.box_xyxy, keypoints=g.keypoints, visibility=g.visibility)
                for g in scene.gauges
            ]
            image = scene.image
            aug_rng = np.random.default_rng([seed, i, 2])
            if augment_prob > 0 and aug_rng.random() < augment_prob:
                from .augment import augment

                image, labels = augment(image, labels, aug_rng)
            h, w = image.shape[:2]
            cv2.imwrite(str(out / "images" / split / f"{name}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, 95])
            lines = [format_pose_line(lbl, (w, h)) for lbl in labels]
            (out / "labels" / split / f"{name}.txt").write_text("\n".join(lines) + ("\n" if lines else ""))
            crop_rng = np.random.default_rng([seed, i, 1])
            for k, (crop, labels) in enumerate(gauge_crops(scene, crop_rng, per_gauge=crops_per_gauge)):
                ch, cw = crop.shape[:2]
                cname = f"{name}_crop{k}"
                cv2.imwrite(
                    str(out / "images" / split / f"{cname}.jpg"), crop, [cv2.IMWRITE_JPEG_QUALITY, 95]
                )
                (out / "labels" / split / f"{cname}.txt").write_text(
                    "".join(format_pose_line(lbl, (cw, ch)) + "\n" for lbl in labels)
                )
            gt.write(
                json.dumps(
                    {
                        "image": f"images/{split}/{name}.jpg",
                        "image_wh": [w, h],
                        "gauges": [g.to_json() for g in scene.gauges],
                    }
                )
                + "\n"
            )
            count += len(scene.gauges)
            if progress is not None:
                progress(i - start_index + 1, n, t0, f"synthetic {split}")
    return count


CROP_MARGIN = (0.1, 0.45)
"""Margin around the gauge box of a training crop, as a fraction of its longer side
(two-pass inference crops with 0.25)."""


def gauge_crops(
    scene, rng: np.random.Generator, *, per_gauge: int
) -> list[tuple[np.ndarray, list[PoseLabel]]]:
    """Square crops of ``scene`` centred (with jitter) on each gauge, margin drawn from
    :data:`CROP_MARGIN`, with every gauge whose box overlaps the crop by at least half
    labelled; keypoints outside the crop become not labelled (v = 0)."""
    h, w = scene.image.shape[:2]
    out = []
    for g in scene.gauges:
        x0, y0, x1, y1 = g.box_xyxy
        side = max(x1 - x0, y1 - y0)
        for _ in range(per_gauge):
            half = side * (0.5 + rng.uniform(*CROP_MARGIN))
            cx = (x0 + x1) / 2 + rng.uniform(-0.08, 0.08) * side
            cy = (y0 + y1) / 2 + rng.uniform(-0.08, 0.08) * side
            c0 = np.array([max(0, int(np.floor(cx - half))), max(0, int(np.floor(cy - half)))])
            c1 = np.array([min(w, int(np.ceil(cx + half))), min(h, int(np.ceil(cy + half)))])
            if np.any(c1 - c0 < 16):
                continue
            labels = []
            for other in scene.gauges:
                b = other.box_xyxy
                inter = np.clip(np.minimum(b[2:], c1) - np.maximum(b[:2], c0), 0, None).prod()
                if inter < 0.5 * max(float(np.prod(b[2:] - b[:2])), 1e-9):
                    continue
                kp = other.keypoints - c0
                inside = np.all((kp >= 0) & (kp < c1 - c0), axis=1)
                vis = np.where(inside, other.visibility, 0).astype(int)
                labels.append(
                    PoseLabel(class_id=0, box_xyxy=b - np.tile(c0, 2), keypoints=kp, visibility=vis)
                )
            out.append((scene.image[c0[1] : c1[1], c0[0] : c1[0]].copy(), labels))
    return out


def write_real_needles(
    out: Path,
    *,
    root: Path,
    split_map: dict[str, str],
    take: int | None = None,
    seed: int = 0,
    pivots: bool = True,
) -> int:
    """Copy real photos with their (centre, tip) pose labels; ``split_map`` maps source
    split -> our split.  ``take`` samples that many source images per split.
    ``pivots``: centres moved to where the dial's marks meet, else by the source's
    measured offset or not labelled (:func:`datasets.real_needles.with_marks_pivots`);
    off: the polygons' own."""
    from .real_needles import load_split, with_marks_pivots

    count = 0
    rng = np.random.default_rng(seed)
    for src_split, dst_split in split_map.items():
        samples = load_split(root, src_split)
        if take is not None and take < len(samples):
            samples = [samples[i] for i in sorted(rng.choice(len(samples), take, replace=False))]
        (out / "images" / dst_split).mkdir(parents=True, exist_ok=True)
        (out / "labels" / dst_split).mkdir(parents=True, exist_ok=True)
        for smp in samples:
            name = f"real_{root.name}_{smp.image_path.stem}"
            shutil.copy(smp.image_path, out / "images" / dst_split / f"{name}.jpg")
            img = cv2.imread(str(smp.image_path))
            h, w = img.shape[:2]
            labels = with_marks_pivots(img, smp.labels, root.name)[0] if pivots else smp.labels
            (out / "labels" / dst_split / f"{name}.txt").write_text(
                "\n".join(format_pose_line(lbl, (w, h)) for lbl in labels) + "\n"
            )
            count += len(smp.labels)
    return count


def train(
    data_yaml: Path,
    *,
    model: str = "p2",
    imgsz: int = 320,
    epochs: int = 30,
    batch: int = 16,
    out: Path = Path("runs"),
    name: str = "gauge-pose",
    resume: bool = False,
    device: str | None = None,
    lr0: float = 1e-3,
    init_weights: Path | None = None,
    mosaic: float = 1.0,
    kpt_sigmas: tuple[float, ...] | None = None,
) -> Path:
    """Train offline; returns the path of best.pt.  From scratch, or from
    ``init_weights`` (a .pt of ours, e.g. the bundled model, to train it further or
    fine-tune it on new gauge types): then with the fine-tune's tight loss sigmas
    (:data:`FINETUNE_KPT_SIGMAS`, unless ``kpt_sigmas`` says otherwise; the run's
    own copy of the data yaml carries them) and a short warmup without the bias
    warmup.  ``resume`` continues an interrupted run from its last.pt with the same
    settings."""
    if init_weights is not None and not Path(init_weights).is_file():
        raise SystemExit(f"--weights: no such file: {init_weights}")
    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ.setdefault("YOLO_AUTOINSTALL", "0")
    os.environ.setdefault("YOLO_CONFIG_DIR", str((out / ".ultralytics").resolve()))
    try:
        import torch
        from ultralytics import YOLO
    except ImportError as e:
        raise SystemExit(
            "training needs the train extra: pip install torch==2.14.1 torchvision==0.29.1 && "
            "pip install -e '.[train]'"
        ) from e
    run_dir = (out / name).resolve()
    last = run_dir / "weights" / "last.pt"
    if resume and last.is_file():
        YOLO(str(last), task="pose").train(resume=True)
        return run_dir / "weights" / "best.pt"
    yolo = _initial_model(YOLO, model, out, init_weights)
    dev = device or ("0" if torch.cuda.is_available() else "cpu")
    extra: dict = {}
    if init_weights is not None:
        extra = {"warmup_epochs": FINETUNE_WARMUP_EPOCHS, "warmup_bias_lr": 0.0}
        kpt_sigmas = kpt_sigmas or FINETUNE_KPT_SIGMAS
    if kpt_sigmas is not None:
        data_yaml = with_kpt_sigmas(data_yaml, kpt_sigmas, run_dir / "data.yaml")
    yolo.train(
        data=str(data_yaml),
        imgsz=imgsz,
        epochs=epochs,
        batch=batch,
        device=dev,
        workers=0 if dev == "cpu" else 4,
        pretrained=init_weights is not None,
        amp=False,
        optimizer="AdamW",
        lr0=lr0,
        close_mosaic=min(10, max(epochs // 3, 1)),
        fliplr=0.0,
        mosaic=mosaic,
        project=str(out.resolve()),
        name=name,
        exist_ok=True,
        plots=True,
        patience=0,
        seed=0,
        deterministic=False,
        **extra,
    )
    return run_dir / "weights" / "best.pt"


def _initial_model(YOLO, model: str, out: Path, init_weights: Path | None):
    """The Ultralytics model a run starts from: ``init_weights`` where given, else the
    architecture ``model`` names (``p2`` or ``baseline``), untrained."""
    if init_weights is not None:
        return YOLO(str(init_weights), task="pose")
    if model == "p2":
        # The scale letter comes from the file name: copy to yolo11n-pose-p2.yaml.
        out.mkdir(parents=True, exist_ok=True)
        run_cfg = out / MODEL_YAMLS["p2"]
        shutil.copy(MODELS_DIR / "yolo11-pose-p2.yaml", run_cfg)
        return YOLO(str(run_cfg), task="pose")
    if model == "baseline":
        return YOLO(MODEL_YAMLS["baseline"], task="pose")
    raise ValueError(f"model must be one of {sorted(MODEL_YAMLS)}, got {model!r}")


def with_kpt_sigmas(data_yaml: Path, sigmas: tuple[float, ...], dest: Path) -> Path:
    """A copy of ``data_yaml`` at ``dest`` whose ``kpt_oks_sigmas`` (the keypoint
    loss's, in Ultralytics) are ``sigmas``; its dataset ``path`` made absolute, so
    the copy names the same images wherever it lies."""
    import yaml

    data = yaml.safe_load(Path(data_yaml).read_text())
    if not isinstance(data, dict) or "kpt_shape" not in data:
        raise SystemExit(f"{data_yaml}: not a YOLO-pose data yaml (no kpt_shape)")
    n_kpt = int(data["kpt_shape"][0])
    if len(sigmas) != n_kpt or min(sigmas) <= 0:
        raise ValueError(f"kpt_sigmas must be {n_kpt} positive values, got {list(sigmas)}")
    root = Path(data.get("path") or Path(data_yaml).parent)
    if not root.is_absolute() and (Path(data_yaml).parent / root).is_dir():
        root = Path(data_yaml).parent / root
    data["path"] = str(root.resolve()) if root.exists() else str(root)
    data["kpt_oks_sigmas"] = [float(v) for v in sigmas]
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(yaml.safe_dump(data, sort_keys=False))
    return dest


def export_onnx(weights: Path, dest: Path, *, imgsz: int, status: str = "") -> Path:
    """Export ``weights`` to ONNX (opset 17, raw output layout) at ``dest``; ``status``
    (e.g. ``preview``) goes into the metadata (see :func:`set_model_status`)."""
    from ultralytics import YOLO

    path = YOLO(str(weights), task="pose").export(format="onnx", imgsz=imgsz, opset=17, simplify=True)
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(path, dest)
    if status:
        set_model_status(dest, status)
    return dest


def set_model_status(onnx_path: Path, status: str) -> None:
    """Write ``gauge_reader_status`` into an ONNX file's metadata (needs the ``onnx``
    package of the train extra).  ``preview``: every reading of the model is flagged
    ``preview_model`` for review."""
    import onnx

    from pipeline.detector import STATUS_KEY

    m = onnx.load(str(onnx_path))
    props = {p.key: p.value for p in m.metadata_props}
    props[STATUS_KEY] = status
    del m.metadata_props[:]
    for k, v in props.items():
        m.metadata_props.add(key=k, value=v)
    onnx.save(m, str(onnx_path))
