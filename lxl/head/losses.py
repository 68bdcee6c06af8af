"""CenterPoint losses: Gaussian focal loss on the heatmap and weighted L1 on the regression code.

CenterPoint (Yin et al., CVPR 2021) / CornerNet focal loss as configured in LXL (mmdet
``GaussianFocalLoss(alpha=2, gamma=4)`` with ``avg_factor = max(num_pos, 1)``, and ``L1Loss(loss_weight=0.25)``
normalised by ``num_objs + 1e-4``; ``docs/model.md`` §7.3). Everything is computed in fp32;
callers under autocast pass their half-precision predictions and get fp32 losses.

Shapes: heatmap logits and targets (B, C, Y, X); regression maps (B, 8, Y, X); targets (B, M, 8) with
slot indices (B, M) and masks (B, M).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from lxl.head.coder import gather_cells


def clip_sigmoid(logits: Tensor, eps: float = 1e-4) -> Tensor:
    """``clamp(sigmoid(logits), eps, 1 - eps)`` in fp32 (mmdet3d ``clip_sigmoid``)."""
    return logits.float().sigmoid().clamp(min=eps, max=1 - eps)


def gaussian_focal_loss(pred: Tensor, target: Tensor, alpha: float = 2.0, gamma: float = 4.0,
                        eps: float = 1e-12) -> Tensor:
    """Element-wise Gaussian focal loss (CornerNet; mmdet ``gaussian_focal_loss``).

    ``pos = -log(p + eps) (1 - p)^alpha`` where ``target == 1``;
    ``neg = -log(1 - p + eps) p^alpha (1 - target)^gamma`` everywhere (0 at the peaks).

    Args:
        pred: (...) probabilities.
        target: (...) Gaussian targets in [0, 1].
        alpha: the focusing exponent on the prediction.
        gamma: the exponent of the Gaussian-distance penalty reduction.
        eps: log guard.

    Returns:
        (...) the loss, not reduced.
    """
    pos = -(pred + eps).log() * (1 - pred).pow(alpha) * target.eq(1)
    neg = -(1 - pred + eps).log() * pred.pow(alpha) * (1 - target).pow(gamma)
    return pos + neg


def heatmap_loss(logits: Tensor, target: Tensor) -> Tensor:
    """Focal loss of one task's heatmap, summed and divided by ``max(num_pos, 1)``.

    Args:
        logits: (B, C, Y, X) raw heatmap logits.
        target: (B, C, Y, X) Gaussian targets; ``num_pos`` counts the entries equal to 1 over the batch.

    Returns:
        () fp32 scalar.
    """
    pred = clip_sigmoid(logits)
    target = target.float()
    num_pos = float(target.eq(1).sum())
    return gaussian_focal_loss(pred, target).sum() / max(num_pos, 1.0)


def bbox_l1_loss(regression: Tensor, anno_box: Tensor, ind: Tensor, mask: Tensor,
                 code_weights: Sequence[float] | Tensor, loss_weight: float = 0.25) -> Tensor:
    """Weighted L1 between the regression maps at the object cells and the target codes.

    ``loss_weight * sum(|pred - target| * mask * isfinite(target) * code_weights) / (num_objs + 1e-4)`` with
    ``num_objs = mask.sum()`` over the batch (mmdet3d uses ``isnan``; non-finite targets are zeroed here so
    a bad slot cannot poison the sum).

    Args:
        regression: (B, 8, Y, X) predicted code maps.
        anno_box: (B, M, 8) target codes.
        ind: (B, M) flat cell indices ``y * X + x``.
        mask: (B, M) bool/0-1 slot validity.
        code_weights: (8,) per-channel weights.
        loss_weight: overall factor.

    Returns:
        () fp32 scalar.
    """
    pred = gather_cells(regression.float(), ind)  # (B, M, 8)
    target = anno_box.float()
    finite = torch.isfinite(target)
    cw = torch.as_tensor(code_weights, dtype=torch.float32, device=pred.device)
    weights = mask.float()[..., None] * finite.float() * cw  # (B, M, 1) * (B, M, 8) * (8,) -> (B, M, 8)
    target = torch.where(finite, target, torch.zeros_like(target))
    num = mask.float().sum()
    return loss_weight * ((pred - target).abs() * weights).sum() / (num + 1e-4)
