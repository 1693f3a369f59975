"""The ``gauge`` command.

``gauge read`` — its JSON output is a public contract: fields may be added,
never renamed or dropped.  One JSON object per line per gauge, the record of
:mod:`pipeline.report` (its ``FIELDS`` and ``DETECTION_FIELDS``)::

    image, id, gauge_index, status, reason, message, value, normalized, position,
    unit, confidence, quality, method, requested_method, keypoints {name: [x, y]},
    rectified_keypoints, homography, needle_angle_deg, needle_source, flags,
    image_size [w, h], box_xyxy, model_keypoints, detector_keypoints (with the
    second stage), class_name, time_ms, spec, spread_fs, aruco (with --aruco)

Exit status: 0 when every input was read (some readings may be unavailable);
1 when at least one input could not be read (reason ``bad_image`` or
``bad_input``); 2 for a usage error (bad option, missing model, bad spec file).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from pipeline.config import (
    ARUCO_DICTIONARY,
    DEFAULT_CROP_MODEL,
    DEFAULT_MODEL,
    DETECTION_CONF,
    MARKER_SIDE_MM,
)
from pipeline.errors import AnnotationFileError, GaugeError, ImageFileError, ModelFileError
from pipeline.layout import HOUSING_MARGIN
from pipeline.reader import DEFAULT_PARAMS, ValidityParams, read_skeleton
from pipeline.report import reading_to_json, result_to_json
from pipeline.schema import (
    KEYPOINT_NAMES,
    DialLayout,
    Direction,
    GaugeSpec,
    Method,
    Reason,
    Skeleton,
    unavailable,
)


class UsageError(GaugeError):
    """A command-line mistake: printed and exit status 2."""


NO_SCALE_FLAG = "no_scale"
"""Flag of readings made with no scale given: the value is the needle's position 0-1."""

NO_SCALE_HINT = (
    "no scale given: values are the needle's position on the sweep (0-1); for a value give "
    "--min and --max (and --unit, --sweep DEG for the dial's layout) or --spec FILE.json"
)


@dataclass(frozen=True)
class SpecChoice:
    """The gauge specs of a ``gauge read``: ``by_image`` (file name → specs) from a
    per-image spec file, ``specs`` for every other image; ``given`` False when
    ``specs`` holds no scale anyone gave (readings from it carry :data:`NO_SCALE_FLAG`)."""

    specs: list[GaugeSpec]
    by_image: dict[str, list[GaugeSpec]]
    given: bool

    def for_image(self, path: Path) -> list[GaugeSpec]:
        return self.by_image.get(path.name, self.specs)

    def scaled(self, path: Path) -> bool:
        return path.name in self.by_image or self.given


def _validated_specs(data: Any, where: str) -> list[GaugeSpec]:
    items = data if isinstance(data, list) else [data]
    if not items:
        raise UsageError(f"{where} holds an empty list: give at least one gauge spec")
    try:
        return [GaugeSpec.model_validate(item) for item in items]
    except ValidationError as e:
        raise UsageError(f"invalid spec in {where}: {e}") from e


def _spec_from_args(args: argparse.Namespace) -> SpecChoice:
    """The specs of the command line: ``--spec FILE`` (a spec, a list matched to the
    model's class names, or ``{"images": {file name: spec or list}, "default": spec}``
    for a spec per image), else one spec from ``--min/--max/--unit/--sweep``."""
    if args.spec and (args.min is not None or args.max is not None or args.sweep is not None):
        raise UsageError("give either --spec FILE or --min/--max/--sweep, not both")
    if args.spec:
        path = Path(args.spec)
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise UsageError(f"cannot read spec file {str(path)!r}: {e}") from e
        except RecursionError as e:
            raise UsageError(f"cannot read spec file {str(path)!r}: JSON nested too deeply") from e
        if isinstance(data, dict) and "images" in data:
            if not isinstance(data["images"], dict) or not data["images"]:
                raise UsageError(f"spec file {str(path)!r}: 'images' must map image file names to specs")
            by_image = {
                str(name): _validated_specs(item, f"{str(path)!r} (image {name!r})")
                for name, item in data["images"].items()
            }
            default = data.get("default")
            if default is None:
                return SpecChoice([GaugeSpec()], by_image, given=False)
            return SpecChoice(_validated_specs(default, f"{str(path)!r} (default)"), by_image, given=True)
        return SpecChoice(_validated_specs(data, f"spec file {str(path)!r}"), {}, given=True)
    if (args.min is None) != (args.max is None):
        raise UsageError("--min and --max go together")
    direction = Direction(args.direction)
    try:
        layout = None if args.sweep is None else DialLayout.symmetric(args.sweep, direction)
        spec = GaugeSpec(
            id=args.name,
            name=args.name or "gauge",
            unit=args.unit or "",
            min_value=0.0 if args.min is None else args.min,
            max_value=1.0 if args.max is None else args.max,
            direction=direction,
            layout=layout,
        )
    except (ValidationError, ValueError) as e:
        raise UsageError(f"invalid scale options: {e}") from e
    return SpecChoice([spec], {}, given=args.min is not None)


