"""``gauge scale``: propose each gauge's scale from the numerals on its dial (one JSON
object per gauge with ``--json``): image, gauge_index, box_xyxy, status, reason,
min, max, unit, direction, layout {start_deg, mid_deg, end_deg}, ticks [{value,
angle_deg}], numerals [{text, value, xy, confidence, used}], confidence,
second_scale, time_ms (:mod:`pipeline.numerals`)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from pipeline.config import DEFAULT_CROP_MODEL, DEFAULT_MODEL, DETECTION_CONF
from pipeline.errors import ModelFileError

from .cli_read import UsageError, each_image


def _say(rec: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(rec, allow_nan=False), flush=True)
        return
    where = f"{rec['image']}" + ("" if rec.get("gauge_index") is None else f" #{rec['gauge_index']}")
    if rec["status"] == "ok":
        lay = rec["layout"]
        print(
            f"{where}: {rec['min']:g} to {rec['max']:g} {rec['unit'] or '(unit not read)'}, "
            f"{rec['direction']}, start {lay['start_deg']:.1f} / mid {lay['mid_deg']:.1f} / "
            f"end {lay['end_deg']:.1f} deg, confidence {rec['confidence']:.2f}"
            + (" (a second scale left out)" if rec.get("second_scale") else ""),
            flush=True,
        )
    else:
        print(f"{where}: no scale proposed: {rec['reason']}", flush=True)


def _unavailable(path: Path, reason: str) -> dict:
    """The record of an image with no gauge to propose for (unreadable, or none found)."""
    return {"image": str(path), "gauge_index": None, "status": "unavailable", "reason": reason}


def _cmd_scale(args: argparse.Namespace) -> int:
    from pipeline.detector import CropKeypointModel, PoseModel
    from pipeline.numerals import DialOcr

    try:
        detector = PoseModel(Path(args.model) if args.model else DEFAULT_MODEL)
        crop = CropKeypointModel(Path(args.crop_model) if args.crop_model else DEFAULT_CROP_MODEL)
        ocr = DialOcr()
    except ModelFileError as e:
        raise UsageError(str(e)) from e
    bad = 0
    for path, image, error in each_image(args.paths, progress=not args.json):
        if error is not None:
            bad += 1
            _say(_unavailable(path, str(error)), args.json)
            continue
        dets = crop.refine_detections(image, detector.predict(image, conf=args.conf))
        if not dets:
            _say(_unavailable(path, f"no gauge found above confidence {args.conf}"), args.json)
            continue
        for i, d in enumerate(dets):
            t0 = time.perf_counter()
            proposal = ocr.propose(image, d.box_xyxy, d.keypoints_xy)
            rec = {
                "image": str(path),
                "gauge_index": i,
                "box_xyxy": [round(float(v), 2) for v in d.box_xyxy],
                **proposal.to_json(),
                "time_ms": round((time.perf_counter() - t0) * 1000, 1),
            }
            _say(rec, args.json)
    return 1 if bad else 0


def add_parsers(sub) -> None:
    """Add ``gauge scale`` to the ``gauge`` parser's ``sub``."""
    sc = sub.add_parser(
        "scale",
        help="propose each gauge's scale (min, max, unit, layout) from the numerals on its dial",
    )
    sc.add_argument("paths", nargs="+", help="image files or folders")
    sc.add_argument("--json", action="store_true", help="one JSON object per gauge")
    sc.add_argument("--model", metavar="FILE.onnx", help="detector (default: the bundled model)")
    sc.add_argument("--crop-model", metavar="FILE.onnx", help="crop keypoint model (default: bundled)")
    sc.add_argument(
        "--conf", type=float, default=DETECTION_CONF, help="detection threshold (default %(default)s)"
    )
    sc.set_defaults(func=_cmd_scale)
