"""The detector: wiring of the parts, stage by stage. No plugin names appear here.

    radar points --RadarBranch--> radar BEV (B, C_P, Y, X) --OccupancyNet--> occupancy (B, Z, Y, X)
    image --ImageEncoder--> levels (B, N, C_I, h_l, w_l) --DepthHead--> depth (B, N, D, h_l, w_l)
    (levels, depth, occupancy, points) --ViewTransform--> image BEV (B, C_I, Y, X)
    (image BEV, radar BEV) --Fusion--> BEV (B, C, Y, X) --CenterHead--> detections

LXL-R is the same detector without the camera branch and the fusion (its head reads the radar BEV).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from lxl.data.torch_data import normalize_images
from lxl.geometry import wrap_angle
from lxl.types import Batch, Detections
from lxl.view_transform.base import ViewTransform, ViewTransformInput


class OccupancyNet(nn.Module):
    """Radar 3-D occupancy ``Sigmoid(Conv1x1 C_P -> Z)`` (paper eq. 1; unsupervised).

    (B, C_P, Y, X) -> (B, Z, Y, X).
    """

    def __init__(self, in_channels: int, z_bins: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, z_bins, 1)

    def forward(self, radar_bev: torch.Tensor) -> torch.Tensor:
        return self.conv(radar_bev).sigmoid()


class CameraBranch(nn.Module):
    """Image encoder, optional depth head, and the view transform.

    Args:
        encoder: (B*N, 3, H, W) -> list of (B*N, C_I, h_l, w_l); has ``strides`` and ``out_channels``.
        depth_head: list of levels -> (probabilities, logits) lists of (B*N, D, h_l, w_l); only if the view
            transform needs depth.
        view_transform: the plugin.
        image_mean, image_std: normalisation of the uint8 BGR input (``dataset.image_mean`` / ``image_std``; paper:
            the training-set statistics).
    """

    def __init__(
        self,
        encoder: nn.Module,
        view_transform: ViewTransform,
        depth_head: nn.Module | None = None,
        *,
        image_mean: tuple[float, float, float],
        image_std: tuple[float, float, float],
    ) -> None:
        super().__init__()
        self.encoder = encoder
        self.depth_head = depth_head
        self.view_transform = view_transform
        self.image_mean, self.image_std = tuple(image_mean), tuple(image_std)

    def encode(self, batch: Batch) -> list[torch.Tensor]:
        """Per level (B, N, C_I, h_l, w_l): from the batch's cached neck outputs when it has them (frozen backbone
        and neck, ``lxl.harness.feature_cache``), else from its images."""
        if batch.neck_feats is not None:
            b, n = batch.neck_feats[0].shape[:2]
            levels = self.encoder.project([f.flatten(0, 1) for f in batch.neck_feats])  # (B,N,C,h,w)->(B*N,C,h,w)
            return [f.unflatten(0, (b, n)) for f in levels]  # (B*N, C, h, w) -> (B, N, C, h, w)
        b, n = batch.images.shape[:2]
        x = normalize_images(batch.images, batch.image_sizes, self.image_mean, self.image_std)
        levels = self.encoder(x.flatten(0, 1))  # (B, N, 3, H, W) -> (B*N, 3, H, W)
        return [f.unflatten(0, (b, n)) for f in levels]  # (B*N, C, h, w) -> (B, N, C, h, w)

    def predict_depth(self, levels: list[torch.Tensor]):
        """Per level probabilities and logits (B, N, D, h_l, w_l), or (None, None)."""
        if self.depth_head is None:
            return None, None
        b, n = levels[0].shape[:2]
        probs, logits = self.depth_head([f.flatten(0, 1) for f in levels])
        return (tuple(p.unflatten(0, (b, n)) for p in probs), tuple(lg.unflatten(0, (b, n)) for lg in logits))

    def forward(self, batch: Batch, occupancy: torch.Tensor | None):
        levels = self.encode(batch)
        depth, logits = self.predict_depth(levels)
        inp = ViewTransformInput(
            image_feats=tuple(levels), image_shape=tuple(batch.images.shape[-2:]), img_T_radar=batch.img_T_radar,
            depth=depth, depth_logits=logits, radar_occupancy=occupancy, radar_points=batch.points,
            radar_points_mask=batch.points_mask, point_features=batch.point_features,
        ).restrict(self.view_transform.needs)
        return self.view_transform(inp)


@dataclass
class BEVFeatures:
    """What the detector computes before the head.

    Attributes:
        bev: (B, C, Y, X) head input. radar_bev: (B, C_P, Y, X). image_bev: (B, C_I, Y, X) or None.
        aux_losses: named auxiliary losses of the view transform.
    """

    bev: torch.Tensor
    radar_bev: torch.Tensor
    image_bev: torch.Tensor | None = None
    aux_losses: dict[str, torch.Tensor] = field(default_factory=dict)


def flip_bev_and_boxes(bevs: list[torch.Tensor | None], gt_boxes: torch.Tensor, flip: torch.Tensor):
    """Mirror the selected samples across the x axis: BEV maps along Y, GT boxes y -> -y, yaw -> -yaw.

    Args:
        bevs: maps (B, C, Y, X) (None entries pass through); the grid's y range must be symmetric about 0.
        gt_boxes: (B, K, 7). flip: (B,) bool.
    """
    f4 = flip.view(-1, 1, 1, 1)
    out = [None if m is None else torch.where(f4, m.flip(-2), m) for m in bevs]
    boxes = gt_boxes.clone()
    fb = flip.view(-1, 1)
    boxes[..., 1] = torch.where(fb, -gt_boxes[..., 1], gt_boxes[..., 1])
    boxes[..., 6] = torch.where(fb, wrap_angle(-gt_boxes[..., 6]), gt_boxes[..., 6])
    return out, boxes


class Detector(nn.Module):
    """LXL (``camera`` and ``fusion`` given) or LXL-R (both None).

    Args:
        radar: points (B, P, F), mask (B, P) -> radar BEV (B, C_P, Y, X); has ``out_channels``.
        head: CenterPoint head with ``forward``, ``loss(outputs, boxes, labels)`` and ``predict(outputs)``.
        camera: the camera branch, or None.
        fusion: fuses (image BEV, radar BEV), or None.
        occupancy: the radar occupancy net, or None (built only when the view transform needs it).
        bev_flip_prob: probability of the independent BEV flip of both maps and the GT in training (LXL's
            ``bev_augmentation_rate``).
    """

    def __init__(
        self,
        radar: nn.Module,
        head: nn.Module,
        class_names: tuple[str, ...],
        camera: CameraBranch | None = None,
        fusion: nn.Module | None = None,
        occupancy: OccupancyNet | None = None,
        bev_flip_prob: float = 0.5,
    ) -> None:
        super().__init__()
        if (camera is None) != (fusion is None):
            raise ValueError("a camera branch needs a fusion module and vice versa")
        self.radar, self.head, self.camera, self.fusion, self.occupancy = radar, head, camera, fusion, occupancy
        self.class_names = tuple(class_names)
        self.bev_flip_prob = float(bev_flip_prob)

    def features(self, batch: Batch, flip: torch.Tensor | None = None) -> tuple[BEVFeatures, torch.Tensor]:
        """BEV features; with ``flip`` (B,) the selected samples' maps and GT boxes are mirrored.

        Returns:
            The features and the (possibly flipped) GT boxes (B, K, 7).
        """
        radar_bev = self.radar(batch.points, batch.points_mask)
        occupancy = self.occupancy(radar_bev) if self.occupancy is not None else None
        image_bev, aux = None, {}
        if self.camera is not None:
            vt = self.camera(batch, occupancy)
            image_bev, aux = vt.bev, vt.aux_losses
        gt = batch.gt_boxes
        if flip is not None:
            (radar_bev, image_bev), gt = flip_bev_and_boxes([radar_bev, image_bev], gt, flip)
        bev = radar_bev if self.fusion is None else self.fusion(image_bev, radar_bev)
        return BEVFeatures(bev=bev, radar_bev=radar_bev, image_bev=image_bev, aux_losses=aux), gt

    def forward(self, batch: Batch) -> dict[str, torch.Tensor]:
        """The training losses (so that ``DistributedDataParallel(model)(batch)`` syncs gradients)."""
        return self.loss(batch)

    def loss(self, batch: Batch) -> dict[str, torch.Tensor]:
        """Named losses (head per task, auxiliary ones of the view transform) and their sum under ``loss``."""
        flip = None
        if self.training and self.bev_flip_prob > 0:
            flip = torch.rand(batch.batch_size, device=batch.points.device) < self.bev_flip_prob
        feats, gt_boxes = self.features(batch, flip)
        outputs = self.head(feats.bev)
        boxes = [gt_boxes[i][batch.gt_mask[i]] for i in range(batch.batch_size)]
        labels = [batch.gt_labels[i][batch.gt_mask[i]] for i in range(batch.batch_size)]
        losses = dict(self.head.loss(outputs, boxes, labels))
        losses.update(feats.aux_losses)
        losses["loss"] = sum(v for v in losses.values())
        return losses

    @torch.no_grad()
    def predict(self, batch: Batch) -> list[Detections]:
        """Per-frame detections in the radar frame."""
        feats, _ = self.features(batch)
        return self.head.predict(self.head(feats.bev))
