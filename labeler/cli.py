"""The ``gauge`` command.

``gauge read`` — its JSON output is a public contract: fields may be added,
never renamed or dropped.  One JSON object per line per gauge, the record of
:mod:`pipeline.report` (its ``FIELDS`` and ``DETECTION_FIELDS``)::

    image, id, gauge_index, status, reason, message, value, normalized, position,
    unit, confidence, quality, method, requested_method, keypoints {name: [x, y]},
    rectified_keypoints, homography, needle_angle_deg, needle_source, flags,
    image_size [w, h], box_xyxy, model_keypoints, detector_keypoints (with the
    second stage), class_name, time_ms, spec, spread_fs, risk, aruco (with --aruco)

Exit status: 0 when every input was read (some readings may be unavailable);
1 when at least one input could not be read (reason ``bad_image`` or
``bad_input``); 2 for a usage error (bad option, missing model, bad spec file).
"""

from __future__ import annotations

import argparse
import sys

from pipeline.errors import GaugeError

from . import cli_read, cli_scale, cli_training, cli_workspace
from .cli_read import UsageError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gauge", description="Read analog gauges from photos.")
    sub = parser.add_subparsers(dest="command", required=True)
    cli_read.add_parsers(sub)
    cli_scale.add_parsers(sub)
    cli_workspace.add_parsers(sub)
    cli_training.add_parsers(sub)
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