def _params(args: argparse.Namespace) -> ValidityParams:
    if args.no_refine:
        return DEFAULT_PARAMS.model_copy(update={"refine_needle": False})
    return DEFAULT_PARAMS


def _emit(obj: dict[str, Any], args: argparse.Namespace) -> None:
    if args.json:
        print(json.dumps(obj, allow_nan=False), flush=True)
        return
    where = obj.get("image") or obj.get("id") or "-"
    idx = "" if obj.get("gauge_index") is None else f" #{obj['gauge_index']}"
    if obj["status"] == "ok":
        unit = f" {obj['unit']}" if obj["unit"] else ""
        conf = "" if obj["confidence"] is None else f", confidence {obj['confidence']:.2f}"
        flags = f", flags {','.join(obj['flags'])}" if obj["flags"] else ""
        print(f"{where}{idx}: {obj['value']:.4g}{unit} ({obj['method']}{conf}{flags})", flush=True)
    else:
        print(f"{where}{idx}: reading unavailable: {obj['reason']}: {obj['message']}", flush=True)
    if obj.get("aruco"):
        a = obj["aruco"]
        if a["status"] == "ok":
            diff = (
                "" if a["normalized_difference"] is None else f", differs by {a['normalized_difference']:.3f}"
            )
            print(f"    aruco marker {a['marker_id']}: {a['value']:.4g}{diff}", flush=True)
        else:
            print(f"    aruco: {a['reason']}", flush=True)


def _read_keypoints_file(args: argparse.Namespace, choice: SpecChoice) -> int:
    path = Path(args.keypoints)
    params = _params(args)
    bad = 0
    try:
        fh = path.open("rb")
    except OSError as e:
        raise UsageError(f"cannot open keypoints file {str(path)!r}: {e}") from e
    with fh:
        for lineno, raw in enumerate(fh, 1):
            if not raw.strip():
                continue
            ident: Any = None
            try:
                try:
                    line = raw.decode("utf-8")
                except UnicodeDecodeError as e:
                    raise ValueError(f"not UTF-8 text ({e.reason} at byte {e.start})") from e
                try:
                    rec = json.loads(line)
                except RecursionError as e:
                    raise ValueError("JSON nested too deeply") from e
                if not isinstance(rec, dict):
                    raise ValueError(f"expected a JSON object, got {type(rec).__name__}")
                ident = rec.get("id")
                skel = Skeleton.from_dict(rec["keypoints"])
                size = rec.get("image_size")
                image_wh = None if size is None else (int(size[0]), int(size[1]))
                spec = GaugeSpec.model_validate(rec["spec"]) if rec.get("spec") else choice.specs[0]
            except (KeyError, ValueError, TypeError, IndexError, ValidationError) as e:
                bad += 1
                msg = f"{path}:{lineno}: {type(e).__name__}: {e}".replace("\n", " ")
                _emit(reading_to_json(unavailable(Reason.BAD_INPUT, msg), id=ident), args)
                continue
            reading = read_skeleton(skel, spec, image_wh=image_wh, method=args.method, params=params)
            _emit(
                reading_to_json(reading, id=ident, image_size=None if image_wh is None else list(image_wh)),
                args,
            )
    return 1 if bad else 0


def _crop_model(args: argparse.Namespace):
    """The second-stage crop model the options ask for (None: the detector's keypoints)."""
    from pipeline.detector import CropKeypointModel

    if args.no_crop_model:
        return None
    path = Path(args.crop_model) if args.crop_model else DEFAULT_CROP_MODEL
    if not args.crop_model and not path.is_file():
        return None
    try:
        return CropKeypointModel(path)
    except ModelFileError as e:
        raise UsageError(str(e)) from e


def _read_images(args: argparse.Namespace, choice: SpecChoice) -> int:
    from pipeline.detector import PoseModel
    from pipeline.images import iter_image_paths, load_image
    from pipeline.inference import read_image

    model_path = Path(args.model) if args.model else DEFAULT_MODEL
    if not args.model and not model_path.is_file():
        raise UsageError(
            "no bundled model is installed yet: pass --model FILE.onnx (a YOLO-pose export with "
            "5 keypoints), or read given skeletons with --keypoints FILE.jsonl"
        )
    try:
        model = PoseModel(model_path)
    except ModelFileError as e:
        raise UsageError(str(e)) from e
    crop_model = _crop_model(args)
    params = _params(args)
    paths = iter_image_paths(args.paths)
    if not paths:
        raise UsageError(f"no images found in {args.paths}")
    bad = unscaled = 0
    for n, path in enumerate(paths, 1):
        if not args.json and len(paths) > 1:
            print(f"[{n}/{len(paths)}] {path}", file=sys.stderr, flush=True)
        try:
            image = load_image(path)
        except ImageFileError as e:
            bad += 1
            _emit(reading_to_json(unavailable(Reason.BAD_IMAGE, str(e)), image=str(path)), args)
            continue
        h, w = image.shape[:2]
        specs = choice.for_image(path)
        results = read_image(
            image,
            model,
            specs,
            method=args.method,
            params=params,
            conf=args.conf,
            two_pass=args.two_pass,
            aruco=args.aruco,
            aruco_dict=args.aruco_dict,
            marker_mm=args.marker_mm,
            refine=not args.no_dial_refine,
            crop_model=crop_model,
        )
        if not results:
            r = unavailable(
                Reason.NO_GAUGE, f"no gauge found above confidence {args.conf}", unit=specs[0].unit
            )
            _emit(reading_to_json(r, image=str(path), image_size=[w, h]), args)
            continue
        for i, res in enumerate(results):
            reading = res.reading
            if not choice.scaled(path):
                unscaled += 1
                reading = reading.model_copy(update={"flags": (*reading.flags, NO_SCALE_FLAG)})
            record = result_to_json(
                res, image=str(path), gauge_index=i, image_wh=(w, h), reading=reading, aruco=False
            )
            _emit(record, args)
    if unscaled and not args.json:
        print(NO_SCALE_HINT, file=sys.stderr, flush=True)
    return 1 if bad else 0


