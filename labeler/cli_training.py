"""``gauge synth``, ``train``, ``train-crop`` and ``bench``: training sets, training
and benchmarks (the ``train`` extra where torch is needed)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from datasets.trust_fit import RISK_FS, TARGET_WRONG
from pipeline.config import DEFAULT_CROP_MODEL, DEFAULT_MODEL
from pipeline.schema import KEYPOINT_NAMES

from .cli_read import UsageError


def _bench_model_files(args: argparse.Namespace) -> tuple[Path, Path]:
    """The detector (``--model``, first) and crop model (``--crop-model``) a bench reads,
    the bundled ones by default; UsageError for a file that is not there."""
    detector = Path(args.model[0]) if args.model else DEFAULT_MODEL
    crop = Path(args.crop_model) if args.crop_model else DEFAULT_CROP_MODEL
    for f in (detector, crop):
        if not f.is_file():
            raise UsageError(f"model file not found: {f}")
    return detector, crop


def _checkpoint_made(ckpt: Path, args: argparse.Namespace, export_onnx) -> int:
    """Say where a training run's checkpoint is and export it where ``--export`` asks."""
    print(f"checkpoint: {ckpt}")
    if args.export:
        print(f"exported: {export_onnx(ckpt, Path(args.export), status=args.status)}")
    return 0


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
        init_from=Path(args.init_from) if args.init_from else None,
        eye_labels=Path(args.eye_labels) if args.eye_labels else None,
        log=lambda m: print(m, file=sys.stderr, flush=True),
    )
    return _checkpoint_made(ckpt, args, export_onnx)


def _cmd_train_needle(args: argparse.Namespace) -> int:
    from pipeline.compat import require_our_datasets

    require_our_datasets()
    try:
        from datasets.needle_model import export_onnx, train
    except ImportError as e:
        raise UsageError(f"training needs the train extra (torch): {e}") from e
    ckpt = train(
        Path(args.run),
        synthetic=args.synthetic,
        real=Path(args.real_pool) if args.real_pool else None,
        minutes=args.minutes,
        real_fraction=args.real_fraction,
        init_from=Path(args.init_from) if args.init_from else None,
        log=lambda m: print(m, file=sys.stderr, flush=True),
    )
    return _checkpoint_made(ckpt, args, export_onnx)


