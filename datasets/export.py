"""Export a workspace's labels as a training set (YOLO-pose or COCO keypoints), and
read such a set back (``gauge import-labels``).

- The split is by source image and stable: an image's split is decided by a hash
  of its content (and the seed), so adding labels never moves an image from test
  to train; an image and all its augmented copies land in one split.
- An export owns its folder: it writes a fresh one, or empties one that an
  earlier export wrote (marked by its manifest, ``gauge-export.json``), so no file
  of an old export lingers in a split.  It refuses ``/``, the workspace or a folder
  inside it (but its ``exports/``), and a non-empty folder that is no export.
  ``file_names.csv`` maps each exported image to its original file name.
- Augmented copies (the shared recipe, :mod:`datasets.augment`) are made for the
  training split only, so validation and test stay real.
- Images are written upright (EXIF orientation applied, as the keypoints are).
- YOLO-pose layout: ``images/{train,val,test}``, ``labels/{train,val,test}``,
  ``data.yaml`` (kpt_shape [5, 3], kpt_names, flip_idx, names, kpt_oks_sigmas).
  COCO: ``annotations/{split}.json`` with the same images and content.
- Classes are the workspace's gauge types (class 0 ``gauge`` for untyped ones).
- A model's proposal that nobody has confirmed (pre-labelling in the app) is not a
  label: it is left out unless ``include_unverified``.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from pipeline.errors import AnnotationFileError, ImageFileError
from pipeline.images import IMAGE_SUFFIXES, load_image
from pipeline.layout import HOUSING_MARGIN, derive_box
from pipeline.schema import KEYPOINT_NAMES

from .augment import augment
from .history import csv_cell
from .store import Workspace
from .training import data_yaml_text
from .yolo_pose import PoseLabel, format_pose_line, read_label_file

SPLITS = ("train", "val", "test")
Progress = Callable[[int, int, str], None]
MANIFEST = "gauge-export.json"
OWNED = ("images", "labels", "annotations", "data.yaml", "file_names.csv", MANIFEST)
"""What an export writes in its folder (and removes before writing again)."""


class ExportFolderError(ValueError):
    """An output folder an export must not write into (the message says why)."""


def prepare_export_folder(ws: Workspace, out: Path) -> Path:
    """``out`` resolved and ready for a fresh export: created, or emptied of an
    earlier export's files.  Raises ExportFolderError for ``/``, the workspace or a
    folder inside it other than under its ``exports/``, a file, or a non-empty
    folder that holds anything an export did not write."""
    import shutil

    out = Path(out).resolve()
    root = ws.root.resolve()
    exports = root / "exports"
    if out == Path(out.anchor):
        raise ExportFolderError(f"{out}: will not export into the file system's root")
    if root.is_relative_to(out):
        raise ExportFolderError(f"{out}: holds the workspace itself; export into {exports}/NAME or elsewhere")
    if out.is_relative_to(root) and (out == exports or not out.is_relative_to(exports)):
        raise ExportFolderError(
            f"{out}: inside the workspace, where import and batch reading would find the copies; "
            f"use {exports}/NAME"
        )
    if out.exists() and not out.is_dir():
        raise ExportFolderError(f"{out}: is a file")
    if out.is_dir():
        entries = list(out.iterdir())
        if entries and not (out / MANIFEST).is_file():
            raise ExportFolderError(
                f"{out}: not empty and not an earlier export (no {MANIFEST}); pick a new folder"
            )
        foreign = sorted(e.name for e in entries if e.name not in OWNED)
        if foreign:
            raise ExportFolderError(
                f"{out}: holds files no export wrote ({', '.join(foreign[:5])}); pick a new folder"
            )
        for e in entries:
            shutil.rmtree(e) if e.is_dir() and not e.is_symlink() else e.unlink()
    out.mkdir(parents=True, exist_ok=True)
    return out


def _classes(ws: Workspace) -> tuple[dict[int | None, int], dict[int, str]]:
    types = ws.gauge_types()
    class_of: dict[int | None, int] = {None: 0}
    names = {0: "gauge"}
    for i, (tid, spec) in enumerate(types.items(), start=1):
        class_of[tid] = i
        names[i] = spec.name
    return class_of, names


def assign_splits(
    image_sha256: dict[int, str], fractions: tuple[float, float, float], seed: int
) -> dict[int, str]:
    """Split source images (image id → content hash) by ``fractions`` of train, val,
    test: each image by a hash of its content and ``seed`` alone, so an image keeps
    its split however many others are added (the fractions hold on average)."""
    if len(fractions) != 3 or any(f < 0 for f in fractions) or abs(sum(fractions) - 1.0) > 1e-6:
        raise ValueError(f"split must be three non-negative fractions summing to 1, got {fractions}")
    out = {}
    for image_id, sha in image_sha256.items():
        u = int(hashlib.sha256(f"{seed}:{sha}".encode()).hexdigest()[:15], 16) / 16**15
        out[image_id] = (
            "train" if u < fractions[0] else ("val" if u < fractions[0] + fractions[1] else "test")
        )
    return out


def export_workspace(
    ws: Workspace,
    out: Path,
    *,
    fmt: str = "yolo-pose",
    augment_n: int = 0,
    split: tuple[float, float, float] = (0.7, 0.15, 0.15),
    seed: int = 0,
    progress: Progress | None = None,
    include_unverified: bool = False,
    box_margin: float = HOUSING_MARGIN,
) -> dict[str, int]:
    """Write the labelled images of ``ws`` to ``out`` (a fresh folder, or an earlier
    export's: :func:`prepare_export_folder`); returns images written per split.
    Unconfirmed model proposals are left out unless ``include_unverified``.  Boxes
    drawn by hand are written as they are; the others are derived again from the
    keypoints with the housing margin ``box_margin`` (:func:`pipeline.layout.derive_box`:
    the tick arc's ellipse where start, mid, end and centre are labelled)."""
    if not 0 <= box_margin <= 2:
        raise ValueError(f"box margin must be within 0-2 (share of the tick arc's extent), got {box_margin}")
    if fmt not in ("yolo-pose", "coco"):
        raise ValueError(f"format must be 'yolo-pose' or 'coco', got {fmt!r}")
    class_of, names = _classes(ws)
    instances = [i for i in ws.instances() if include_unverified or i.verified]
    by_image: dict[int, list] = {}
    for inst in instances:
        by_image.setdefault(inst.image_id, []).append(inst)
    rows = {image_id: ws.image(image_id) for image_id in by_image}
    splits = assign_splits({i: r.sha256 for i, r in rows.items()}, split, seed)
    out = prepare_export_folder(ws, out)
    manifest = {
        "format": fmt,
        "workspace": str(ws.root),
        "seed": seed,
        "split": list(split),
        "augment_n": augment_n,
        "complete": False,
    }
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1))
    names_csv = [("file", "split", "original_file", "sha256")]
    rng = np.random.default_rng(seed)
    counts = dict.fromkeys(SPLITS, 0)
    coco = {s: {"images": [], "annotations": [], "categories": _coco_categories(names)} for s in SPLITS}
    total = sum(1 + (augment_n if splits[i] == "train" else 0) for i in by_image)
    done, t0 = 0, time.perf_counter()
    for image_id in sorted(by_image):
        row = rows[image_id]
        img = ws.load(image_id)
        wh = (row.width, row.height)
        labels = [
            PoseLabel(
                class_of.get(i.gauge_type_id, 0),
                i.box_xyxy if i.box_manual else derive_box(i.keypoints, wh, housing=box_margin),
                i.keypoints[:, :2],
                i.keypoints[:, 2].astype(int),
            )
            for i in by_image[image_id]
        ]
        sp = splits[image_id]
        copies = [(f"{row.sha256[:16]}", img, labels)]
        for k in range(augment_n if sp == "train" else 0):
            a_img, a_labels = augment(img, labels, rng)
            copies.append((f"{row.sha256[:16]}_aug{k:03d}", a_img, a_labels))
        for name, im, lbls in copies:
            _write_copy(out, fmt, sp, name, im, lbls, coco[sp])
            names_csv.append((f"images/{sp}/{name}.jpg", sp, Path(row.original_path).name, row.sha256))
            counts[sp] += 1
            done += 1
            if progress is not None:
                progress(done, total, f"{time.perf_counter() - t0:.0f} s")
    if fmt == "yolo-pose":
        (out / "data.yaml").write_text(data_yaml_text(out, names, splits=SPLITS))
    else:
        (out / "annotations").mkdir(parents=True, exist_ok=True)
        for s in SPLITS:
            (out / "annotations" / f"{s}.json").write_text(json.dumps(coco[s]))
    with (out / "file_names.csv").open("w", newline="") as f:
        csv.writer(f, lineterminator="\n").writerows((*r[:2], csv_cell(r[2]), r[3]) for r in names_csv)
    (out / MANIFEST).write_text(json.dumps({**manifest, "complete": True, "counts": counts}, indent=1))
    return counts