def _cmd_read(args: argparse.Namespace) -> int:
    if args.store:
        return _read_workspace(args)
    choice = _spec_from_args(args)
    if args.keypoints:
        if args.paths:
            raise UsageError("give image PATHs or --keypoints FILE, not both")
        return _read_keypoints_file(args, choice)
    if not args.paths:
        raise UsageError("nothing to read: give image files or folders, or --keypoints FILE.jsonl")
    return _read_images(args, choice)


def _read_workspace(args: argparse.Namespace) -> int:
    from pipeline.compat import require_our_datasets

    require_our_datasets()
    from datasets.patrol import read_workspace
    from datasets.store import Workspace, WorkspaceError
    from pipeline.detector import PoseModel

    if len(args.paths) != 1:
        raise UsageError("--store reads one workspace: gauge read WORKSPACE --store")
    model_path = Path(args.model) if args.model else DEFAULT_MODEL
    try:
        model = PoseModel(model_path)
    except ModelFileError as e:
        raise UsageError(str(e)) from e
    crop_model = _crop_model(args)

    def progress(n: int, total: int) -> None:
        print(f"\rreading: {n}/{total} images", end="", file=sys.stderr, flush=True)

    try:
        with Workspace(args.paths[0], create=False) as ws:
            counts = read_workspace(
                ws, model, model_path=model_path, progress=progress, crop_model=crop_model
            )
    except WorkspaceError as e:
        raise UsageError(str(e)) from e
    print(file=sys.stderr)
    print(", ".join(f"{k} {v}" for k, v in counts.items()))
    return 0


def _bench_model_files(args: argparse.Namespace) -> tuple[Path, Path]:
    """The detector (``--model``, first) and crop model (``--crop-model``) a bench reads,
    the bundled ones by default; UsageError for a file that is not there."""
    detector = Path(args.model[0]) if args.model else DEFAULT_MODEL
    crop = Path(args.crop_model) if args.crop_model else DEFAULT_CROP_MODEL
    for f in (detector, crop):
        if not f.is_file():
            raise UsageError(f"model file not found: {f}")
    return detector, crop


def _cmd_train_crop(args: argparse.Namespace) -> int:
    from pipeline.compat import require_our_datasets

    require_our_datasets()
    try:
        from datasets.crop_model import export_onnx, run
    except ImportError as e:
        raise UsageError(f"training needs the train extra (torch): {e}") from e
    run_dir = Path(args.run)
    ckpt = run(
        run_dir,
        minutes=args.minutes,
        scenes=args.scenes,
        seed=args.seed,
        real=Path(args.real) if args.real else None,
        workers=args.workers,
        real_fraction=args.real_fraction,
        detector=Path(args.detector) if args.detector else None,
        log=lambda m: print(m, file=sys.stderr, flush=True),
    )
    print(f"checkpoint: {ckpt}")
    if args.export:
        print(f"exported: {export_onnx(ckpt, Path(args.export), status=args.status)}")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "geometry":
        from benchmarks.geometry import main as bench_geometry

        return bench_geometry(out_dir=Path(args.out), n=args.n, seed=args.seed)
    if args.what == "augment":
        from benchmarks.augment import main as bench_augment

        return bench_augment(n=args.n if args.n != 200 else 60, seed=args.seed)
    if args.what == "model":
        from benchmarks.model import main as bench_model

        models = [Path(m) for m in (args.model or [str(DEFAULT_MODEL)])]
        for m in models:
            if not m.is_file():
                raise UsageError(f"model file not found: {m}")
        real = Path(args.real) if args.real else None
        names = {
            "one": (False, False),
            "refine": (False, True),
            "two": (True, False),
            "two+refine": (True, True),
        }
        try:
            modes = tuple(names[m] for m in args.modes.split(","))
        except KeyError as e:
            raise UsageError(f"--modes: unknown mode {e}; choose from {', '.join(names)}") from None
        crop_path = None if args.no_crop_model else Path(args.crop_model or DEFAULT_CROP_MODEL)
        if crop_path is not None and not crop_path.is_file():
            raise UsageError(f"crop model file not found: {crop_path}")
        return bench_model(
            crop_path=crop_path,
            refine_seed=args.refine_seed,
            models=models,
            out_dir=Path(args.out),
            n=args.n,
            seed=args.seed + 10_000,
            real_root=real,
            modes=modes,
            at_rest=args.at_rest,
        )
    if args.what == "crop":
        from benchmarks.crop import main as bench_crop

        detector, crop = _bench_model_files(args)
        return bench_crop(
            detector_path=detector,
            crop_path=crop,
            real=Path(args.real) if args.real else None,
            n=args.n if args.n != 200 else 60,
            seed=args.seed + 20_000,
        )
    if args.what == "click":
        from benchmarks.click import main as bench_click

        return bench_click(images=args.n if args.n != 200 else 3)
    if args.what == "boxes":
        from benchmarks.boxes import main as bench_boxes

        return bench_boxes(n=args.n if args.n != 200 else 80)
    if args.what == "speed":
        from benchmarks.speed import main as bench_speed

        detector, crop = _bench_model_files(args)
        return bench_speed(detector_path=detector, crop_path=crop, count=args.n if args.n != 200 else 8)
    if args.what == "arch":
        from benchmarks.arch import main as bench_arch

        return bench_arch(n=args.n if args.n != 200 else 30)
    if args.what == "clone":
        from benchmarks.clone import main as bench_clone

        model = Path(args.model[0]) if args.model else DEFAULT_MODEL
        weights = Path(args.weights) if args.weights else DEFAULT_MODEL.with_suffix(".pt")
        for f in (model, weights):
            if not f.is_file():
                raise UsageError(f"file not found: {f}")
        return bench_clone(
            weights=weights,
            model=model,
            out_dir=Path(args.out) / "clone",
            types=args.types,
            n=args.n if args.n != 200 else 300,
            synthetic=args.synthetic,
            test=args.test,
            epochs=args.epochs,
        )
    raise UsageError(f"unknown benchmark {args.what!r}")


