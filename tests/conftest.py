"""Shared helpers: exact skeletons of simulated camera views of a planar dial."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.camera import look_at_homography
from pipeline.detector import Detection
from pipeline.geometry import dial_point, warp_points
from pipeline.schema import DialLayout, Skeleton

IMAGE_WH = (1280, 960)
ROOT = Path(__file__).resolve().parents[1]


def gauge_main(*args, cwd: Path | None = None) -> tuple[int, str, str]:
    """``gauge ARGS...`` in this process (:func:`labeler.cli.main`), from ``cwd`` (the
    project root by default): (exit status, stdout, stderr)."""
    import contextlib
    import io

    from labeler.cli import main

    out, err = io.StringIO(), io.StringIO()
    here = Path.cwd()
    os.chdir(cwd or ROOT)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = main([str(a) for a in args])
            except SystemExit as e:  # as the interpreter ends on one: argparse's usage errors
                rc = e.code if isinstance(e.code, int) else 1
                if isinstance(e.code, str):
                    print(e.code, file=err)
    finally:
        os.chdir(here)
    return rc, out.getvalue(), err.getvalue()


def run_gauge(*args, timeout: float = 120) -> subprocess.CompletedProcess:
    """``gauge ARGS...`` (in this process: :func:`gauge_main`) as a completed process."""
    rc, out, err = gauge_main(*args)
    return subprocess.CompletedProcess(["gauge", *map(str, args)], rc, out, err)


def serves_the_demo(cmd: list[str], *, cwd: Path, home: Path, env: dict | None = None) -> str:
    """Start ``cmd`` (``gauge app --port 0`` in some form) with ``HOME=home``: it must
    print its 127.0.0.1 address within 2 minutes, answer there, and have built the
    demo workspace under ``home``.  Stops it; returns the address."""
    import time
    import urllib.request

    env = {**(env or os.environ), "HOME": str(home)}
    proc = subprocess.Popen(
        cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        line, t0 = "", time.time()
        while "open http://" not in line and time.time() - t0 < 120:
            line = proc.stdout.readline()
        assert "open http://127.0.0.1:" in line, line
        url = line.split("open ")[1].strip()
        assert urllib.request.urlopen(url, timeout=10).status == 200
        assert (home / ".local" / "share" / "gauge-reader" / "demo-workspace" / "workspace.sqlite").is_file()
        return url
    finally:
        proc.terminate()
        proc.wait(timeout=20)


def run_python(code: str, *, timeout: float = 120) -> subprocess.CompletedProcess:
    """Python ``code`` in a fresh interpreter (e.g. one that gets killed mid-way)."""
    return subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )


def face_skeleton(layout: DialLayout, position: float, *, tip_radius: float = 0.85) -> np.ndarray:
    """(5, 2) face coordinates (tick-arc radius 1) of a dial with the needle at ``position``."""
    sign = 1.0 if layout.direction.value == "clockwise" else -1.0
    needle = layout.start_deg + sign * layout.sweep_deg * position
    return np.vstack(
        [
            dial_point([layout.start_deg, layout.mid_deg, layout.end_deg], 1.0, np.zeros(2)),
            np.zeros((1, 2)),
            dial_point(needle, tip_radius, np.zeros(2)),
        ]
    )


def view_homography(
    *, pitch=0.0, yaw=0.0, roll=0.0, focal=1200.0, radius_px=180.0, offset=(0.0, 0.0), image_wh=IMAGE_WH
) -> np.ndarray:
    return look_at_homography(
        image_wh=image_wh,
        focal_px=focal,
        distance=focal / radius_px,
        roll_deg=roll,
        pitch_deg=pitch,
        yaw_deg=yaw,
        offset_px=offset,
    )


def view_skeleton(layout: DialLayout, position: float, **view) -> Skeleton:
    return Skeleton.from_xy(warp_points(view_homography(**view), face_skeleton(layout, position)))


@pytest.fixture
def layout270() -> DialLayout:
    return DialLayout.symmetric(270)


def perturbed_detection(
    perturbed: np.ndarray, *, visibility: float = 1.0, spread_px=None, strip_placed: bool = False
) -> Detection:
    """A whole-image detection read under perturbations: the keypoints of each
    perturbed crop (P, 5, 2), their median the detection's keypoints."""
    return Detection(
        box_xyxy=np.array([0.0, 0.0, *IMAGE_WH]),
        score=0.9,
        class_id=0,
        class_name="gauge",
        keypoints_xy=np.median(perturbed, axis=0),
        keypoints_conf=np.full(5, visibility),
        keypoints_spread_px=spread_px,
        keypoints_perturbed_xy=perturbed,
        strip_placed=strip_placed,
    )