def _write_copy(
    out: Path, fmt: str, split: str, name: str, img: np.ndarray, labels: list[PoseLabel], coco: dict
):
    h, w = img.shape[:2]
    (out / "images" / split).mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out / "images" / split / f"{name}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    if fmt == "yolo-pose":
        (out / "labels" / split).mkdir(parents=True, exist_ok=True)
        text = "\n".join(format_pose_line(lb, (w, h)) for lb in labels)
        (out / "labels" / split / f"{name}.txt").write_text(text + ("\n" if labels else ""))
        return
    image_id = len(coco["images"]) + 1
    coco["images"].append(
        {"id": image_id, "file_name": f"images/{split}/{name}.jpg", "width": w, "height": h}
    )
    for lb in labels:
        x0, y0, x1, y1 = (float(v) for v in np.clip(lb.box_xyxy, 0, [w, h, w, h]))
        kps = []
        for (x, y), v in zip(lb.keypoints, lb.visibility, strict=True):
            kps += [float(x), float(y), int(v)] if v > 0 else [0.0, 0.0, 0]
        coco["annotations"].append(
            {
                "id": len(coco["annotations"]) + 1,
                "image_id": image_id,
                "category_id": int(lb.class_id),
                "bbox": [x0, y0, x1 - x0, y1 - y0],
                "area": (x1 - x0) * (y1 - y0),
                "iscrowd": 0,
                "keypoints": kps,
                "num_keypoints": int(np.sum(lb.visibility > 0)),
            }
        )


