"""Geometry benchmark: the seed paper's Table 6 setup on simulated pinhole cameras.

A planar dial (tick-arc radius 1, needle tip at 0.85, random in-plane rotation)
is viewed with tilt split randomly between pitch and yaw.  "tele" is a camera 8
dial radii away (f = 1600 px), "wide" 3 radii (f = 600 px); the dial is 200 px in
radius either way.  Keypoint noise is Gaussian per coordinate.  Error = mean
|read − true| in % of full scale over the readings that came back ``ok``;
``unav%`` counts the others.

Methods: ``raw`` (no rectification), ``vp`` (virtual points mapped to a square,
the paper, without its aspect-ratio fallback, to show the method itself),
``vp+ar`` (the paper with its AR ≤ 1.5 rule falling back to raw), ``vp_sweep``
(virtual points with the registered sweep), ``layout`` (registered layout, exact
homography), ``layout+ndl`` (layout plus needle refinement on rendered dial
images), ``aruco`` (homography from a 0.6 × 0.6 marker beside the dial, corner
noise 0.3 × the keypoint noise).

Run: ``gauge bench geometry [--n 200] [--out bench-out]``.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import cv2
import numpy as np

from pipeline.camera import plane_homography
from pipeline.compat import require_our_datasets
from pipeline.geometry import dial_point, warp_points
from pipeline.reader import ValidityParams, read_skeleton
from pipeline.refine import dial_view
from pipeline.schema import DialLayout, GaugeSpec, Method, Skeleton

from .plot import Series, line_plot

IMAGE_WH = (1280, 960)
LENSES = {"tele": (1600.0, 8.0), "wide": (600.0, 3.0)}
TIP_RADIUS = 0.85
MARKER_CENTER = np.array([1.6, 0.0])
MARKER_SIDE = 0.6
METHODS = ("raw", "vp", "vp+ar", "vp_sweep", "layout", "layout+ndl", "aruco")
# Measure the methods, not the plausibility checks: no radius-ratio or tip-radius
# rejections (they would drop the steepest views and flatter the mean error).
BENCH = ValidityParams(min_radius_ratio=0.0, tip_radius_range=(0.0, 1e9), require_needle_confirmation=False)
# The paper's VP without its AR rule, to measure the method itself.
NO_AR = BENCH.model_copy(update={"max_aspect_ratio": 1e9})


def _camera(rng: np.random.Generator, tilt_deg: float, lens: str) -> np.ndarray:
    """Face units -> pixels: the dial turned in its plane at random, then tilted by
    exactly ``tilt_deg`` about a random axis in the plane (pitch and yaw shares)."""
    focal, distance = LENSES[lens]
    phi = rng.uniform(0, 2 * np.pi)
    axis = np.array([np.cos(phi), np.sin(phi), 0.0]) * np.radians(tilt_deg)
    R = cv2.Rodrigues(axis)[0]
    K = np.array([[focal, 0, IMAGE_WH[0] / 2], [0, focal, IMAGE_WH[1] / 2], [0, 0, 1.0]])
    H_cam = plane_homography(K, R, np.array([0.0, 0.0, distance]))
    spin = np.radians(rng.uniform(-180, 180))
    rot = np.array([[np.cos(spin), -np.sin(spin), 0], [np.sin(spin), np.cos(spin), 0], [0, 0, 1.0]])
    return H_cam @ rot


def _face_points(layout: DialLayout, position: float) -> np.ndarray:
    sign = 1.0 if layout.direction.value == "clockwise" else -1.0
    needle = layout.start_deg + sign * layout.sweep_deg * position
    marks = dial_point([layout.start_deg, layout.mid_deg, layout.end_deg], 1.0, np.zeros(2))
    return np.vstack([marks, np.zeros((1, 2)), dial_point(needle, TIP_RADIUS, np.zeros(2))])


def _marker_corners() -> np.ndarray:
    h = MARKER_SIDE / 2
    return MARKER_CENTER + np.array([[-h, -h], [h, -h], [h, h], [-h, h]])


def _reference(corners_img: np.ndarray) -> np.ndarray:
    from pipeline.aruco import Marker, marker_homography

    return marker_homography(Marker(id=0, corners=tuple(map(tuple, corners_img.tolist()))))


def run_points(
    *, sweep: float, lens: str, tilt: float, noise: float, n: int, rng: np.random.Generator
) -> dict[str, tuple[float, float]]:
    """Mean abs error (% FS) and unavailable % per point-only method."""
    layout = DialLayout.symmetric(sweep)
    spec = GaugeSpec(min_value=0, max_value=100, layout=layout)
    spec_vp = GaugeSpec(min_value=0, max_value=100)
    errs: dict[str, list[float]] = {m: [] for m in METHODS if m != "layout+ndl"}
    unav = dict.fromkeys(errs, 0)
    for _ in range(n):
        position = float(rng.uniform(0.02, 0.98))
        H = _camera(rng, tilt, lens)
        xy = warp_points(H, _face_points(layout, position)) + rng.normal(0, noise, (5, 2))
        sk = Skeleton.from_xy(xy)
        runs = {
            "raw": read_skeleton(sk, spec_vp, method=Method.RAW, params=BENCH),
            "vp": read_skeleton(sk, spec_vp, method=Method.VIRTUAL_POINTS, params=NO_AR),
            "vp+ar": read_skeleton(sk, spec_vp, method=Method.VIRTUAL_POINTS, params=BENCH),
            "vp_sweep": read_skeleton(sk, spec, method=Method.VIRTUAL_POINTS_SWEEP, params=NO_AR),
            "layout": read_skeleton(sk, spec, method=Method.LAYOUT, params=BENCH),
        }
        corners = warp_points(H, _marker_corners()) + rng.normal(0, 0.3 * noise, (4, 2))
        runs["aruco"] = read_skeleton(
            sk, spec_vp, method=Method.ARUCO, reference_homography=_reference(corners)
        )
        for m, r in runs.items():
            if r.ok:
                errs[m].append(abs(r.position - position) * 100.0)
            else:
                unav[m] += 1
    return {m: (float(np.mean(e)) if e else float("nan"), 100.0 * unav[m] / n) for m, e in errs.items()}


def run_rendered(
    *, sweep: float, lens: str, tilt: float, noise: float, n: int, rng: np.random.Generator
) -> tuple[float, float]:
    """Layout plus needle refinement on rendered dial images: (mean abs error % FS, unavailable %)."""
    from datasets.synthetic import face_px_to_units, place_face, render_face

    layout = DialLayout.symmetric(sweep)
    spec = GaugeSpec(min_value=0, max_value=100, layout=layout)
    errs, unav = [], 0
    bg = np.full((IMAGE_WH[1], IMAGE_WH[0], 3), 90, np.uint8)
    for _ in range(n):
        position = float(rng.uniform(0.02, 0.98))
        face = render_face(layout=layout, position=position, spec=spec, size_px=640)
        H = _camera(rng, tilt, lens) @ face_px_to_units(face)
        img, kpts = place_face(face, H, bg)
        xy = kpts + rng.normal(0, noise, (5, 2))
        r = read_skeleton(
            Skeleton.from_xy(xy), spec, method=Method.LAYOUT, image=img, find_view=dial_view, params=BENCH
        )
        if r.ok:
            errs.append(abs(r.position - position) * 100.0)
        else:
            unav += 1
    return (float(np.mean(errs)) if errs else float("nan"), 100.0 * unav / n)


def main(*, out_dir: Path, n: int = 200, seed: int = 0, tilts: tuple[float, ...] | None = None) -> int:
    require_our_datasets()
    tilts = tilts or (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0)
    sweeps = (270.0, 240.0, 90.0)
    noises = (0.0, 1.0, 2.0)
    n_render = max(10, n // 4)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    t0 = time.perf_counter()
    total = len(sweeps) * len(LENSES) * len(noises) * len(tilts)
    done = 0
    for sweep in sweeps:
        for lens in LENSES:
            for noise in noises:
                for tilt in tilts:
                    rng = np.random.default_rng([seed, int(sweep), int(tilt), int(noise * 10), len(lens)])
                    res = run_points(sweep=sweep, lens=lens, tilt=tilt, noise=noise, n=n, rng=rng)
                    res["layout+ndl"] = run_rendered(
                        sweep=sweep, lens=lens, tilt=tilt, noise=noise, n=n_render, rng=rng
                    )
                    rows.append({"sweep": sweep, "lens": lens, "tilt": tilt, "noise": noise, **res})
                    done += 1
                    print(
                        f"\r[{done}/{total}] sweep {sweep:.0f} {lens} noise {noise:g} tilt {tilt:.0f}   ",
                        end="",
                        flush=True,
                    )
    print(
        f"\rgeometry benchmark: {total} rows, n={n} point readings and {n_render} rendered per row, "
        f"{time.perf_counter() - t0:.0f} s"
    )
    _write_csv(out_dir / "geometry.csv", rows)
    _print_table(rows, noise=1.0, tilts_shown=(20.0, 40.0, 60.0, 70.0))
    _print_table(rows, noise=0.0, tilts_shown=(40.0, 60.0))
    _check_targets(n=n, seed=seed)
    _plot(rows, out_dir / "geometry_error_vs_tilt.png")
    print(f"wrote {out_dir / 'geometry.csv'} and {out_dir / 'geometry_error_vs_tilt.png'}")
    return 0


def _write_csv(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            ["sweep", "lens", "tilt", "noise_px"] + [f"{m}_{k}" for m in METHODS for k in ("err_fs", "unav")]
        )
        for r in rows:
            w.writerow(
                [r["sweep"], r["lens"], r["tilt"], r["noise"]] + [f"{v:.4f}" for m in METHODS for v in r[m]]
            )


def _print_table(rows: list[dict], *, noise: float, tilts_shown: tuple[float, ...]) -> None:
    print(f"\nMean abs error, % of full scale (unavailable % in brackets), keypoint noise {noise:g} px")
    print("| sweep | lens | tilt | " + " | ".join(METHODS) + " |")
    print("|---|---|---|" + "---|" * len(METHODS))
    for r in rows:
        if r["noise"] != noise or r["tilt"] not in tilts_shown:
            continue
        cells = []
        for m in METHODS:
            err, un = r[m]
            cells.append(("–" if np.isnan(err) else f"{err:.2f}") + (f" ({un:.0f}%)" if un > 0.5 else ""))
        print(f"| {r['sweep']:.0f}° | {r['lens']} | {r['tilt']:.0f}° | " + " | ".join(cells) + " |")


def _check_targets(*, n: int, seed: int) -> None:
    """The issue's targets, on a larger sample of their own row than the tables use."""
    rng = np.random.default_rng([seed, 6060])
    pts = run_points(sweep=270.0, lens="wide", tilt=60.0, noise=1.0, n=max(n, 2000), rng=rng)
    ndl = run_rendered(sweep=270.0, lens="wide", tilt=60.0, noise=1.0, n=max(n // 2, 400), rng=rng)
    layout, raw = pts["layout"][0], pts["raw"][0]
    print(
        f"\nTargets (270° sweep, wide lens, 60° tilt, 1 px noise; {max(n, 2000)} point readings, "
        f"{max(n // 2, 400)} rendered):"
    )
    print("| target | measured | met |\n|---|---|---|")
    print(f"| raw ≥ 5 % FS | {raw:.2f} % | {'yes' if raw >= 5 else 'NO'} |")
    print(f"| layout ≤ 0.3 % FS, keypoints only | {layout:.3f} % | {'yes' if layout <= 0.3 else 'NO'} |")
    print(
        f"| layout ≤ 0.3 % FS, with needle refinement | {ndl[0]:.3f} % | {'yes' if ndl[0] <= 0.3 else 'NO'} |"
    )
    print("(From keypoints alone four exact correspondences leave no redundancy: 1 px noise puts a floor")
    print(" of about 0.32 % FS under the layout homography; the image path measures the needle itself.)")


def _plot(rows: list[dict], path: Path) -> None:
    panels = []
    for lens in LENSES:
        sel = [r for r in rows if r["sweep"] == 270 and r["lens"] == lens and r["noise"] == 1]
        x = np.array([r["tilt"] for r in sel])
        series = [Series(m, x, np.array([r[m][0] for r in sel])) for m in METHODS]
        panels.append((f"270 deg sweep, {lens} lens, 1 px noise", series))
    img = line_plot(panels, xlabel="tilt (deg)", ylabel="mean abs error, % FS (log)", log_y=True)
    cv2.imwrite(str(path), img)
