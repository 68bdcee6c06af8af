"""The detector: wiring of the parts, stage by stage. No plugin names appear here.

    radar points --RadarBranch--> radar BEV (B, C_P, Y, X) --OccupancyNet--> occupancy (B, Z, Y, X)
    image --ImageEncoder--> levels (B, N, C_I, h_l, w_l) --DepthHead--> depth (B, N, D, h_l, w_l)
    (levels, depth, occupancy, points, radar BEV) --ViewTransform--> image BEV (B, C_I, Y, X)
    true depth maps of the batch --true_depth_levels--> one-hot depth per level (for a plugin needing true_depth)
    (image BEV, radar BEV) --Fusion--> BEV (B, C, Y, X) --CenterHead--> detections

LXL-R is the same detector without the camera branch and the fusion (its head reads the radar BEV).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from lxl.geometry import wrap_angle
from lxl.geometry.grid import Grid
from lxl.image.normalize import normalize_images
from lxl.types import Batch, Detections
from lxl.view_transform.base import TRUE_DEPTH, ViewTransform, ViewTransformInput


class OccupancyNet(nn.Module):
    """Radar 3-D occupancy ``Sigmoid(Conv1x1 C_P -> Z)`` (paper eq. 1; unsupervised).

    (B, C_P, Y, X) -> (B, Z, Y, X).
    """

    def __init__(self, in_channels: int, z_bins: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, z_bins, 1)

    def forward(self, radar_bev: torch.Tensor) -> torch.Tensor:
        return self.conv(radar_bev).sigmoid()


def true_depth_levels(
    depth_maps: torch.Tensor, depth_map_sizes: torch.Tensor, image_sizes: torch.Tensor, image_shape: tuple[int, int],
    level_shapes: list[tuple[int, int]], grid: Grid,
) -> tuple[torch.Tensor, ...]:
    """The true depth per feature level as one-hot depth bins (the view transforms' ``true_depth``).

    Depth pixel (i, j) of a frame's (W', H') map stands for the image block it covers (``Batch.depth_maps``): it sits
    at the block centre ``(u, v) = ((j + 0.5) W / W', (i + 0.5) H / H')`` in the pixel coordinates of the padded
    input (pixel p covering [p, p + 1); (W, H) = ``image_sizes``, so any image resize is accounted for). Feature cell
    (r, c) of a level of shape (h, w), stride ``(s_y, s_x) = (H_pad / h, W_pad / w)``, covers
    ``[c s_x, (c + 1) s_x) x [r s_y, (r + 1) s_y)`` and gets the minimum positive depth among the depth pixels whose
    centre lies in it and the depth pixel under its own centre: the nearest surface the cell shows (a foreground
    object, not the background around it, nor a mean that lies on neither); when the map is at least as fine as the
    level (every preset) the pixel under the centre is one of the others and this is the block minimum, when it is
    coarser the pixel under the centre keeps every cell covered (nearest neighbour). The depth is binned as the depth
    net's and the sampling's bins: ``k = floor(d / step)``, ``step = grid.max_depth / D``, one-hot. A cell without
    depth (sky, padding, all depths at or beyond ``max_depth``) gets an all-zero distribution.

    Args:
        depth_maps: (B, N, H', W') metres, 0 = no depth, zero-padded.
        depth_map_sizes: (B, 2) ``(W', H')`` of each map before padding.
        image_sizes: (B, 2) ``(W, H)`` of each image before padding.
        image_shape: (H_pad, W_pad) of the padded network input.
        level_shapes: (h_l, w_l) of every feature level.
        grid: D = ``grid.depth_bins`` bins over [0, ``grid.max_depth``).

    Returns:
        Per level (B, N, D, h_l, w_l) float32 one-hot (all-zero where a cell has no depth).
    """
    b, n, hd, wd = depth_maps.shape
    dev = depth_maps.device
    d = depth_maps.float()
    inf = torch.tensor(float("inf"), device=dev)
    map_wh = depth_map_sizes.to(dev, torch.float64)  # (B, 2)
    img_wh = image_sizes.to(dev, torch.float64)  # (B, 2)
    pitch = img_wh / map_wh  # (B, 2): image pixels per depth pixel along x, y
    j = torch.arange(wd, device=dev, dtype=torch.float64)
    i = torch.arange(hd, device=dev, dtype=torch.float64)
    u = (j[None] + 0.5) * pitch[:, :1]  # (B, W') depth pixel centres
    v = (i[None] + 0.5) * pitch[:, 1:]  # (B, H')
    in_map = (j[None] < map_wh[:, :1])[:, None, None, :] & (i[None] < map_wh[:, 1:])[:, None, :, None]  # (B,1,H',W')
    d = torch.where(in_map & (d > 0), d, inf)  # (B, N, H', W'): no depth never wins the minimum
    cam = torch.arange(b * n, device=dev).view(b, n, 1, 1)  # flat camera index
    out = []
    for h, w in level_shapes:
        sy, sx = image_shape[0] / h, image_shape[1] / w
        # the depth-pixel centres in each cell: scatter-min over the cells' flat index
        row = torch.floor(v / sy).long().clamp(0, h - 1)  # (B, H'); a centre lies inside its image, inside the map
        col = torch.floor(u / sx).long().clamp(0, w - 1)  # (B, W')
        flat = (cam * h + row[:, None, :, None]) * w + col[:, None, None, :]  # (B, N, H', W')
        cell = torch.full((b * n * h * w,), float("inf"), device=dev).scatter_reduce_(
            0, flat.reshape(-1), d.reshape(-1), "amin").view(b, n, h, w)
        # the depth pixel under each cell's centre (inside the image)
        cu = (torch.arange(w, device=dev, dtype=torch.float64) + 0.5) * sx  # (w,)
        cv = (torch.arange(h, device=dev, dtype=torch.float64) + 0.5) * sy  # (h,)
        cj = torch.floor(cu[None] / pitch[:, :1]).long()  # (B, w)
        ci = torch.floor(cv[None] / pitch[:, 1:]).long()  # (B, h)
        inside = (cu[None] < img_wh[:, :1])[:, None, None, :] & (cv[None] < img_wh[:, 1:])[:, None, :, None]
        under = d[torch.arange(b, device=dev).view(b, 1, 1, 1), torch.arange(n, device=dev).view(1, n, 1, 1),
                  ci.clamp(0, hd - 1)[:, None, :, None], cj.clamp(0, wd - 1)[:, None, None, :]]  # (B, N, h, w)
        depth = torch.minimum(cell, torch.where(inside, under, inf))  # (B, N, h, w), inf = no depth
        k = torch.floor(depth / grid.depth_bin_size)
        valid = torch.isfinite(depth) & (k < grid.depth_bins)
        oh = F.one_hot(torch.where(valid, k, torch.zeros_like(k)).long(), grid.depth_bins).float()  # (B,N,h,w,D)
        out.append((oh * valid[..., None]).permute(0, 1, 4, 2, 3))  # (B, N, h, w, D) -> (B, N, D, h, w)
    return tuple(out)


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
        return self.encode_images(batch.images, batch.image_sizes)

    def encode_images(self, images: torch.Tensor, image_sizes: torch.Tensor) -> list[torch.Tensor]:
        """Per level (B, N, C_I, h_l, w_l) from the uint8 images (B, N, 3, H, W), normalised here."""
        b, n = images.shape[:2]
        x = normalize_images(images, image_sizes, self.image_mean, self.image_std)
        levels = self.encoder(x.flatten(0, 1))  # (B, N, 3, H, W) -> (B*N, 3, H, W)
        return [f.unflatten(0, (b, n)) for f in levels]  # (B*N, C, h, w) -> (B, N, C, h, w)

    def image_shape(self, batch: Batch, levels: list[torch.Tensor]) -> tuple[int, int]:
        """(H, W) of the padded image: the batch's images', or without them (a training batch of cached features)
        the first level's cells times its stride (the collate pads to a multiple of the largest stride)."""
        if batch.images is not None:
            return tuple(batch.images.shape[-2:])
        s = int(self.encoder.strides[0])
        h, w = levels[0].shape[-2:]
        return int(h) * s, int(w) * s

    def true_depth(self, batch: Batch, levels: list[torch.Tensor]) -> tuple[torch.Tensor, ...]:
        """Per level (B, N, D, h_l, w_l) one-hot true depth from the batch's depth maps (:func:`true_depth_levels`)."""
        if batch.depth_maps is None or batch.depth_map_sizes is None:
            raise ValueError(f"view transform {self.view_transform.name!r} needs the true depth: the batch has no "
                             "depth maps (Batch.depth_maps; the data pipeline loads them for it from a dataset that "
                             "has them, a synthetic one)")
        return true_depth_levels(batch.depth_maps, batch.depth_map_sizes, batch.image_sizes,
                                 self.image_shape(batch, levels), [tuple(f.shape[-2:]) for f in levels],
                                 self.view_transform.grid)

    def predict_depth(self, levels: list[torch.Tensor]):
        """Per level probabilities and logits (B, N, D, h_l, w_l), or (None, None)."""
        if self.depth_head is None:
            return None, None
        b, n = levels[0].shape[:2]
        probs, logits = self.depth_head([f.flatten(0, 1) for f in levels])
        return (tuple(p.unflatten(0, (b, n)) for p in probs), tuple(lg.unflatten(0, (b, n)) for lg in logits))

    def forward(self, batch: Batch, occupancy: torch.Tensor | None, radar_bev: torch.Tensor | None = None):
        levels = self.encode(batch)
        true_depth = self.true_depth(batch, levels) if TRUE_DEPTH in self.view_transform.needs else None
        return self.lift(levels, self.image_shape(batch, levels), batch.img_T_radar, occupancy, batch.points,
                         batch.points_mask, batch.point_features, true_depth, radar_bev)

    def lift(self, levels: list[torch.Tensor], image_shape: tuple[int, int], img_T_radar: torch.Tensor,
             occupancy: torch.Tensor | None, radar_points: torch.Tensor | None = None,
             radar_points_mask: torch.Tensor | None = None, point_features: tuple[str, ...] = (),
             true_depth: tuple[torch.Tensor, ...] | None = None, radar_bev: torch.Tensor | None = None):
        """The depth net and the view transform on encoded levels (each input passed only if the plugin needs it;
        the exported graph calls this with what it has)."""
        depth, logits = self.predict_depth(levels)
        inp = ViewTransformInput(
            image_feats=tuple(levels), image_shape=image_shape, img_T_radar=img_T_radar, depth=depth,
            depth_logits=logits, radar_occupancy=occupancy, radar_points=radar_points,
            radar_points_mask=radar_points_mask, point_features=point_features, true_depth=true_depth,
            radar_bev=radar_bev,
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


def set_fast_kernels(model: nn.Module, on: bool = True) -> int:
    """Switch every submodule that offers a faster kernel for the same computation (a ``fast_kernel`` attribute:
    the PFN's batch norm, a height compression's 1x1 conv) to it, or back; returns how many were switched.

    The fast forms compute the same functions from the same weights with sums taken in another order: outputs and
    gradients equal within fp32 rounding, not bit for bit, so a run with them is another run (``trainer.fast_step``
    enters the config hash)."""
    switched = 0
    for module in model.modules():
        if hasattr(type(module), "fast_kernel"):
            module.fast_kernel = bool(on)
            switched += 1
    return switched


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
        occupancy = self.radar_occupancy(radar_bev)
        image_bev, aux = None, {}
        if self.camera is not None:
            vt = self.camera(batch, occupancy, radar_bev)
            image_bev, aux = vt.bev, vt.aux_losses
        gt = batch.gt_boxes
        if flip is not None:
            (radar_bev, image_bev), gt = flip_bev_and_boxes([radar_bev, image_bev], gt, flip)
        return BEVFeatures(bev=self.fuse(image_bev, radar_bev), radar_bev=radar_bev, image_bev=image_bev,
                           aux_losses=aux), gt

    def radar_occupancy(self, radar_bev: torch.Tensor) -> torch.Tensor | None:
        return self.occupancy(radar_bev) if self.occupancy is not None else None

    def fuse(self, image_bev: torch.Tensor | None, radar_bev: torch.Tensor) -> torch.Tensor:
        """The head's input: the radar BEV for LXL-R, the fusion of both for LXL."""
        return radar_bev if self.fusion is None else self.fusion(image_bev, radar_bev)

    def forward(self, batch: Batch) -> dict[str, torch.Tensor]:
        """The training losses (so that ``DistributedDataParallel(model)(batch)`` syncs gradients)."""
        return self.loss(batch)

    def loss(self, batch: Batch) -> dict[str, torch.Tensor]:
        """Named losses (head per task, auxiliary ones of the view transform) and their sum under ``loss``."""
        flip = None
        if self.training and self.bev_flip_prob > 0:
            # drawn from the CPU generator on every device: a GPU run flips as the CPU run of its seed does
            flip = (torch.rand(batch.batch_size) < self.bev_flip_prob).to(batch.points.device)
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