def _coco_categories(names: dict[int, str]) -> list[dict]:
    skeleton = [[4, 1], [4, 2], [4, 3], [4, 5]]  # 1-based: centre to start, mid, end, tip
    return [
        {"id": k, "name": v, "keypoints": list(KEYPOINT_NAMES), "skeleton": skeleton}
        for k, v in names.items()
    ]


MAX_GAUGES_PER_IMAGE = 100
"""More gauges than this in one image's labels is a broken file, not a photo."""
MATCH_TOLERANCE_PX = 0.5
"""An imported gauge whose labelled points all lie this close to a stored gauge's
(same visibility) is that gauge: importing a folder twice adds nothing."""


def _yolo_class_names(root: Path) -> dict[int, str]:
    """Class id → name from the set's ``data.yaml`` (empty if it has none)."""
    import yaml

    f = root / "data.yaml"
    if not f.is_file():
        return {}
    try:
        names = (yaml.safe_load(f.read_text()) or {}).get("names") or {}
    except (OSError, yaml.YAMLError, AttributeError) as e:
        raise AnnotationFileError(f"{f}: not a readable data.yaml: {e}") from e
    if isinstance(names, list):
        names = dict(enumerate(names))
    if not isinstance(names, dict):
        raise AnnotationFileError(f"{f}: 'names' must be a list or a mapping, got {type(names).__name__}")
    return {int(k): str(v) for k, v in names.items()}


