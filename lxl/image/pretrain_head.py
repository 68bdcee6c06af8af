"""The 2-D detection head of ``lxl-pretrain`` (the COCO analogue of the frozen YOLOX-S): CenterNet on every neck level.

LXL freezes a COCO-pretrained YOLOX-S backbone + neck. ``lxl-pretrain`` (:mod:`lxl.harness.pretrain`) emulates that
pretraining on a separate synthetic set with a 2-D task: this head sits on the :class:`~lxl.image.neck.YOLOXPAFPN`
outputs and predicts the projected 2-D boxes (the label files' ``x1 y1 x2 y2`` columns) of the classes. Plain torch.

The head (anchor-free, CenterNet "objects as points", Zhou et al. 2019, on each level of the neck):

* one :class:`~lxl.image.backbone.ConvModule` 3x3 stem shared by the levels, then three 1x1 convs: a class heatmap
  (C channels, bias ``-2.19`` = prior 0.1), the log box size ``log(w / s), log(h / s)`` and the sub-cell centre
  offset, per cell of a level of stride ``s``;
* targets: every box is a target on every level where its longer side spans at least one cell (``max(w, h) >= s``),
  so that all three neck outputs are trained (the detector uses all of them): a Gaussian peak at the centre cell
  (CenterNet radius, :func:`lxl.head.targets.gaussian_radius` with ``min_overlap``) and, at that cell, the size and
  offset;
* losses: the Gaussian focal loss of the heatmaps (:func:`lxl.head.losses.heatmap_loss`) plus L1 on the sizes and
  offsets at the centre cells (averaged over them), each averaged over the levels;
* decoding: per level a 3x3 max-pool peak filter and the top-k peaks; the levels' boxes are merged by class-wise
  greedy NMS (:func:`nms`) and the best ``max_per_image`` kept.

Shapes: levels ``[(B, C_in, H/s, W/s) for s in strides]``; boxes ``(K, 4)`` ``x1 y1 x2 y2`` in input pixels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lxl.head.losses import heatmap_loss
from lxl.head.targets import draw_heatmap_gaussian, gaussian_radius
from lxl.image.backbone import ConvModule

HEATMAP_PRIOR = 0.1
"""Initial heatmap probability (CenterNet's bias ``-2.19``)."""


@dataclass(frozen=True)
class Detections2D:
    """The 2-D detections of one image.

    Attributes:
        boxes: (K, 4) ``x1 y1 x2 y2`` in input pixels.
        scores: (K,) probabilities.
        labels: (K,) class indices.
    """

    boxes: Tensor
    scores: Tensor
    labels: Tensor


def box_iou(a: Tensor, b: Tensor) -> Tensor:
    """Pairwise IoU of (N, 4) and (M, 4) ``x1 y1 x2 y2`` boxes -> (N, M)."""
    area_a = (a[:, 2] - a[:, 0]).clamp(min=0) * (a[:, 3] - a[:, 1]).clamp(min=0)
    area_b = (b[:, 2] - b[:, 0]).clamp(min=0) * (b[:, 3] - b[:, 1]).clamp(min=0)
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    return inter / (area_a[:, None] + area_b[None, :] - inter).clamp(min=1e-9)


def nms(boxes: Tensor, scores: Tensor, labels: Tensor, iou_threshold: float) -> Tensor:
    """Class-wise greedy NMS: indices of the kept boxes, highest score first.

    A box is dropped when a higher-scoring box of the same class overlaps it with IoU > ``iou_threshold``.
    """
    order = scores.argsort(descending=True)
    boxes, labels = boxes[order], labels[order]
    iou = box_iou(boxes, boxes)
    same = labels[:, None] == labels[None, :]
    suppress = (iou > iou_threshold) & same
    keep = torch.ones(len(order), dtype=torch.bool, device=boxes.device)
    for i in range(len(order)):
        if keep[i]:
            row = suppress[i].clone()
            row[: i + 1] = False
            keep &= ~row
    return order[keep]


class CenterNet2DHead(nn.Module):
    """CenterNet-style 2-D box head shared by the neck levels (see the module docstring).

    Args:
        in_channels: channels of every neck level (``image.neck_channels``).
        num_classes: C.
        feat_channels: channels of the shared 3x3 stem.
        strides: the stride of each level, finest first (``ImageEncoder.strides``).
        min_overlap: CenterNet's Gaussian-radius IoU (0.7 in CenterNet).
    """

    def __init__(self, in_channels: int, num_classes: int, feat_channels: int, strides: Sequence[int],
                 min_overlap: float) -> None:
        super().__init__()
        self.num_classes = int(num_classes)
        self.strides = tuple(int(s) for s in strides)
        self.min_overlap = float(min_overlap)
        self.stem = ConvModule(in_channels, feat_channels, 3)
        self.heatmap = nn.Conv2d(feat_channels, num_classes, 1)
        self.size = nn.Conv2d(feat_channels, 2, 1)
        self.offset = nn.Conv2d(feat_channels, 2, 1)
        nn.init.constant_(self.heatmap.bias, -math.log((1 - HEATMAP_PRIOR) / HEATMAP_PRIOR))

    def forward(self, levels: Sequence[Tensor]) -> list[tuple[Tensor, Tensor, Tensor]]:
        """Per level ``(heatmap logits (B, C, h, w), log size (B, 2, h, w), offset (B, 2, h, w))``."""
        if len(levels) != len(self.strides):
            raise ValueError(f"CenterNet2DHead: {len(levels)} levels for strides {self.strides}")
        out = []
        for x in levels:
            f = self.stem(x)
            out.append((self.heatmap(f), self.size(f), self.offset(f)))
        return out

    # --- targets and losses -------------------------------------------------------------------------------------
    def targets(self, boxes: Sequence[Tensor], labels: Sequence[Tensor], shapes: Sequence[tuple[int, int]]):
        """Per level ``(heatmap (B, C, h, w), size (B, 2, h, w), offset (B, 2, h, w), mask (B, h, w))`` targets.

        Args:
            boxes: per image (K, 4) ``x1 y1 x2 y2`` input pixels (inside the image).
            labels: per image (K,) class indices.
            shapes: ``(h, w)`` of each level's map.
        """
        b = len(boxes)
        out = []
        for stride, (h, w) in zip(self.strides, shapes):
            hm = torch.zeros(b, self.num_classes, h, w)
            size = torch.zeros(b, 2, h, w)
            off = torch.zeros(b, 2, h, w)
            mask = torch.zeros(b, h, w, dtype=torch.bool)
            for i, (bx, lb) in enumerate(zip(boxes, labels)):
                bx = bx.detach().to("cpu", torch.float64)
                for (x1, y1, x2, y2), c in zip(bx.tolist(), lb.tolist()):
                    bw, bh = x2 - x1, y2 - y1
                    if min(bw, bh) <= 0 or max(bw, bh) < stride:
                        continue
                    cx, cy = (x1 + x2) / 2 / stride, (y1 + y2) / 2 / stride
                    ix, iy = int(cx), int(cy)
                    if not (0 <= ix < w and 0 <= iy < h):
                        continue
                    radius = max(0, int(gaussian_radius((bh / stride, bw / stride), self.min_overlap)))
                    draw_heatmap_gaussian(hm[i, int(c)], (ix, iy), radius)
                    size[i, :, iy, ix] = torch.tensor([math.log(bw / stride), math.log(bh / stride)])
                    off[i, :, iy, ix] = torch.tensor([cx - ix, cy - iy])
                    mask[i, iy, ix] = True
            out.append((hm, size, off, mask))
        return out

    def loss(self, preds, boxes: Sequence[Tensor], labels: Sequence[Tensor]) -> dict[str, Tensor]:
        """``{"loss", "heatmap", "size", "offset"}`` (fp32 scalars) for the outputs of :meth:`forward`."""
        shapes = [tuple(p[0].shape[-2:]) for p in preds]
        terms = {"heatmap": 0.0, "size": 0.0, "offset": 0.0}
        for (hm_p, size_p, off_p), (hm_t, size_t, off_t, mask) in zip(preds, self.targets(boxes, labels, shapes)):
            dev = hm_p.device
            hm_t, size_t, off_t, mask = hm_t.to(dev), size_t.to(dev), off_t.to(dev), mask.to(dev)
            terms["heatmap"] = terms["heatmap"] + heatmap_loss(hm_p, hm_t)
            m = mask[:, None].expand_as(size_p)
            n = mask.sum().clamp(min=1).float()
            terms["size"] = terms["size"] + (size_p.float() - size_t).abs().mul(m).sum() / (2 * n)
            terms["offset"] = terms["offset"] + (off_p.float() - off_t).abs().mul(m).sum() / (2 * n)
        out = {k: v / len(preds) for k, v in terms.items()}
        out["loss"] = out["heatmap"] + out["size"] + out["offset"]
        return out

    # --- decoding -------------------------------------------------------------------------------------------------
    @torch.no_grad()
    def decode(self, preds, top_k: int, nms_iou: float, max_per_image: int,
               score_threshold: float) -> list[Detections2D]:
        """The detections of each image (input pixels), best first."""
        b = preds[0][0].shape[0]
        per_image: list[list[tuple[Tensor, Tensor, Tensor]]] = [[] for _ in range(b)]
        for stride, (hm_p, size_p, off_p) in zip(self.strides, preds):
            prob = hm_p.float().sigmoid()
            peaks = prob * (F.max_pool2d(prob, 3, stride=1, padding=1) == prob)
            _, c, h, w = prob.shape
            scores, idx = peaks.flatten(1).topk(min(top_k, c * h * w), dim=1)  # (B, k)
            cls, cell = idx // (h * w), idx % (h * w)
            ys, xs = (cell // w).float(), (cell % w).float()
            size = size_p.float().flatten(2).gather(2, cell[:, None].expand(-1, 2, -1)).exp() * stride  # (B, 2, k)
            off = off_p.float().flatten(2).gather(2, cell[:, None].expand(-1, 2, -1))
            cx, cy = (xs + off[:, 0]) * stride, (ys + off[:, 1]) * stride
            boxes = torch.stack([cx - size[:, 0] / 2, cy - size[:, 1] / 2, cx + size[:, 0] / 2, cy + size[:, 1] / 2],
                                dim=-1)
            for i in range(b):
                keep = scores[i] > score_threshold
                per_image[i].append((boxes[i][keep], scores[i][keep], cls[i][keep]))
        out = []
        for parts in per_image:
            boxes, scores, labels = (torch.cat(t) for t in zip(*parts))
            keep = nms(boxes, scores, labels, nms_iou)[:max_per_image]
            out.append(Detections2D(boxes[keep], scores[keep], labels[keep]))
        return out
