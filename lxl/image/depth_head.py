"""Per-level depth distribution head and the shared image projection of LXL's image branch.

LXL (Sec. III-C "depth-based sampling"; ``docs/model.md`` §1 and §3) projects the three PAFPN maps with ONE
shared 1x1 conv (``input_proj``, 128 -> C_I = 384) and predicts, per level, a categorical depth distribution over
D = 60 one-metre bins with a 1x1 conv followed by a softmax over the bins (``DepthHead``). The view transforms weight
the sampled image features by these probabilities; the depth-supervised plugin also needs the logits.

Shapes: L x (B, C, h_l, w_l) -> L x (B, D, h_l, w_l) logits and probabilities (B may be B*N cameras).
"""

from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor, nn


class DepthOutput(NamedTuple):
    """Depth predictions of :class:`DepthHead`, one entry per level (finest first); unpacks as ``probs, logits``.

    Attributes:
        probs: L x (B, D, h_l, w_l) float32 ``softmax(logits, dim=1)``; sums to 1 over D.
        logits: L x (B, D, h_l, w_l) float32 pre-softmax scores.
    """

    probs: tuple[Tensor, ...]
    logits: tuple[Tensor, ...]


class DepthHead(nn.Module):
    """One 1x1 Conv2d (with bias) per level to D depth bins, then a softmax over the bins.

    The softmax is computed in float32 even under autocast (the logits are cast to float first), so that small
    probabilities of far bins are not flushed to zero in bf16/fp16.

    Args:
        in_channels: C of every input level (C_I, 384 in LXL).
        depth_bins: D (``grid.depth_bins``, 60 in LXL).
        num_levels: L, the number of input levels (the encoder's strides, 3 in LXL).
    """

    def __init__(self, in_channels: int, depth_bins: int, num_levels: int) -> None:
        super().__init__()
        self.in_channels = int(in_channels)
        self.depth_bins = int(depth_bins)
        self.num_levels = int(num_levels)
        self.convs = nn.ModuleList(nn.Conv2d(self.in_channels, self.depth_bins, 1) for _ in range(self.num_levels))

    def forward(self, feats: Sequence[Tensor]) -> DepthOutput:
        """Depth distribution per level.

        Args:
            feats: L maps (B, in_channels, h_l, w_l).

        Returns:
            :class:`DepthOutput` ``(probs, logits)``, each L x (B, depth_bins, h_l, w_l) float32.
        """
        if len(feats) != self.num_levels:
            raise ValueError(f"DepthHead: expected {self.num_levels} levels, got {len(feats)}")
        logits = tuple(conv(x).float() for conv, x in zip(self.convs, feats))  # float32 even under autocast
        return DepthOutput(probs=tuple(torch.softmax(z, dim=1) for z in logits), logits=logits)


class ImageProjection(nn.Module):
    """LXL's ``input_proj``: ONE 1x1 Conv2d (with bias) shared by all levels.

    Args:
        in_channels: C of every input level (the neck's out_channels, 128 for YOLOX-S).
        out_channels: C_I (384 in LXL).
    """

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.in_channels = int(in_channels)
        self.out_channels = int(out_channels)
        self.proj = nn.Conv2d(self.in_channels, self.out_channels, 1)

    def forward(self, feats: Sequence[Tensor]) -> list[Tensor]:
        """L maps (B, in_channels, h_l, w_l) -> L maps (B, out_channels, h_l, w_l), same conv for every level."""
        return [self.proj(x) for x in feats]
