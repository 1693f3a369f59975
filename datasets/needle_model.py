"""The needle strip model (the reader's third stage, :mod:`pipeline.strip`): its
training samples, network, training loop and ONNX export.  Needs the ``train``
extra (torch); the reader runs the export with onnxruntime only.

- **Input**: the strip about a needle as the crop model found it
  (:func:`pipeline.strip.strip_affine`, :data:`STRIP_SIZE_HW`, :data:`STRIP_EXTENT`),
  RGB / 255, NCHW float32.
- **Network**: plain 3 × 3 convolutions to stride 32 (widths 24, 48, 96, 128) and an
  FPN-style decoder back to stride 4; two heatmaps (centre, tip) whose soft-argmax
  gives the points in strip pixels.  0.47 M parameters.
- **Samples**: the crop model's pools (:mod:`datasets.crop_pool`: synthetic context
  crops with all five points, real ones with centre and tip).  Each step draws the
  needle the first stage would hand over: the true centre and tip each moved by a
  normal error (σ 5 % and 7 % of the needle length, 15 % of the samples 15 %; the
  crop model's median on the real development set is 5 / 6 %), the strip cut about
  them, mirrored across the needle half the time, coloured as the crop model's.
- **Loss**: L1 on both points (strip pixels / strip width × 10).
- **Resumable**: a checkpoint (weights, optimiser, step) every ``checkpoint_every``
  steps; :func:`train` continues from ``last.pt``.
"""

from __future__ import annotations

import glob
import json
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from pipeline.crop import crops_to_input, image_to_crop_xy
from pipeline.strip import STRIP_KIND, STRIP_OUTPUTS, strip_affine, strip_pixels

from .crop_model import resume_or_start, save_checkpoint
from .crop_pool import Pool, photometric

STRIP_SIZE_HW = (48, 84)
"""The strip's height (across the needle) and width (along it), pixels."""
STRIP_EXTENT = (0.35, 1.35, 0.5)
"""Needle lengths behind the centre, ahead of it, and each side (about 49 strip
pixels a needle length)."""
STRIDE = 4
"""Heatmap cell side, strip pixels."""
FIRST_PASS_ERROR = (0.05, 0.07, 0.15, 0.15)
"""The simulated first-stage error: σ of the centre and of the tip (needle lengths,
each along and across the needle), and the share of samples and the σ of a wide miss."""