def _coco_gauges(ann: Path, root: Path) -> list[tuple[Path, list[tuple[np.ndarray, np.ndarray, str | None]]]]:
    """(image path, [(keypoints (5, 3), box xyxy, class name)]) of one COCO file, every
    value checked: finite, visibility 0 / 1 / 2, labelled points inside the image."""

    def bad(what: str) -> AnnotationFileError:
        return AnnotationFileError(f"{ann}: {what}")

    try:
        data = json.loads(ann.read_text())
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as e:
        raise bad(f"not a COCO keypoints file: {e}") from e
    if not isinstance(data, dict) or not isinstance(data.get("images"), list):
        raise bad("not a COCO keypoints file: no 'images' list")
    if not isinstance(data.get("annotations"), list):
        raise bad("not a COCO keypoints file: no 'annotations' list")
    cats = {
        c.get("id"): str(c.get("name"))
        for c in data.get("categories") or []
        if isinstance(c, dict) and c.get("name") is not None
    }
    images = {}
    for im in data["images"]:
        if not isinstance(im, dict) or not isinstance(im.get("file_name"), str):
            raise bad(f"image entry {im!r:.80}: needs a string 'file_name'")
        w, h = im.get("width"), im.get("height")
        if not all(isinstance(v, int | float) and math.isfinite(v) and v > 0 for v in (w, h)):
            raise bad(f"image {im.get('id')!r}: width and height must be positive numbers")
        images[im.get("id")] = im
    per_image: dict = {}
    for a in data["annotations"]:
        if not isinstance(a, dict):
            raise bad(f"annotation {a!r:.80}: not an object")
        where = f"annotation {a.get('id')!r}"
        im = images.get(a.get("image_id"))
        if im is None:
            raise bad(f"{where}: image_id {a.get('image_id')!r} is not in 'images'")
        k, box = a.get("keypoints"), a.get("bbox")
        if not isinstance(k, list) or len(k) != 15 or not all(isinstance(v, int | float) for v in k):
            raise bad(f"{where}: keypoints must be 15 numbers (5 x [x, y, v])")
        if not isinstance(box, list) or len(box) != 4 or not all(isinstance(v, int | float) for v in box):
            raise bad(f"{where}: bbox must be 4 numbers [x, y, w, h]")
        kp, b = np.array(k, float).reshape(5, 3), np.array(box, float)
        if not (np.all(np.isfinite(kp)) and np.all(np.isfinite(b))):
            raise bad(f"{where}: keypoints and bbox must be finite")
        if not np.all(np.isin(kp[:, 2], [0, 1, 2])):
            raise bad(f"{where}: visibility must be 0, 1 or 2, got {kp[:, 2].tolist()}")
        if b[2] <= 0 or b[3] <= 0:
            raise bad(f"{where}: bbox width and height must be positive, got {b.tolist()}")
        lab = kp[:, 2] > 0
        w, h = im["width"], im["height"]
        if np.any((kp[lab, 0] < 0) | (kp[lab, 0] > w) | (kp[lab, 1] < 0) | (kp[lab, 1] > h)):
            raise bad(f"{where}: a labelled keypoint lies outside the {w} x {h} image")
        kp[~lab, :2] = 0.0
        gauges = per_image.setdefault(a["image_id"], [])
        if len(gauges) >= MAX_GAUGES_PER_IMAGE:
            raise bad(f"image {a['image_id']!r}: more than {MAX_GAUGES_PER_IMAGE} gauges")
        gauges.append((kp, np.array([b[0], b[1], b[0] + b[2], b[1] + b[3]]), cats.get(a.get("category_id"))))
    out = []
    for iid, gauges in per_image.items():
        path = _inside(root, images[iid]["file_name"])
        if not path.is_file():
            raise bad(f"image {iid!r}: file {images[iid]['file_name']!r} not found under {root}")
        out.append((path, gauges))
    return out