def _cmd_synth(args: argparse.Namespace) -> int:
    from pipeline.compat import require_our_datasets

    require_our_datasets()
    from datasets.scene import SceneParams
    from datasets.training import data_yaml_text, write_real_needles, write_synthetic

    out = Path(args.out)
    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError as e:
        raise UsageError(f"--size must be WIDTHxHEIGHT, got {args.size!r}") from e
    if not 0.0 <= args.rest_prob <= 1.0:
        raise UsageError(f"--rest-prob must be within 0..1, got {args.rest_prob}")
    params = SceneParams(
        image_wh=(w, h), family=args.family, max_gauges=args.max_gauges, rest_prob=args.rest_prob
    )
    n_train = write_synthetic(
        out, n=args.train, seed=args.seed, split="train", params=params, crops_per_gauge=args.crops
    )
    n_val = (
        write_synthetic(out, n=args.val, seed=args.seed + 1, split="val", params=params) if args.val else 0
    )
    n_real = 0
    for root in args.real or []:
        n_real += write_real_needles(
            out,
            root=Path(root),
            split_map={"train": "train"},  # their valid split stays out: it is our real test set
            take=args.real_take,
            seed=args.seed,
            pivots=not args.real_polygon_centres,
        )
    (out / "data.yaml").write_text(data_yaml_text(out, {0: "gauge"}))
    print(f"wrote {out}: {n_train} + {n_val} synthetic gauges, {n_real} real needles; {out / 'data.yaml'}")
    return 0


def _cmd_import(args: argparse.Namespace) -> int:
    from pipeline.compat import require_our_datasets

    require_our_datasets()
    from datasets.store import Workspace, WorkspaceError

    def progress(n: int, total: int, path: Path) -> None:
        print(f"\r[{n}/{total}] {path}"[:120].ljust(120), end="", file=sys.stderr, flush=True)

    try:
        with Workspace(args.workspace) as ws:
            report = ws.import_images(args.paths, progress=progress)
    except WorkspaceError as e:
        raise UsageError(str(e)) from e
    print(file=sys.stderr)
    for path, why in report.failed:
        print(f"not imported: {path}: {why}")
    print(
        f"{len(report.added)} added, {len(report.duplicates)} duplicates skipped, {len(report.failed)} failed"
    )
    return 1 if report.failed else 0


