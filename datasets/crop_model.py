"""The second-stage crop keypoint model: its training data, network, training loop
and ONNX export.  Needs the ``train`` extra (torch); the reader runs the export
with onnxruntime only (:class:`pipeline.detector.CropKeypointModel`).

- **Input**: a square crop of one detection (:func:`pipeline.crop.crop_affine`,
  the box's longer side times ``1 + 2 * CROP_MARGIN``) at ``CROP_SIZE`` px, RGB,
  /255, NCHW float32.
- **Network** (:mod:`datasets.crop_net`, ``CropNet``): plain 3 × 3 convolutions down to stride 32 and
  an FPN-style decoder back to stride 4, one heatmap per keypoint; a soft-argmax
  (integral regression) gives sub-pixel coordinates, the heatmap's spread (its
  standard deviation in crop pixels) a measured sharpness, and a small head on the
  pooled features a visibility logit per keypoint.  Plain convolutions, because
  depthwise ones measured 4 × slower per sample on these CPUs
  (``../shared/notes/crop-model.md``).
- **Loss**: L1 on the coordinates of labelled keypoints (fractions of the crop),
  plus a cross-entropy between each heatmap and a small Gaussian at the target
  (keeps the heatmaps unimodal, so the spread means something), plus the
  visibility's binary cross-entropy where it is known.
- **Data**: :mod:`datasets.crop_pool` (pools of context crops, the jittered and
  coloured crops cut from them each step).
- **Resumable**: a checkpoint (weights, optimiser, step, pools' names) after every
  ``checkpoint_every`` steps; :func:`train` continues from ``last.pt``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np

from pipeline.crop import crops_to_input
from pipeline.detector import CROP_OUTPUTS
from pipeline.schema import KEYPOINT_NAMES

from .crop_net import CROP_SIZE, STRIDE, build_net, loss_terms, mask_loss
from .crop_pool import (
    CROP_MARGIN,
    REAL_JITTER,
    SYNTHETIC_JITTER,
    Pool,
    jittered_crop,
    needle_mask_target,
    photometric,
    real_pool,
    synthetic_pool,
)
from .eye_labels import load_eye_labels

# -- training -----------------------------------------------------------------------------------


def _batch(pools, rng, batch: int, real_fraction: float):
    syn, real = pools
    imgs, kps, masks, vis, needles, needle_known = [], [], [], [], [], []
    for _ in range(batch):
        use_real = real is not None and len(real) and rng.random() < real_fraction
        pool = real if use_real else syn
        jitter = REAL_JITTER if use_real else SYNTHETIC_JITTER
        i = int(rng.integers(0, len(pool)))
        img, kp, mask, quad = jittered_crop(pool, i, rng, jitter)
        imgs.append(photometric(img, rng))
        kps.append(kp)
        masks.append(mask)
        # Visibility is known for synthetic points (inside the image or not); for
        # real ones only where labelled.
        v = np.where(pool.labelled[i] > 0, pool.visible[i] * (mask > 0), -1.0)
        vis.append(v)
        needles.append(needle_mask_target(quad))
        # A needle is known where its tip is labelled (a tip outside the crop or
        # hidden leaves the mask unsupervised rather than taught "no needle").
        needle_known.append(float(mask[4] > 0 and pool.visible[i][4] > 0))
    return (
        crops_to_input(np.stack(imgs)),
        np.stack(kps),
        np.stack(masks),
        np.stack(vis),
        np.stack(needles),
        np.array(needle_known),
    )


def _load_shards(paths: list[Path]) -> Pool:
    return Pool.concat([Pool.load(p) for p in paths])


def _produce(
    shards: list[Path], real: Path | None, seed: int, batch: int, real_fraction: float, queue
) -> None:
    """Worker body: load the pools, then cut and colour batches into ``queue`` until killed."""
    cv2.setNumThreads(1)
    pools = (_load_shards(shards), Pool.load(real) if real is not None else None)
    queue.put(("pool", len(pools[0]), 0 if pools[1] is None else len(pools[1])))
    rng = np.random.default_rng(seed)
    while True:
        queue.put(_batch(pools, rng, batch, real_fraction))


class BatchProducer:
    """Cuts batches in a process of its own while the network trains on the previous
    ones: jitter, colour and JPEG of a batch took 0.25 s beside a 0.94 s step here
    (2 cores), a fifth of every step when done in line.  Spawned, not forked, and it
    loads the pools itself: a process forked after OpenCV's (or onnxruntime's)
    thread pool ran hung on its first OpenCV call (measured twice here)."""

    def __init__(
        self,
        shards: list[Path],
        real: Path | None,
        seed: int,
        batch: int,
        real_fraction: float,
        depth: int = 3,
    ) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self.queue = ctx.Queue(maxsize=depth)
        self.proc = ctx.Process(
            target=_produce, args=(list(shards), real, seed, batch, real_fraction, self.queue), daemon=True
        )
        self.proc.start()
        _, self.synthetic, self.real = self.next()
        """Crops in the synthetic and real pools."""

    def next(self, timeout_s: float = 1200.0):
        """The next batch; raises RuntimeError when the process has died (or stalls)."""
        import queue

        t0 = time.perf_counter()
        while time.perf_counter() - t0 < timeout_s:
            try:
                return self.queue.get(timeout=5)
            except queue.Empty:
                if not self.proc.is_alive():
                    raise RuntimeError(f"the batch process died (exit code {self.proc.exitcode})") from None
        raise RuntimeError(f"no batch from the batch process in {timeout_s:.0f} s")

    def close(self) -> None:
        self.proc.kill()
        self.proc.join()


def resume_or_start(
    net, opt, ckpt: Path, init_from: Path | None, log, *, strict: bool = False
) -> tuple[int, list, float, dict]:
    """Resume ``net`` and ``opt`` from ``ckpt`` if it exists, else start ``net`` from the
    weights of ``init_from`` (with ``strict`` False the layers it lacks start fresh);
    (step, history, seconds trained, the checkpoint's other entries).  Also the
    needle strip's training (:mod:`datasets.needle_model`)."""
    import torch

    if ckpt.is_file():
        state = torch.load(ckpt, weights_only=False)
        net.load_state_dict(state.pop("model"))
        opt.load_state_dict(state.pop("optimizer"))
        step, history, trained_s = state.pop("step"), state.pop("history", []), state.pop("seconds", 0.0)
        log(f"resumed at step {step} ({trained_s / 60:.0f} min trained)")
        return step, history, trained_s, state
    if init_from is not None:
        missing, unexpected = net.load_state_dict(
            torch.load(init_from, weights_only=False)["model"], strict=strict
        )
        if unexpected:
            raise ValueError(f"{init_from}: weights this network does not have: {unexpected}")
        fresh = ", ".join(sorted({m.split(".")[0] for m in missing})) or "none"
        log(f"started from the weights of {init_from} (fresh: {fresh})")
    return 0, [], 0.0, {}


def train(
    out: Path,
    *,
    synthetic: list[Path] | str,
    real: Path | None,
    minutes: float,
    batch: int = 32,
    lr: float = 2e-3,
    real_fraction: float = 0.25,
    checkpoint_every: int = 200,
    threads: int = 2,
    seed: int = 0,
    init_from: Path | None = None,
    log=print,
) -> Path:
    """Train (or resume from ``out/last.pt``) for ``minutes`` of wall time on the pools
    ``synthetic`` and ``real`` (.npz, :class:`Pool`); returns the checkpoint path.
    A new run may start from the weights of ``init_from`` (a checkpoint of an earlier
    run; the layers it lacks start fresh, with a fresh optimiser).
    ``synthetic`` may be a glob pattern: shards that appear while training (rendered
    by another process) join the pool every ``checkpoint_every`` steps.  AdamW with a
    cosine schedule over wall time (the pace changes while shards are rendered
    beside the training): over this call's minutes plus the time already trained."""
    import glob

    import torch

    torch.set_num_threads(threads)
    out.mkdir(parents=True, exist_ok=True)

    def shard_paths() -> list[Path]:
        if isinstance(synthetic, str):
            return sorted(Path(p) for p in glob.glob(synthetic))
        return list(synthetic)

    while not shard_paths():
        log(f"waiting for a synthetic pool shard ({synthetic})")
        time.sleep(30)
    shards = shard_paths()
    net, _ = build_net()
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    ckpt = out / "last.pt"
    step, history, trained_s, _ = resume_or_start(net, opt, ckpt, init_from, log)
    budget_s = trained_s + minutes * 60
    # channels_last: 0.94 against 1.06 s a step of 32 crops on these CPUs
    # (torch.compile measured no faster, after 70 s of compiling).
    net = net.to(memory_format=torch.channels_last)
    producer = BatchProducer(shards, real, seed + step, batch, real_fraction)
    log(f"synthetic pool: {producer.synthetic} crops from {len(shards)} shard(s); real {producer.real}")
    t0 = time.perf_counter()
    seen0 = step
    net.train()
    try:
        while time.perf_counter() - t0 < minutes * 60:
            done = (trained_s + time.perf_counter() - t0) / budget_s
            for g in opt.param_groups:
                warm = min(1.0, (step + 1) / 200)
                g["lr"] = lr * warm * 0.5 * (1 + np.cos(np.pi * min(done, 1.0)))
            step += 1
            history.append([step, *_train_step(net, opt, producer.next())])
            if step % checkpoint_every == 0:
                save_checkpoint(ckpt, net, opt, step, history, trained_s + time.perf_counter() - t0)
                if shard_paths() != shards:
                    shards = shard_paths()
                    producer.close()
                    producer = BatchProducer(shards, real, seed + step, batch, real_fraction)
                    log(f"synthetic pool: {producer.synthetic} crops from {len(shards)} shard(s)")
                recent = np.array(history[-checkpoint_every:])
                log(
                    f"step {step} ({done * 100:.0f} % of the schedule): coordinate error "
                    f"{recent[:, 1].mean():.2f} crop px, heatmap CE {recent[:, 2].mean():.3f}, "
                    f"needle mask BCE {recent[:, -1].mean():.3f}, "
                    f"{(step - seen0) * batch / (time.perf_counter() - t0):.1f} crops/s"
                )
    finally:
        producer.close()
    save_checkpoint(ckpt, net, opt, step, history, trained_s + time.perf_counter() - t0)
    return ckpt


MASK_WEIGHT = 1.0
"""The needle mask's BCE in the training loss, beside 10 x the coordinates' L1 (crop
fractions) and 0.1 x the heatmap cross-entropy."""


def _train_step(net, opt, arrays) -> list[float]:
    """One optimiser step on a batch (crops, keypoints, their mask, visibility, needle
    targets, where the needle is known); the coordinate error (crop px), heatmap CE,
    visibility BCE and needle mask BCE of the batch."""
    import torch

    x, kp, mask, vis, needle, needle_known = (torch.from_numpy(a).float() for a in arrays)
    x = x.contiguous(memory_format=torch.channels_last)
    logits, vis_logits, mask_logits = net(x)
    l1, ce, bce = loss_terms(logits, vis_logits, kp, mask, vis)
    lm = mask_loss(mask_logits, needle, needle_known)
    loss = l1 * 10 + ce * 0.1 + bce * 0.1 + lm * MASK_WEIGHT
    opt.zero_grad()
    loss.backward()
    opt.step()
    return [l1.item() * CROP_SIZE, ce.item(), bce.item(), lm.item()]


def save_checkpoint(path: Path, net, opt, step: int, history: list, seconds: float, **extra) -> None:
    """Write the checkpoint :func:`resume_or_start` reads (weights, optimiser, step,
    history, seconds trained, and ``extra`` entries), atomically."""
    import torch

    tmp = path.with_suffix(".tmp")
    state = {
        "model": net.state_dict(),
        "optimizer": opt.state_dict(),
        "step": step,
        "history": history,
        "seconds": seconds,
        **extra,
    }
    torch.save(state, tmp)
    tmp.replace(path)


def load_decoded(checkpoint: Path | dict):
    """The exported graph of a checkpoint's network (eval mode): crop pixels, spread,
    visibility, as the ONNX file gives them.  ``checkpoint``: its path, or its loaded state."""
    import torch

    state = checkpoint if isinstance(checkpoint, dict) else torch.load(checkpoint, weights_only=False)
    net, Decoded = build_net()
    net.load_state_dict(state["model"])
    return Decoded(net.eval()).eval()


def export_onnx(checkpoint: Path, dest: Path, *, status: str = "preview") -> Path:
    """The decoded network (crop pixels, spread, visibility, needle mask, heatmaps) as ONNX
    opset 17 at ``dest``, with the metadata the reader checks
    (:class:`pipeline.detector.CropKeypointModel`)."""
    import onnx
    import torch

    state = torch.load(checkpoint, weights_only=False)
    model = load_decoded(state)
    dest.parent.mkdir(parents=True, exist_ok=True)
    x = torch.zeros(1, 3, CROP_SIZE, CROP_SIZE)
    torch.onnx.export(
        model,
        (x,),
        str(dest),
        input_names=["crops"],
        output_names=list(CROP_OUTPUTS),
        dynamic_axes={"crops": {0: "n"}, **{k: {0: "n"} for k in CROP_OUTPUTS}},
        opset_version=17,
        dynamo=False,
    )
    m = onnx.load(str(dest))
    meta = {
        "gauge_reader_kind": "crop_keypoints",
        "input_size": str(CROP_SIZE),
        "crop_margin": str(CROP_MARGIN),
        "normalisation": "RGB, /255",
        "keypoint_names": json.dumps(list(KEYPOINT_NAMES)),
        "gauge_reader_status": status,
        "step": str(state["step"]),
        "needle_mask_stride": str(STRIDE),
        "heatmap_stride": str(STRIDE),
    }
    del m.metadata_props[:]
    for k, v in meta.items():
        m.metadata_props.add(key=k, value=v)
    onnx.save(m, str(dest))
    return dest


# -- the whole recipe (gauge train-crop) ---------------------------------------------------------


def render_shards(out: Path, seeds: range, *, shard: int = 400) -> None:
    """Render the synthetic pool of ``seeds`` into shards ``out/syn-<first seed>.npz`` of
    ``shard`` scenes each; shards already there are kept (resumable)."""
    for a in range(seeds.start, seeds.stop, shard):
        path = out / f"syn-{a}.npz"
        if not path.exists():
            synthetic_pool(range(a, min(a + shard, seeds.stop))).save(path)


def run(
    run_dir: Path,
    *,
    minutes: float,
    scenes: int,
    seed: int,
    real: Path | None,
    workers: int = 2,
    shard: int = 400,
    real_fraction: float = 0.25,
    detector: Path | None = None,
    init_from: Path | None = None,
    eye_labels: Path | None = None,
    log=print,
) -> Path:
    """The recipe of the bundled crop model: ``workers`` processes render the synthetic
    pool (``scenes`` scenes from seed ``seed``, in shards) while the training takes the
    shards as they appear; the real pool is built from ``real``'s ``train`` splits
    (with ``detector``, also on its boxes: :func:`real_pool`), ``real_fraction`` of
    each batch; a new run may start from ``init_from``'s weights.  With
    ``eye_labels`` (:mod:`datasets.eye_labels`) the real photos' start and end marks
    and pivots by eye join the real pool.  Resumes where a previous call stopped.
    Returns the checkpoint."""
    import multiprocessing as mp

    pool_dir = run_dir / "pool"
    pool_dir.mkdir(parents=True, exist_ok=True)
    real_path = None
    if real is not None:
        name = "real-train" + ("" if detector is None else "-stage1") + ("" if eye_labels is None else "-eye")
        real_path = pool_dir / f"{name}.npz"
        if not real_path.exists():
            eye = None if eye_labels is None else load_eye_labels(real, eye_labels)
            real_pool(real, "train", detector=detector, eye=eye).save(real_path)
    per = -(-scenes // workers)
    procs = [
        mp.get_context("spawn").Process(
            target=render_shards,
            args=(pool_dir, range(seed + k * per, min(seed + (k + 1) * per, seed + scenes))),
            kwargs={"shard": shard},
            daemon=True,
        )
        for k in range(workers)
    ]
    for pr in procs:
        pr.start()
    try:
        return train(
            run_dir,
            synthetic=str(pool_dir / "syn-*.npz"),
            real=real_path,
            minutes=minutes,
            real_fraction=real_fraction,
            init_from=init_from,
            log=log,
        )
    finally:
        for pr in procs:
            if pr.is_alive():
                pr.terminate()
