"""``gauge app``, ``import``, ``export``, ``import-labels``, ``clone``, ``readings`` and
``point``: the workspace from the command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipeline.config import DEFAULT_MODEL
from pipeline.errors import AnnotationFileError
from pipeline.layout import HOUSING_MARGIN

from .cli_read import UsageError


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


def add_parsers(sub) -> None:
    """Add this module's subcommands to the ``gauge`` parser's ``sub``."""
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