def _cmd_app(args: argparse.Namespace) -> int:
    from pipeline.compat import require_our_datasets

    require_our_datasets()
    import time as _time

    from labeler.app import LabelerApp
    from labeler.demo import open_demo_workspace

    workspace = (
        Path(args.workspace)
        if args.workspace
        else open_demo_workspace(model=Path(args.model) if args.model else DEFAULT_MODEL)
    )
    if args.workspace and not workspace.exists() and not args.create:
        raise UsageError(f"no workspace at {workspace} (to start a new one there, add --create)")
    app = LabelerApp(
        workspace,
        host=args.host,
        port=args.port,
        model_path=Path(args.model) if args.model else None,
        author=args.author,
    )
    if app.token is not None:
        print(
            f"WARNING: gauge app is listening on {args.host}:{app.port}, beyond this machine, and has "
            "NO LOGIN. Anyone who can reach this port and has the access token can read and change the "
            f"workspace. Access token (asked for in the page): {app.token}",
            file=sys.stderr,
            flush=True,
        )
    print(f"gauge app: workspace {workspace}, open http://{args.host}:{app.port}", flush=True)
    try:
        while True:
            _time.sleep(3600)
    except KeyboardInterrupt:
        app.stop()
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from pipeline.compat import require_our_datasets

    require_our_datasets()
    from datasets.export import export_workspace
    from datasets.store import Workspace

    try:
        fractions = tuple(float(v) for v in args.split.split(","))
    except ValueError as e:
        raise UsageError(f"--split must be three fractions like 0.7,0.15,0.15, got {args.split!r}") from e

    def progress(n: int, total: int, elapsed: str) -> None:
        print(f"\rexport: {n}/{total} images ({elapsed})", end="", file=sys.stderr, flush=True)

    with Workspace(args.workspace, create=False) as ws:
        try:
            counts = export_workspace(
                ws,
                Path(args.out),
                fmt=args.format,
                augment_n=args.augment,
                split=fractions,
                seed=args.seed,
                progress=progress,
                include_unverified=args.include_unverified,
                box_margin=args.box_margin,
            )
        except ValueError as e:
            raise UsageError(str(e)) from e
    print(file=sys.stderr)
    print(f"wrote {args.out}: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    return 0


def _cmd_import_labels(args: argparse.Namespace) -> int:
    from pipeline.compat import require_our_datasets

    require_our_datasets()
    from datasets.export import import_labels
    from datasets.store import Workspace

    with Workspace(args.workspace) as ws:
        try:
            added = import_labels(ws, Path(args.dir))
        except AnnotationFileError as e:
            print(f"gauge: error: {e}", file=sys.stderr)
            return 1
    print(
        f"imported {added['instances']} gauges ({added['images']} new images); "
        f"{added['matched']} already in the workspace"
    )
    if added["unknown_classes"]:
        print(
            f"classes with no gauge type of that name (imported without a type): "
            f"{', '.join(added['unknown_classes'])}",
            file=sys.stderr,
        )
    return 0


def _type_id(ws, name: str | None) -> int | None:
    if name is None:
        return None
    for tid, spec in ws.gauge_types().items():
        if spec.name == name or str(tid) == name:
            return tid
    raise UsageError(f"no gauge type named {name!r} (have: {[s.name for s in ws.gauge_types().values()]})")


def _point_id(ws, name: str | None) -> int | None:
    if name is None:
        return None
    for p in ws.inspection_points():
        if p.name == name or str(p.id) == name:
            return p.id
    raise UsageError(f"no inspection point named {name!r}")


def _open_existing(path: str):
    from datasets.store import Workspace, WorkspaceError

    try:
        return Workspace(path, create=False)
    except WorkspaceError as e:
        raise UsageError(str(e)) from e


def _cmd_readings(args: argparse.Namespace) -> int:
    from pipeline.compat import require_our_datasets

    require_our_datasets()
    from datasets.history import history, to_csv, to_json, trend_plot

    with _open_existing(args.workspace) as ws:
        tid, pid = _type_id(ws, args.type), _point_id(ws, args.point)
        rows = history(ws, gauge_type_id=tid, point_id=pid)
        spec = ws.gauge_types().get(tid) if tid is not None else None
    outputs = 0
    if args.csv:
        Path(args.csv).write_text(to_csv(rows))
        outputs += 1
    if args.json:
        Path(args.json).write_text(to_json(rows))
        outputs += 1
    if args.plot:
        import cv2

        title = args.point or args.type or "all readings"
        rng = None if spec is None else (spec.min_value, spec.max_value)
        if not cv2.imwrite(str(args.plot), trend_plot(rows, title=title, value_range=rng)):
            raise UsageError(f"cannot write {args.plot!r} (use .png or .jpg)")
        outputs += 1
    if not outputs:
        sys.stdout.write(to_csv(rows))
    else:
        print(f"{len(rows)} readings", file=sys.stderr)
    return 0


def _cmd_point(args: argparse.Namespace) -> int:
    from pipeline.compat import require_our_datasets

    require_our_datasets()
    from datasets.store import WorkspaceError

    with _open_existing(args.workspace) as ws:
        try:
            pid = ws.add_inspection_point(
                args.name, place=args.place, gauge_type_id=_type_id(ws, args.type), marker_id=args.marker
            )
        except WorkspaceError as e:
            raise UsageError(str(e)) from e
    print(f"inspection point {pid}: {args.name}")
    return 0


def _cmd_clone(args: argparse.Namespace) -> int:
    from pipeline.compat import require_our_datasets

    require_our_datasets()
    from datasets.clone import FaceError, make_clone_set

    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError as e:
        raise UsageError(f"--size must be WIDTHxHEIGHT, got {args.size!r}") from e
    with _open_existing(args.workspace) as ws:
        type_ids = [_type_id(ws, name) for name in args.type]
        try:
            report = make_clone_set(
                ws,
                Path(args.out),
                type_ids=type_ids,
                n=args.n,
                seed=args.seed,
                synthetic=args.synthetic,
                include_photos=not args.no_photos,
                image_wh=(w, h),
            )
        except FaceError as e:
            print(f"gauge: error: {e}", file=sys.stderr)
            return 1
    for image_id, inst, why in report.failed:
        print(f"no face from image {image_id} gauge {inst}: {why}")
    used = ", ".join(f"image {i} ({f.method}, needle {f.needle_source})" for i, _, f in report.faces)
    print(f"faces: {used}")
    print(f"wrote {args.out}: " + ", ".join(f"{k} {v}" for k, v in report.counts.items()))
    print(f"train with: gauge train {Path(args.out) / 'data.yaml'} --weights static/models/gauge-pose.pt")
    return 0


def _sigmas(text: str | None) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"--kpt-sigmas: numbers separated by commas, got {text!r}") from None
    if len(vals) != len(KEYPOINT_NAMES) or min(vals) <= 0:
        raise UsageError(
            f"--kpt-sigmas: {len(KEYPOINT_NAMES)} positive numbers ({','.join(KEYPOINT_NAMES)}), got {text!r}"
        )
    return vals