def _cmd_fit_trust(args: argparse.Namespace) -> int:
    from datasets.trust_fit import collect, fit_trust
    from pipeline.config import DEFAULT_NEEDLE_MODEL
    from pipeline.detector import CropKeypointModel, PoseModel
    from pipeline.trust import TrustGates

    detector, crop_path = _bench_model_files(args)
    strip = Path(args.needle_model) if args.needle_model else DEFAULT_NEEDLE_MODEL
    if args.needle_model and not strip.is_file():
        raise UsageError(f"model file not found: {strip}")
    if args.scenes < 20:
        raise UsageError("--scenes must be at least 20 (half fit the weights, half pick the threshold)")
    det, crop = (
        PoseModel(detector),
        CropKeypointModel(crop_path, needle_strip=strip if strip.is_file() else None),
    )
    half = args.scenes // 2

    def log(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    log(f"fit: scenes {args.seed}-{args.seed + half - 1}")
    fit = collect(det, crop, seed=args.seed, n=half, log=log)
    log(f"threshold: scenes {args.seed + half}-{args.seed + args.scenes - 1}")
    calibration = collect(det, crop, seed=args.seed + half, n=args.scenes - half, log=log)
    meta = {
        "scenes": f"training style, seeds {args.seed}-{args.seed + args.scenes - 1} (the first half fits, "
        "the second picks max_risk)",
        "crop_model": crop_path.name,
        "needle_model": strip.name if strip.is_file() else None,
        "target_wrong_pct": args.target_wrong,
    }
    models = {}
    for method, (x, err) in fit.items():
        models[method] = fit_trust(
            x,
            err,
            calibration=calibration[method],
            wrong_fs=args.wrong_fs,
            target_wrong=args.target_wrong,
            meta=meta,
        )
        _print_trust(method, models[method], err, calibration[method], args.wrong_fs)
        if models[method].max_risk == 0:
            log(f"warning: no threshold keeps {args.target_wrong} % or fewer wrong: {method} refuses all")
    print(f"written: {TrustGates(models).save(Path(args.out))}")
    return 0


def _print_trust(method: str, model, err, calibration, wrong_fs: float) -> None:
    """The fitted gate of ``method`` on its threshold half (``calibration``: features, errors)."""
    import numpy as np

    from datasets.trust_fit import gate_rates, risks

    cx, cerr = calibration
    risk = risks(model, cx, cerr)
    n_read, n_off = int(np.isfinite(err).sum()), int(np.sum(err > wrong_fs))
    print(
        f"\n{method}: fitted on {n_read} readings ({n_off} off by > {wrong_fs:g} %); "
        f"max_risk {model.max_risk:g} on the second half's {len(cerr)} gauges:"
    )
    print("| refuse risk above | unavailable | confidently wrong (> 5 % FS) |")
    print("|---|---|---|")
    for tau in sorted({0.05, 0.1, 0.15, 0.2, 0.3, 0.5, model.max_risk}) + [None]:
        un, wrong = gate_rates(risk, cerr, tau)
        print(f"| {'no gate' if tau is None else f'{tau:g}'} | {un:.1f} % | {wrong:.1f} % |")


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "geometry":
        from benchmarks.geometry import main as bench_geometry

        return bench_geometry(out_dir=Path(args.out), n=args.n, seed=args.seed)
    if args.what == "augment":
        from benchmarks.augment import main as bench_augment

        return bench_augment(n=args.n if args.n != 200 else 60, seed=args.seed)
    if args.what == "model":
        return _bench_model(args)
    if args.what == "scale":
        from benchmarks.scale import main as bench_scale

        detector, crop = _bench_model_files(args)
        real = Path(args.real) if args.real else None
        return bench_scale(
            detector_path=detector,
            crop_path=crop,
            n=args.n,
            seed=args.seed,
            real=real,
            numeral_ring=not args.no_numeral_ring,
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
            marks_at_peak=args.marks_at_peak,
            needle_strip=not args.no_needle_strip,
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
        return _bench_clone(args)
    raise UsageError(f"unknown benchmark {args.what!r}")


def _bench_model(args: argparse.Namespace) -> int:
    """``gauge bench model``: the detector(s) and the reader's modes (benchmarks/model.py)."""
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


def _bench_clone(args: argparse.Namespace) -> int:
    """``gauge bench clone``: onboarding a new gauge type from clones (benchmarks/clone.py)."""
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


def add_parsers(sub) -> None:
    """Add this module's subcommands to the ``gauge`` parser's ``sub``."""
    _add_synth(sub)
    _add_train(sub)
    _add_train_crop(sub)
    _add_train_needle(sub)
    _add_fit_trust(sub)
    _add_bench(sub)


def _add_synth(sub) -> None:
    """``gauge synth``."""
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


def _add_train(sub) -> None:
    """``gauge train``."""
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


def _add_train_crop(sub) -> None:
    """``gauge train-crop``."""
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
    tc.add_argument(
        "--eye-labels",
        metavar="FILE.jsonl",
        help="by-eye marks and pivots of the real photos (e.g. datasets/labels/real-needles-eye.jsonl): "
        "their start and end marks are then supervised",
    )
    tc.add_argument("--workers", type=int, default=2, help="processes rendering the pool beside the training")
    tc.add_argument("--real-fraction", type=float, default=0.25, help="share of each batch from real photos")
    tc.add_argument(
        "--detector",
        metavar="FILE.onnx",
        help="also cut the real photos about this stage-1 model's boxes (e.g. the bundled gauge-pose.onnx)",
    )
    tc.add_argument(
        "--init-from",
        metavar="FILE.pt",
        help="a new run starts from this checkpoint's weights (layers it lacks start fresh)",
    )
    tc.add_argument("--export", metavar="FILE.onnx", help="export the checkpoint to ONNX here")
    tc.add_argument("--status", default="preview", help="model status in the ONNX metadata")
    tc.set_defaults(func=_cmd_train_crop)


def _add_train_needle(sub) -> None:
    """``gauge train-needle``."""
    tn = sub.add_parser(
        "train-needle",
        help="train the needle strip, the third stage (train extra; resumable: datasets/needle_model.py)",
    )
    tn.add_argument("run", help="run folder (checkpoint last.pt); an existing one is resumed")
    tn.add_argument(
        "--synthetic",
        required=True,
        metavar="GLOB",
        help="the synthetic pool shards gauge train-crop rendered, e.g. 'runs/crop/v4/pool/syn-*.npz'",
    )
    tn.add_argument(
        "--real-pool", metavar="FILE.npz", help="its real pool, e.g. runs/crop/v4/pool/real-train-stage1.npz"
    )
    tn.add_argument("--minutes", type=float, default=32.0, help="wall time to train this call")
    tn.add_argument("--real-fraction", type=float, default=0.4, help="share of each batch from real photos")
    tn.add_argument("--init-from", metavar="FILE.pt", help="a new run starts from this checkpoint's weights")
    tn.add_argument("--export", metavar="FILE.onnx", help="export the checkpoint to ONNX here")
    tn.add_argument("--status", default="preview", help="model status in the ONNX metadata")
    tn.set_defaults(func=_cmd_train_needle)


def _add_fit_trust(sub) -> None:
    """``gauge fit-trust``."""
    ft = sub.add_parser(
        "fit-trust", help="fit the reliability gate on synthetic scenes (numpy; datasets/trust_fit.py)"
    )
    ft.add_argument("out", help="the gate's JSON (bundled: static/models/gauge-trust.json)")
    ft.add_argument(
        "--scenes", type=int, default=1600, help="training-style scenes (half fit, half threshold)"
    )
    ft.add_argument("--seed", type=int, default=50000, help="the first scene's seed")
    ft.add_argument("--wrong-fs", type=float, default=RISK_FS, help="the risk is of being off by more (% FS)")
    ft.add_argument(
        "--target-wrong",
        type=float,
        default=TARGET_WRONG,
        help="confidently wrong (% of gauges) the threshold allows",
    )
    ft.add_argument("--model", nargs=1, help="stage-1 detector (default: bundled)")
    ft.add_argument("--crop-model", help="crop keypoint model (default: bundled)")
    ft.add_argument("--needle-model", help="needle strip (default: bundled)")
    ft.set_defaults(func=_cmd_fit_trust)


def _add_bench(sub) -> None:
    """``gauge bench``."""
    bn = sub.add_parser("bench", help="benchmarks that print tables and write plots")
    bn.add_argument(
        "what",
        choices=["geometry", "model", "augment", "clone", "arch", "crop", "speed", "boxes", "click", "scale"],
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
    bn.add_argument(
        "--real",
        help="real-needles folder for 'model', 'crop' and 'scale' (e.g. ../shared/data/real-needles)",
    )
    bn.add_argument("--out", default="bench-out", help="folder for the plot and CSV")
    bn.add_argument(
        "--n", type=int, default=200, help="readings per row (geometry) or scenes per set (model)"
    )
    bn.add_argument("--seed", type=int, default=0)
    bn.add_argument(
        "--marks-at-peak",
        action="store_true",
        help="'crop': place the marks at their heatmaps' peaks (CropKeypointModel(marks_at_peak=True))",
    )
    bn.add_argument(
        "--no-needle-strip",
        action="store_true",
        help="'crop': read without the needle strip, the third stage (pipeline/strip.py)",
    )
    bn.add_argument(
        "--no-numeral-ring",
        action="store_true",
        help="'scale': read the numerals as the dial is photographed and upright only, not round the ring",
    )
    bn.add_argument("--weights", help="'clone': .pt weights to fine-tune (default: the bundled ones)")
    bn.add_argument("--types", type=int, default=3, help="'clone': new gauge types")
    bn.add_argument("--synthetic", type=int, default=150, help="'clone': generic scenes mixed in")
    bn.add_argument("--test", type=int, default=40, help="'clone': test photos per type")
    bn.add_argument("--epochs", type=int, default=8, help="'clone': fine-tune epochs")
    bn.set_defaults(func=_cmd_bench)
