"""``gauge read``: images, folders, keypoint files or a workspace, one JSON record per gauge
(the contract: :mod:`labeler.cli`)."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from pipeline.config import (
    DEFAULT_CROP_MODEL,
    DEFAULT_MODEL,
    DEFAULT_NEEDLE_MODEL,
)
from pipeline.errors import GaugeError, ImageFileError, ModelFileError
from pipeline.inference import DEFAULT_READ, ReadConfig, read_image
from pipeline.reader import ValidityParams, read_skeleton
from pipeline.report import reading_to_json, result_to_json
from pipeline.schema import DialLayout, Direction, GaugeSpec, Method, Reason, Skeleton, unavailable


class UsageError(GaugeError):
    """A command-line mistake: printed and exit status 2."""


NO_SCALE_FLAG = "no_scale"
"""Flag of readings made with no scale given: the value is the needle's position 0-1."""


AUTO_SCALE_FLAG = "auto_scale"
"""Flag of readings made with the scale the dial's numerals proposed (``--scale auto``):
nobody registered it, so they are for a person to check."""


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
        return DEFAULT_READ.params.model_copy(update={"refine_needle": False})
    return DEFAULT_READ.params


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
    from pipeline.trust import load_trust

    if args.no_crop_model:
        return None
    path = Path(args.crop_model) if args.crop_model else DEFAULT_CROP_MODEL
    if not args.crop_model and not path.is_file():
        return None
    try:
        load_trust()  # the reliability gate it is read with: a broken file stops here, not every reading
        return CropKeypointModel(path, needle_strip=None if args.no_needle_strip else DEFAULT_NEEDLE_MODEL)
    except ModelFileError as e:
        raise UsageError(str(e)) from e


def _read_images(args: argparse.Namespace, choice: SpecChoice) -> int:
    from pipeline.detector import PoseModel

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
    config = ReadConfig(
        method=Method(args.method),
        params=_params(args),
        conf=args.conf,
        two_pass=args.two_pass,
        aruco=args.aruco,
        aruco_dict=args.aruco_dict,
        marker_mm=args.marker_mm,
        refine=not args.no_dial_refine,
    )
    ocr = _auto_scale_reader(args)
    bad = unscaled = 0
    for path, image, error in each_image(args.paths, progress=not args.json):
        if error is not None:
            bad += 1
            _emit(reading_to_json(unavailable(Reason.BAD_IMAGE, str(error)), image=str(path)), args)
            continue
        h, w = image.shape[:2]
        specs = choice.for_image(path)
        proposals: list = []  # --scale auto: one per detection, in their order

        def proposed_spec(img, det, proposals=proposals):
            proposals.append(ocr.propose(img, det.box_xyxy, det.keypoints_xy))
            return proposals[-1].spec()

        auto = ocr is not None and not choice.scaled(path)
        results = read_image(
            image, model, specs, config, crop_model=crop_model, spec_for=proposed_spec if auto else None
        )
        if not results:
            r = unavailable(
                Reason.NO_GAUGE, f"no gauge found above confidence {args.conf}", unit=specs[0].unit
            )
            _emit(reading_to_json(r, image=str(path), image_size=[w, h]), args)
            continue
        for i, res in enumerate(results):
            proposal = proposals[i] if auto else None
            reading = res.reading
            if proposal is not None and proposal.ok:
                reading = reading.model_copy(update={"flags": (*reading.flags, AUTO_SCALE_FLAG)})
            elif not choice.scaled(path):
                unscaled += 1
                reading = reading.model_copy(update={"flags": (*reading.flags, NO_SCALE_FLAG)})
            record = result_to_json(
                res, image=str(path), gauge_index=i, image_wh=(w, h), reading=reading, aruco=False
            )
            if proposal is not None:
                record["scale_proposal"] = proposal.to_json()
            _emit(record, args)
    if unscaled and not args.json:
        print(NO_SCALE_HINT, file=sys.stderr, flush=True)
    return 1 if bad else 0


def _auto_scale_reader(args: argparse.Namespace):
    """The numeral reader ``--scale auto`` needs (None without it)."""
    if args.scale != "auto":
        return None
    from pipeline.numerals import DialOcr

    try:
        return DialOcr()
    except ModelFileError as e:
        raise UsageError(str(e)) from e


def each_image(where: list[str], *, progress: bool):
    """(path, image, None) for each image file in ``where`` (files and folders), or
    (path, None, the ImageFileError) for one that cannot be read; ``progress`` prints
    "[n/N] path" to stderr when there are several.  Raises UsageError when none is found."""
    from pipeline.images import iter_image_paths, load_image

    paths = iter_image_paths(where)
    if not paths:
        raise UsageError(f"no images found in {where}")
    for n, path in enumerate(paths, 1):
        if progress and len(paths) > 1:
            print(f"[{n}/{len(paths)}] {path}", file=sys.stderr, flush=True)
        try:
            yield path, load_image(path), None
        except ImageFileError as e:
            yield path, None, e


def _cmd_read(args: argparse.Namespace) -> int:
    if args.store:
        if args.scale == "auto":
            raise UsageError("--scale auto reads images: a workspace's gauge types hold their scales")
        return _read_workspace(args)
    choice = _spec_from_args(args)
    if args.scale == "auto" and args.keypoints:
        raise UsageError("--scale auto reads the numerals on the photo: it needs images, not --keypoints")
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


def add_parsers(sub) -> None:
    """Add this module's subcommands to the ``gauge`` parser's ``sub``."""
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
    _add_scale_args(rd)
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
        default=DEFAULT_READ.aruco_dict,
        help="OpenCV ArUco dictionary of the markers (default: %(default)s)",
    )
    rd.add_argument(
        "--marker-mm",
        type=float,
        default=DEFAULT_READ.marker_mm,
        help="ArUco marker side in mm (default: %(default)s)",
    )
    _add_model_args(rd)
    rd.add_argument("--json", action="store_true", help="one JSON object per line per gauge")
    rd.add_argument(
        "--scale",
        choices=("auto",),
        help="auto: where no scale is given, read each gauge with the scale its dial's numerals propose "
        "(gauge scale; flag auto_scale, the proposal in field scale_proposal; needs rapidocr)",
    )
    rd.add_argument(
        "--store",
        action="store_true",
        help="PATH is a workspace: read its new images and store the readings (resumable)",
    )
    rd.set_defaults(func=_cmd_read)


def _add_scale_args(rd) -> None:
    """``gauge read``'s scale given by options: range, unit, name, sweep, direction."""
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


def _add_model_args(rd) -> None:
    """``gauge read``'s models and what they read: the detector's threshold, the dial and
    needle refinements, the second pass and the crop model."""
    rd.add_argument(
        "--conf",
        type=float,
        default=DEFAULT_READ.conf,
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
    rd.add_argument(
        "--no-needle-strip",
        action="store_true",
        help="the crop model's centre and tip as they are, no third stage (pipeline/strip.py)",
    )