def _cmd_train(args: argparse.Namespace) -> int:
    from pipeline.compat import require_our_datasets

    require_our_datasets()
    from datasets.training import export_onnx, train

    best = train(
        Path(args.data),
        model=args.model,
        imgsz=args.imgsz,
        epochs=args.epochs,
        batch=args.batch,
        out=Path(args.out),
        name=args.name,
        resume=args.resume,
        device=args.device,
        lr0=args.lr0,
        init_weights=Path(args.weights) if args.weights else None,
        mosaic=args.mosaic,
        kpt_sigmas=_sigmas(args.kpt_sigmas),
    )
    print(f"best weights: {best}")
    if args.export:
        print(f"exported: {export_onnx(best, Path(args.export), imgsz=args.imgsz, status=args.status)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gauge", description="Read analog gauges from photos.")
    sub = parser.add_subparsers(dest="command", required=True)

    rd = sub.add_parser("read", help="read gauges in images, or given keypoint skeletons")
    rd.add_argument("paths", nargs="*", help="image files or folders")
    rd.add_argument(
        "--keypoints", metavar="FILE.jsonl", help="read skeletons from JSON lines, no model or image"
    )
    rd.add_argument("--model", metavar="FILE.onnx", help="YOLO-pose ONNX export (default: the bundled model)")
    rd.add_argument(
        "--spec",
        metavar="FILE.json",
        help="gauge spec JSON: one object, a list matched to the model's class names, or "
        '{"images": {"photo.jpg": spec, ...}, "default": spec} for a spec per image '
        "(static/samples/specs.json)",
    )
    rd.add_argument("--min", type=float, help="scale minimum (default 0)")
    rd.add_argument("--max", type=float, help="scale maximum (default 1)")
    rd.add_argument("--unit", help="unit of the scale, e.g. bar")
    rd.add_argument("--name", help="gauge type name for the spec given by options")
    rd.add_argument(
        "--sweep",
        type=float,
        metavar="DEG",
        help="register a symmetric layout: start and end DEG apart, mid halfway",
    )
    rd.add_argument(
        "--direction",
        choices=[d.value for d in Direction],
        default=Direction.CLOCKWISE.value,
        help="which way the values grow round the dial (default: %(default)s)",
    )
    rd.add_argument(
        "--method",
        choices=[m.value for m in Method if m != Method.ARUCO],
        default="auto",
        help="rectification: layout (the registered dial layout), virtual_points (the published "
        "method), virtual_points_sweep (virtual points placed by the registered sweep), raw "
        "(angles in the image); auto picks layout, else virtual points, else raw (default: %(default)s)",
    )
    rd.add_argument("--aruco", action="store_true", help="also read through the nearest ArUco marker")
    rd.add_argument(
        "--aruco-dict",
        default=ARUCO_DICTIONARY,
        help="OpenCV ArUco dictionary of the markers (default: %(default)s)",
    )
    rd.add_argument(
        "--marker-mm",
        type=float,
        default=MARKER_SIDE_MM,
        help="ArUco marker side in mm (default: %(default)s)",
    )
    rd.add_argument(
        "--conf",
        type=float,
        default=DETECTION_CONF,
        help="detection confidence threshold (default: %(default)s)",
    )
    rd.add_argument("--no-refine", action="store_true", help="skip needle refinement in the image")
    rd.add_argument(
        "--no-dial-refine",
        action="store_true",
        help="read the model's own skeleton even when the type has a registered layout "
        "(default: find the marks and needle on the dial, pipeline/refine.py)",
    )
    rd.add_argument(
        "--two-pass",
        action="store_true",
        help="run the detector again on each gauge crop (see the model card)",
    )
    rd.add_argument(
        "--crop-model",
        metavar="FILE.onnx",
        help="second-stage crop keypoint model (default: the bundled one, static/models/gauge-crop.onnx)",
    )
    rd.add_argument(
        "--no-crop-model", action="store_true", help="use the detector's own keypoints, no second stage"
    )
    rd.add_argument("--json", action="store_true", help="one JSON object per line per gauge")
    rd.add_argument(
        "--store",
        action="store_true",
        help="PATH is a workspace: read its new images and store the readings (resumable)",
    )
    rd.set_defaults(func=_cmd_read)

    sy = sub.add_parser("synth", help="render a synthetic YOLO-pose training set")
    sy.add_argument("out", help="output folder (images/, labels/, data.yaml, gt_*.jsonl)")
    sy.add_argument("--train", type=int, default=1000, help="training scenes")
    sy.add_argument("--val", type=int, default=100, help="validation scenes")
    sy.add_argument("--seed", type=int, default=0)
    sy.add_argument("--family", choices=["train", "heldout"], default="train", help="style family")
    sy.add_argument("--size", default="640x480", help="scene size WIDTHxHEIGHT")
    sy.add_argument("--max-gauges", type=int, default=3)
    sy.add_argument(
        "--rest-prob",
        type=float,
        default=0.0,
        help="chance a gauge's needle rests on its start or end mark (a gauge at zero), 0..1",
    )
    sy.add_argument(
        "--crops", type=int, default=0, help="gauge-centred crops per training gauge (for two-pass inference)"
    )
    sy.add_argument("--real", action="append", metavar="DIR", help="add real needle photos (YOLO-seg folder)")
    sy.add_argument("--real-take", type=int, help="sample this many real images per split")
    sy.add_argument(
        "--real-polygon-centres",
        action="store_true",
        help="keep the real needles' centres as their polygons give them (default: moved to where the "
        "dial's marks meet, else not labelled; see datasets/README.md)",
    )
    sy.set_defaults(func=_cmd_synth)

    ap = sub.add_parser("app", help="the labeling app (viser) on a workspace, or the bundled demo")
    ap.add_argument("workspace", nargs="?", help="workspace folder (default: the bundled demo, copied)")
    ap.add_argument(
        "--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)"
    )
    ap.add_argument("--port", type=int, default=8080)
    ap.add_argument("--model", help="ONNX model for pre-labelling (default: the bundled one)")
    ap.add_argument("--author", default="", help="name stored with every label")
    ap.add_argument("--create", action="store_true", help="create WORKSPACE if it does not exist")
    ap.set_defaults(func=_cmd_app)

    im = sub.add_parser("import", help="add images or folders to a workspace")
    im.add_argument("workspace")
    im.add_argument("paths", nargs="+")
    im.set_defaults(func=_cmd_import)

    ex = sub.add_parser("export", help="export a workspace's labels as a YOLO-pose or COCO training set")
    ex.add_argument("workspace")
    ex.add_argument("out")
    ex.add_argument("--format", choices=["yolo-pose", "coco"], default="yolo-pose")
    ex.add_argument("--augment", type=int, default=0, help="augmented copies per training image")
    ex.add_argument("--split", default="0.7,0.15,0.15", help="train,val,test fractions (by source image)")
    ex.add_argument("--seed", type=int, default=0)
    ex.add_argument(
        "--include-unverified",
        action="store_true",
        help="also export model pre-labels nobody has confirmed (left out by default)",
    )
    ex.add_argument(
        "--box-margin",
        type=float,
        default=HOUSING_MARGIN,
        help="housing margin of the boxes derived from the keypoints: the tick arc's ellipse grown by "
        "this share of its extent (default: %(default)s; boxes drawn by hand are kept)",
    )
    ex.set_defaults(func=_cmd_export)

    il = sub.add_parser("import-labels", help="read a YOLO-pose or COCO keypoint set into a workspace")
    il.add_argument("workspace")
    il.add_argument("dir")
    il.set_defaults(func=_cmd_import_labels)

    cl = sub.add_parser("clone", help="training scenes from one labelled photo per gauge type (onboarding)")
    cl.add_argument("workspace")
    cl.add_argument("out", help="output folder (YOLO-pose: images/, labels/, data.yaml, preview.jpg)")
    cl.add_argument("--type", action="append", required=True, help="gauge type (name or id); repeat to mix")
    cl.add_argument("--n", type=int, default=500, help="clone scenes (10 %% of them for validation)")
    cl.add_argument("--seed", type=int, default=0)
    cl.add_argument("--synthetic", type=int, default=0, help="also this many generic synthetic scenes")
    cl.add_argument("--no-photos", action="store_true", help="leave the labelled source photos out")
    cl.add_argument("--size", default="640x480", help="scene size WIDTHxHEIGHT")
    cl.set_defaults(func=_cmd_clone)

    rg = sub.add_parser("readings", help="history of stored readings (after review): CSV, JSON, trend plot")
    rg.add_argument("workspace")
    rg.add_argument("--type", help="only this gauge type (name or id)")
    rg.add_argument("--point", help="only this inspection point (name or id)")
    rg.add_argument("--csv", help="write CSV here")
    rg.add_argument("--json", help="write JSON here")
    rg.add_argument("--plot", help="write a trend plot (PNG) here")
    rg.set_defaults(func=_cmd_readings)

    pt = sub.add_parser("point", help="register an inspection point (place, gauge type, ArUco marker id)")
    pt.add_argument("workspace")
    pt.add_argument("name")
    pt.add_argument("--place", default="")
    pt.add_argument("--type", help="gauge type (name or id)")
    pt.add_argument("--marker", type=int, help="ArUco marker id beside the gauge")
    pt.set_defaults(func=_cmd_point)

    tr = sub.add_parser("train", help="train a YOLO-pose model (needs the train extra)")
    tr.add_argument("data", help="data.yaml")
    tr.add_argument("--model", choices=["p2", "baseline"], default="p2")
    tr.add_argument("--imgsz", type=int, default=320)
    tr.add_argument("--epochs", type=int, default=30)
    tr.add_argument("--batch", type=int, default=16)
    tr.add_argument("--out", default="runs")
    tr.add_argument("--name", default="gauge-pose")
    tr.add_argument("--resume", action="store_true", help="continue an interrupted run from last.pt")
    tr.add_argument(
        "--weights",
        help="start from these .pt weights (train further / fine-tune: tight keypoint sigmas, short warmup)",
    )
    tr.add_argument(
        "--kpt-sigmas",
        metavar="S,S,S,S,S",
        help="the keypoint loss's sigmas, start,mid,end,center,tip (default: the data yaml's from scratch, "
        "0.07,0.07,0.07,0.05,0.07 with --weights)",
    )
    tr.add_argument("--lr0", type=float, default=1e-3, help="initial learning rate (AdamW)")
    tr.add_argument("--mosaic", type=float, default=1.0, help="mosaic probability (crops: lower)")
    tr.add_argument("--device", help="cpu, or a CUDA device index (default: GPU when present)")
    tr.add_argument("--export", metavar="FILE.onnx", help="export the best weights to ONNX here")
    tr.add_argument(
        "--status", default="", help="model status in the ONNX metadata ('preview': every reading flagged)"
    )
    tr.set_defaults(func=_cmd_train)

    tc = sub.add_parser(
        "train-crop",
        help="train the second-stage crop keypoint model (train extra; resumable: datasets/crop_model.py)",
    )
    tc.add_argument("run", help="run folder (checkpoint last.pt, pool/ shards); an existing one is resumed")
    tc.add_argument("--minutes", type=float, default=85.0, help="wall time to train this call")
    tc.add_argument("--scenes", type=int, default=6000, help="synthetic scenes in the pool")
    tc.add_argument("--seed", type=int, default=1_000_000, help="first scene seed (benchmarks use others)")
    tc.add_argument(
        "--real", help="real-needles folder (its */train splits), e.g. ../shared/data/real-needles"
    )
    tc.add_argument("--workers", type=int, default=2, help="processes rendering the pool beside the training")
    tc.add_argument("--real-fraction", type=float, default=0.25, help="share of each batch from real photos")
    tc.add_argument(
        "--detector",
        metavar="FILE.onnx",
        help="also cut the real photos about this stage-1 model's boxes (e.g. the bundled gauge-pose.onnx)",
    )
    tc.add_argument("--export", metavar="FILE.onnx", help="export the checkpoint to ONNX here")
    tc.add_argument("--status", default="preview", help="model status in the ONNX metadata")
    tc.set_defaults(func=_cmd_train_crop)

    bn = sub.add_parser("bench", help="benchmarks that print tables and write plots")
    bn.add_argument(
        "what", choices=["geometry", "model", "augment", "clone", "arch", "crop", "speed", "boxes", "click"]
    )
    bn.add_argument(
        "--crop-model", help="'crop', 'model', 'speed': the crop keypoint ONNX model (default: bundled)"
    )
    bn.add_argument(
        "--refine-seed",
        choices=["detector", "crop"],
        default="detector",
        help="'model': seed the dial refinement with the detector's centre or the crop model's",
    )
    bn.add_argument(
        "--no-crop-model",
        action="store_true",
        help="'model': read with the detector's own keypoints (no second stage)",
    )
    bn.add_argument(
        "--modes",
        default="one,refine,two",
        help="model bench: inference modes, from one (one pass), refine (one pass + dial refinement), "
        "two (two-pass), two+refine",
    )
    bn.add_argument("--model", action="append", help="ONNX model(s) for 'model' (default: the bundled one)")
    bn.add_argument(
        "--at-rest",
        action="store_true",
        help="'model': also a set whose needles rest on the start or end mark (a gauge at zero)",
    )
    bn.add_argument("--real", help="real-needles folder for 'model' (e.g. ../shared/data/real-needles)")
    bn.add_argument("--out", default="bench-out", help="folder for the plot and CSV")
    bn.add_argument(
        "--n", type=int, default=200, help="readings per row (geometry) or scenes per set (model)"
    )
    bn.add_argument("--seed", type=int, default=0)
    bn.add_argument("--weights", help="'clone': .pt weights to fine-tune (default: the bundled ones)")
    bn.add_argument("--types", type=int, default=3, help="'clone': new gauge types")
    bn.add_argument("--synthetic", type=int, default=150, help="'clone': generic scenes mixed in")
    bn.add_argument("--test", type=int, default=40, help="'clone': test photos per type")
    bn.add_argument("--epochs", type=int, default=8, help="'clone': fine-tune epochs")
    bn.set_defaults(func=_cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except UsageError as e:
        print(f"gauge: error: {e}", file=sys.stderr)
        return 2
    except GaugeError as e:  # e.g. a workspace that does not exist: a message, not a traceback
        print(f"gauge: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. piped into head
        return 0


if __name__ == "__main__":
    sys.exit(main())
