"""The crop keypoint model's network and loss (torch, the ``train`` extra).

:func:`build_net`: plain 3 x 3 convolutions down to stride 32 and an FPN-style
decoder back to stride ``STRIDE``, one heatmap per keypoint; :func:`soft_argmax`
(integral regression) gives sub-pixel coordinates and the heatmap's spread, and a
small head on the pooled features a visibility logit per keypoint, and a second
head on the stride-4 features the needle's mask (one logit a cell).
:func:`loss_terms`: L1 on the coordinates, a cross-entropy to a small Gaussian at
the target (keeps the heatmaps unimodal), the visibility's BCE;
:func:`mask_loss`: the needle mask's BCE against the needle's area in each cell.
"""

from __future__ import annotations

from pipeline.schema import KEYPOINT_NAMES

CROP_SIZE = 192
"""The model's input side, crop pixels."""
STRIDE = 4
"""Heatmap cell side, crop pixels."""
HEATMAP_SIGMA = 1.0
"""Target Gaussian of the heatmap term, in heatmap cells."""


def build_net(width: tuple[int, ...] = (24, 48, 96, 160, 224), fpn: int = 64):
    import torch
    from torch import nn

    def block(cin, cout, stride):
        return nn.Sequential(
            nn.Conv2d(cin, cout, 3, stride, 1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
            nn.Conv2d(cout, cout, 3, 1, 1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
        )

    class CropNet(nn.Module):
        """Stride-32 encoder, FPN decoder to stride 4, soft-argmax heatmaps."""

        def __init__(self) -> None:
            super().__init__()
            self.stages = nn.ModuleList()
            cin = 3
            for i, c in enumerate(width):  # strides 2, 4, 8, 16, 32
                if i == 0:  # one convolution at stride 2: the costliest resolution
                    self.stages.append(
                        nn.Sequential(
                            nn.Conv2d(cin, c, 3, 2, 1, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True)
                        )
                    )
                else:
                    self.stages.append(block(cin, c, 2))
                cin = c
            self.lateral = nn.ModuleList([nn.Conv2d(c, fpn, 1) for c in width[1:]])
            self.head = nn.Sequential(
                nn.Conv2d(fpn, fpn, 3, 1, 1, bias=False),
                nn.BatchNorm2d(fpn),
                nn.ReLU(inplace=True),
                nn.Conv2d(fpn, len(KEYPOINT_NAMES), 1),
            )
            self.vis = nn.Linear(width[-1], len(KEYPOINT_NAMES))
            self.mask = nn.Sequential(
                nn.Conv2d(fpn, fpn, 3, 1, 1, bias=False),
                nn.BatchNorm2d(fpn),
                nn.ReLU(inplace=True),
                nn.Conv2d(fpn, 1, 1),
            )

        def forward(self, x):
            feats = []
            for s in self.stages:
                x = s(x)
                feats.append(x)
            # feats[1] is stride 4 ... feats[4] stride 32
            y = self.lateral[-1](feats[-1])
            for lat, f in zip(reversed(self.lateral[:-1]), reversed(feats[1:-1]), strict=True):
                y = nn.functional.interpolate(y, size=f.shape[-2:], mode="nearest") + lat(f)
            logits = self.head(y)
            vis = self.vis(feats[-1].mean(dim=(2, 3)))
            return logits, vis, self.mask(y)[:, 0]

    class Decoded(nn.Module):
        """The exported graph: crop pixels (N, 5, 2), spread (N, 5) crop px, visibility
        (N, 5), the needle mask's probability (N, h, w) on the stride-4 grid, and each
        keypoint's heatmap as probabilities (N, 5, h, w): the reader places the marks
        from them (:func:`pipeline.crop.marks_from_heatmaps`)."""

        def __init__(self, net) -> None:
            super().__init__()
            self.net = net

        def forward(self, x):
            logits, vis, mask = self.net(x)
            xy, spread = soft_argmax(logits)
            n, k, h, w = logits.shape
            heat = torch.softmax(logits.reshape(n, k, h * w), dim=-1).reshape(n, k, h, w)
            return xy, spread, torch.sigmoid(vis), torch.sigmoid(mask), heat

    return CropNet(), Decoded


def soft_argmax(logits):
    """Expected (x, y) crop pixels (N, K, 2) and spread (N, K) of the softmax over each
    heatmap (N, K, h, w): cell (i, j) is crop pixel ``STRIDE * j + (STRIDE - 1) / 2``."""
    import torch

    n, k, h, w = logits.shape
    p = torch.softmax(logits.reshape(n, k, h * w), dim=-1).reshape(n, k, h, w)
    xs = torch.arange(w, dtype=logits.dtype, device=logits.device) * STRIDE + (STRIDE - 1) / 2
    ys = torch.arange(h, dtype=logits.dtype, device=logits.device) * STRIDE + (STRIDE - 1) / 2
    px, py = p.sum(dim=2), p.sum(dim=3)  # (n, k, w), (n, k, h)
    ex, ey = (px * xs).sum(-1), (py * ys).sum(-1)
    vx = (px * xs * xs).sum(-1) - ex * ex
    vy = (py * ys * ys).sum(-1) - ey * ey
    spread = torch.sqrt(torch.clamp(vx + vy, min=1e-6))
    return torch.stack([ex, ey], dim=-1), spread


def _gaussian_targets(kp_px, h: int, w: int):
    import torch

    xs = torch.arange(w, dtype=torch.float32) * STRIDE + (STRIDE - 1) / 2
    ys = torch.arange(h, dtype=torch.float32) * STRIDE + (STRIDE - 1) / 2
    s = HEATMAP_SIGMA * STRIDE
    gx = torch.exp(-((xs[None, None, :] - kp_px[..., 0:1]) ** 2) / (2 * s * s))
    gy = torch.exp(-((ys[None, None, :] - kp_px[..., 1:2]) ** 2) / (2 * s * s))
    g = gy[..., :, None] * gx[..., None, :]
    return g / g.sum(dim=(-1, -2), keepdim=True).clamp(min=1e-12)


def loss_terms(logits, vis_logits, kp_px, mask, visible):
    """(coordinate L1, heatmap cross-entropy, visibility BCE) for a batch."""
    import torch

    xy, _ = soft_argmax(logits)
    m = mask[..., None]
    denom = mask.sum().clamp(min=1.0)
    l1 = (torch.abs(xy - kp_px) * m).sum() / denom / CROP_SIZE
    n, k, h, w = logits.shape
    logp = torch.log_softmax(logits.reshape(n, k, -1), dim=-1)
    tgt = _gaussian_targets(kp_px, h, w).reshape(n, k, -1)
    ce = (-(tgt * logp).sum(-1) * mask).sum() / denom
    known = visible >= 0
    bce = torch.nn.functional.binary_cross_entropy_with_logits(
        vis_logits[known], visible[known].clamp(min=0), reduction="mean"
    )
    return l1, ce, bce


MASK_POS_WEIGHT = 4.0
"""Weight of the needle's cells in the mask's BCE (the needle covers a few % of the crop)."""


def mask_loss(mask_logits, target, known):
    """The needle mask's BCE against ``target`` (N, h, w), the needle's area in each
    cell, over the crops where the needle is ``known`` (N,)."""
    import torch

    if not bool(known.any()):
        return mask_logits.sum() * 0.0
    pos = torch.tensor(MASK_POS_WEIGHT, dtype=mask_logits.dtype)
    return torch.nn.functional.binary_cross_entropy_with_logits(
        mask_logits[known > 0], target[known > 0], pos_weight=pos, reduction="mean"
    )