def build_net():
    """The strip network (torch): (N, 3, H, W) RGB / 255 → (N, 2, 2) centre and tip in
    strip pixels."""
    import torch
    from torch import nn

    def block(cin, cout):
        return nn.Sequential(
            nn.Conv2d(cin, cout, 3, 2, 1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(True),
            nn.Conv2d(cout, cout, 3, 1, 1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(True),
        )

    class StripNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.e1 = nn.Sequential(nn.Conv2d(3, 24, 3, 2, 1, bias=False), nn.BatchNorm2d(24), nn.ReLU(True))
            self.e2, self.e3, self.e4 = block(24, 48), block(48, 96), block(96, 128)
            self.l2, self.l3, self.l4 = nn.Conv2d(48, 64, 1), nn.Conv2d(96, 64, 1), nn.Conv2d(128, 64, 1)
            self.head = nn.Sequential(
                nn.Conv2d(64, 64, 3, 1, 1, bias=False), nn.BatchNorm2d(64), nn.ReLU(True), nn.Conv2d(64, 2, 1)
            )

        def forward(self, x):
            x = x[:, [2, 1, 0]]  # trained on BGR channels
            f2 = self.e2(self.e1(x))
            f3 = self.e3(f2)
            f4 = self.e4(f3)
            p = nn.functional.interpolate(self.l4(f4), size=f3.shape[-2:]) + self.l3(f3)
            p = nn.functional.interpolate(p, size=f2.shape[-2:]) + self.l2(f2)
            hm = self.head(p)
            n, k, h, w = hm.shape
            prob = torch.softmax(hm.reshape(n, k, -1), -1).reshape(n, k, h, w)
            xs = torch.arange(w, dtype=x.dtype) * STRIDE + (STRIDE - 1) / 2
            ys = torch.arange(h, dtype=x.dtype) * STRIDE + (STRIDE - 1) / 2
            return torch.stack([(prob.sum(2) * xs).sum(-1), (prob.sum(3) * ys).sum(-1)], -1)

    return StripNet()


# -- samples ------------------------------------------------------------------------------------


def training_strip(
    image: np.ndarray,
    centre: np.ndarray,
    tip: np.ndarray,
    rng: np.random.Generator,
    size_hw: tuple[int, int] = STRIP_SIZE_HW,
    extent: tuple[float, float, float] = STRIP_EXTENT,
) -> tuple[np.ndarray, np.ndarray]:
    """One training strip (H, W, 3) uint8 BGR of the needle ``centre`` → ``tip`` (image
    pixels) as a first stage would hand it over, and the true points (2, 2) in it."""
    sc, st, wide_p, wide = FIRST_PASS_ERROR
    length = float(np.linalg.norm(tip - centre))
    u = (tip - centre) / length
    n = np.array([-u[1], u[0]])
    if rng.random() < wide_p:
        sc = st = wide
    c0 = centre + length * (rng.normal(0, sc) * u + rng.normal(0, sc) * n)
    t0 = tip + length * (rng.normal(0, st) * u + rng.normal(0, st) * n)
    if np.linalg.norm(t0 - c0) < 0.3 * length:
        t0 = tip
    A = strip_affine(c0, t0, size_hw=size_hw, extent=extent)
    x = strip_pixels(image, A, size_hw)
    target = image_to_crop_xy(A, np.stack([centre, tip]))
    if rng.random() < 0.5:  # mirrored across the needle: a gauge seen from behind its glass
        x = x[::-1].copy()
        target[:, 1] = size_hw[0] - 1 - target[:, 1]
    return photometric(x, rng), target


def _labelled_needles(pool: Pool) -> Pool:
    ok = (pool.labelled[:, 3] > 0) & (pool.labelled[:, 4] > 0)
    ok &= np.linalg.norm(pool.keypoints[:, 4] - pool.keypoints[:, 3], axis=1) >= 4
    return Pool(**{k: getattr(pool, k)[ok] for k in Pool.__dataclass_fields__})


def _batch(pools: tuple[Pool, Pool | None], seed: int, size: int, real_fraction: float, geometry: tuple):
    rng = np.random.default_rng(seed)
    xs, ys = [], []
    for _ in range(size):
        pool = pools[1] if pools[1] is not None and rng.random() < real_fraction else pools[0]
        i = int(rng.integers(len(pool)))
        x, y = training_strip(pool.images[i], pool.keypoints[i, 3], pool.keypoints[i, 4], rng, *geometry)
        xs.append(x)
        ys.append(y)
    return crops_to_input(np.stack(xs)), np.stack(ys).astype(np.float32)


# -- training -----------------------------------------------------------------------------------


def train(
    out: Path,
    *,
    synthetic: str,
    real: Path | None,
    minutes: float,
    batch: int = 32,
    lr: float = 2e-3,
    real_fraction: float = 0.4,
    checkpoint_every: int = 200,
    threads: int = 2,
    seed: int = 0,
    size_hw: tuple[int, int] = STRIP_SIZE_HW,
    extent: tuple[float, float, float] = STRIP_EXTENT,
    init_from: Path | None = None,
    log=print,
) -> Path:
    """Train (or resume from ``out/last.pt``) for ``minutes`` of wall time on the pool
    shards matching the glob ``synthetic`` and the real pool ``real`` (.npz,
    :class:`~datasets.crop_pool.Pool`; e.g. those ``gauge train-crop`` rendered);
    returns the checkpoint.  The strip's geometry (``size_hw``, ``extent``) is kept in
    the checkpoint; a new run may start from the weights of ``init_from``.  AdamW, a
    cosine schedule over this call's minutes plus the time already trained; the
    next batch is cut in a thread while the network trains on this one."""
    import torch

    torch.set_num_threads(threads)
    out.mkdir(parents=True, exist_ok=True)
    shards = sorted(Path(p) for p in glob.glob(synthetic))
    if not shards:
        raise FileNotFoundError(f"no synthetic pool shard matches {synthetic}")
    pools = (
        _labelled_needles(Pool.concat([Pool.load(p) for p in shards])),
        _labelled_needles(Pool.load(real)) if real is not None else None,
    )
    log(f"needles: {len(pools[0])} synthetic, {0 if pools[1] is None else len(pools[1])} real")
    net = build_net()
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    ckpt = out / "last.pt"
    step, history, trained_s, saved = resume_or_start(net, opt, ckpt, init_from, log, strict=True)
    geometry = (tuple(saved.get("size_hw", size_hw)), tuple(saved.get("extent", extent)))
    size_hw = geometry[0]
    budget_s = trained_s + minutes * 60
    ex = ThreadPoolExecutor(1)
    nxt = ex.submit(_batch, pools, seed + step, batch, real_fraction, geometry)
    t0 = time.perf_counter()
    net.train()
    try:
        while time.perf_counter() - t0 < minutes * 60:
            x, y = (torch.from_numpy(a) for a in nxt.result())
            nxt = ex.submit(_batch, pools, seed + step + 1, batch, real_fraction, geometry)
            done = min((trained_s + time.perf_counter() - t0) / budget_s, 1.0)
            for g in opt.param_groups:
                g["lr"] = lr * 0.5 * (1 + np.cos(np.pi * done))
            loss = (net(x) - y).abs().sum(-1).mean() / size_hw[1] * 10
            opt.zero_grad()
            loss.backward()
            opt.step()
            step += 1
            history.append(loss.item() / 10 * size_hw[1] / 2)
            if step % checkpoint_every == 0:
                _save(ckpt, net, opt, step, history, trained_s + time.perf_counter() - t0, geometry)
                log(
                    f"step {step} ({done * 100:.0f} % of the schedule): mean point error "
                    f"{np.mean(history[-checkpoint_every:]):.2f} strip px (L1, x + y)"
                )
    finally:
        ex.shutdown(cancel_futures=True)
    _save(ckpt, net, opt, step, history, trained_s + time.perf_counter() - t0, geometry)
    return ckpt


def _save(path: Path, net, opt, step: int, history: list, seconds: float, geometry: tuple) -> None:
    save_checkpoint(
        path, net, opt, step, history, seconds, size_hw=list(geometry[0]), extent=list(geometry[1])
    )


def export_onnx(checkpoint: Path, dest: Path, *, status: str = "preview") -> Path:
    """The network as ONNX opset 17 at ``dest`` with the metadata the reader checks
    (:class:`pipeline.strip.NeedleStripModel`)."""
    import onnx
    import torch

    state = torch.load(checkpoint, weights_only=False)
    net = build_net()
    net.load_state_dict(state["model"])
    net.eval()
    size_hw, extent = state.get("size_hw", STRIP_SIZE_HW), state.get("extent", STRIP_EXTENT)
    dest.parent.mkdir(parents=True, exist_ok=True)
    torch.onnx.export(
        net,
        (torch.zeros(1, 3, *size_hw),),
        str(dest),
        input_names=["strips"],
        output_names=list(STRIP_OUTPUTS),
        dynamic_axes={"strips": {0: "n"}, STRIP_OUTPUTS[0]: {0: "n"}},
        opset_version=17,
        dynamo=False,
    )
    m = onnx.load(str(dest))
    meta = {
        "gauge_reader_kind": STRIP_KIND,
        "strip_size_hw": json.dumps(list(size_hw)),
        "strip_extent": json.dumps(list(extent)),
        "normalisation": "RGB, /255",
        "points": json.dumps(["center", "tip"]),
        "gauge_reader_status": status,
        "step": str(state["step"]),
    }
    del m.metadata_props[:]
    for k, v in meta.items():
        m.metadata_props.add(key=k, value=v)
    onnx.save(m, str(dest))
    return dest