def _yolo_gauges(root: Path) -> list[tuple[Path, list[tuple[np.ndarray, np.ndarray, str | None]]]]:
    names = _yolo_class_names(root)
    out = []
    for lbl in sorted((root / "labels").rglob("*.txt")):
        rel = lbl.relative_to(root / "labels")
        img_path = next(
            (p for p in ((root / "images" / rel).with_suffix(s) for s in IMAGE_SUFFIXES) if p.is_file()), None
        )
        if img_path is None:
            raise AnnotationFileError(f"{lbl}: no image for this label file under {root / 'images'}")
        try:
            img = load_image(img_path)
        except ImageFileError as e:
            raise AnnotationFileError(f"{lbl}: its image cannot be read: {e}") from e
        h, w = img.shape[:2]
        if lbl.stat().st_size > 200 * MAX_GAUGES_PER_IMAGE:
            raise AnnotationFileError(f"{lbl}: more than {MAX_GAUGES_PER_IMAGE} gauges' worth of lines")
        labels = read_label_file(lbl, (w, h))
        if len(labels) > MAX_GAUGES_PER_IMAGE:
            raise AnnotationFileError(f"{lbl}: {len(labels)} gauges, more than {MAX_GAUGES_PER_IMAGE}")
        out.append(
            (
                img_path,
                [
                    (np.column_stack([lb.keypoints, lb.visibility]), lb.box_xyxy, names.get(lb.class_id))
                    for lb in labels
                ],
            )
        )
    return out


def _same_gauge(a: np.ndarray, b: np.ndarray) -> bool:
    if not np.array_equal(a[:, 2] > 0, b[:, 2] > 0):
        return False
    lab = a[:, 2] > 0
    return bool(np.all(np.abs(a[lab, :2] - b[lab, :2]) <= MATCH_TOLERANCE_PX))


def import_labels(ws: Workspace, root: Path, *, author: str = "import") -> dict:
    """Read a YOLO-pose folder (``labels/`` beside ``images/``, class names from its
    ``data.yaml``) or a COCO export (``annotations/*.json``) into ``ws``.

    Every file is read and checked before anything is written: a malformed one
    raises AnnotationFileError naming the file (and line or annotation) and nothing
    is imported.  Then images are imported (deduplicated by content) and their
    gauges added in one transaction; a gauge already stored for that image (same
    points within :data:`MATCH_TOLERANCE_PX`) is matched, not duplicated, so
    importing twice adds nothing.  Class names become gauge types of that name
    (``gauge`` and unknown names: no type).  Returns counts: ``images`` (new),
    ``instances`` (added), ``matched``, and ``unknown_classes``."""
    root = Path(root)
    if (root / "annotations").is_dir():
        found = [g for ann in sorted((root / "annotations").glob("*.json")) for g in _coco_gauges(ann, root)]
    else:
        found = _yolo_gauges(root)
    types = {spec.name: tid for tid, spec in ws.gauge_types().items()}
    added = {"images": 0, "instances": 0, "matched": 0, "unknown_classes": []}
    unknown: set[str] = set()
    writes: list[tuple[int, np.ndarray, np.ndarray, int | None]] = []
    for path, gauges in found:
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        row = ws.image_with_sha256(digest)
        if row is None:
            report = ws.import_images([path])
            if report.failed:
                raise AnnotationFileError(f"{path}: {report.failed[0][1]}")
            row = ws.image_with_sha256(digest)
            added["images"] += 1
        stored = [i.keypoints for i in ws.instances(row.id)]
        for kp, box, name in gauges:
            if any(_same_gauge(kp, s) for s in stored):
                added["matched"] += 1
                continue
            if name is not None and name not in types and name != "gauge":
                unknown.add(name)
            writes.append((row.id, kp, box, types.get(name) if name is not None else None))
            stored.append(kp)
    ws.add_instances(writes, source="import", author=author)
    added["instances"] = len(writes)
    added["unknown_classes"] = sorted(unknown)
    return added


def _inside(root: Path, name: str) -> Path:
    p = (root / name).resolve()
    if not p.is_relative_to(root.resolve()):
        raise AnnotationFileError(f"image path {name!r} points outside {root}")
    return p
