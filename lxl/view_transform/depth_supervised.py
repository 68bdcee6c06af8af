"""``depth_supervised`` — depth-based sampling plus a radar-supervised depth loss (LXL paper Sec. IV-D "Ablation
Study", Table "Ablation studies on image feature lifting and radar assistance", row "Sampling / Depth Supervise").

The lift is exactly ``depth_sampling``'s (``F'_3D = sum_l F_l(u, v) * D_l(u, v, d)``, then height compression);
the radar assists only as a training signal, in the manner of BEVDepth (``docs/model.md`` §5.3): the radar
points are projected into the padded input image, each lands on its nearest pixel (pixel (i, j) covers
``[j, j+1) x [i, i+1)``), pixels hit by several points get their mean depth, each level's ``stride x stride``
patch keeps its nearest (minimum) valid depth, the depth is one-hot encoded over the D bins
(``bin = floor(d / step)``) and a binary cross-entropy between the predicted depth probabilities and the one-hot
target is taken only on feature pixels that have a target, normalised by their number. The per-level losses are
averaged over the levels (so the weight means what it means for BEVDepth's single level) and weighted by
``depth_loss_weight`` (3.0, as BEVDepth and CRN); the result is returned as ``aux_losses["vt/depth"]``.

The lift has ``depth_sampling``'s two implementations (``impl: fast`` look-up table + one ``embedding_bag``, or
``impl: literal`` ``grid_sample``; same numbers): the same :class:`~lxl.view_transform.fast_lift.SamplingLift`
with the branch ``"depth"``. The radar points are projected with :func:`lxl.view_transform.lift.project_points`.

Input -> output: per level features (B, N, C_I, h_l, w_l) and depth (B, N, D, h_l, w_l), radar points (B, P, F)
with mask (B, P) -> BEV (B, out_channels, Y, X) and the scalar loss ``vt/depth``.
Differs from ``depth_sampling`` by the auxiliary depth loss only (same voxels and, for the same weights, the same
BEV), and from ``lxl_occupancy`` by using the radar as supervision of the depth net instead of as an occupancy
that multiplies the lifted features.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from lxl.geometry.grid import Grid
from lxl.view_transform.base import (
    DEPTH,
    IMAGE_FEATS,
    RADAR_POINTS,
    VIEW_TRANSFORMS,
    HeightCompression,
    ViewTransform,
    ViewTransformInput,
    ViewTransformOutput,
)
from lxl.view_transform.fast_lift import SamplingLift
from lxl.view_transform.lift import DEPTH_WEIGHTED, project_points


def pixel_depth_map(
    points: torch.Tensor, mask: torch.Tensor, img_T_radar: torch.Tensor, image_shape: tuple[int, int],
    max_depth: float,
) -> torch.Tensor:
    """Mean radar depth per image pixel (0 where no point lands).

    A point is kept if it is real (``mask``), in front of the camera, on the image (``0 <= u < W``,
    ``0 <= v < H``) and nearer than ``max_depth``; it lands on pixel ``(floor(v), floor(u))``.

    Args:
        points: (B, P, F) radar points (x, y, z in metres first).
        mask: (B, P) bool, real points.
        img_T_radar: (B, N, 4, 4).
        image_shape: (H, W) of the padded input image.
        max_depth: metres; points at or beyond it are dropped.

    Returns:
        (B, N, H, W) depth in metres (at least float32), 0 = no target.
    """
    h, w = image_shape
    u, v, d, front = project_points(points, img_T_radar)  # each (B, N, P)
    b, n, p = d.shape
    col, row = torch.floor(u), torch.floor(v)
    keep = mask.to(torch.bool)[:, None] & front & (d < max_depth) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    cam_index = torch.arange(b * n, device=d.device).view(b, n, 1)  # (B, N, 1) flat camera index
    flat = (cam_index * (h * w) + row.clamp(0, h - 1).long() * w + col.clamp(0, w - 1).long())[keep]  # (K,)
    sums = d.new_zeros(b * n * h * w).index_add_(0, flat, d[keep])
    counts = d.new_zeros(b * n * h * w).index_add_(0, flat, torch.ones_like(d[keep]))
    return (sums / counts.clamp(min=1)).view(b, n, h, w)  # (B*N*H*W,) -> (B, N, H, W)


def downsample_min_depth(depth_map: torch.Tensor, stride: int) -> torch.Tensor:
    """Nearest valid depth per ``stride x stride`` patch (BEVDepth's ``get_downsampled_gt_depth``).

    The map is zero-padded at the bottom/right to a multiple of ``stride`` (feature map ``ceil(H / stride)``).

    Args:
        depth_map: (B, N, H, W) metres, 0 = no target.
        stride: the level's stride s.

    Returns:
        (B, N, ceil(H / s), ceil(W / s)) minimum of the positive depths of each patch, 0 where it has none.
    """
    b, n, h, w = depth_map.shape
    hl, wl = -(-h // stride), -(-w // stride)
    x = F.pad(depth_map, (0, wl * stride - w, 0, hl * stride - h))  # pad W then H with "no target"
    x = torch.where(x > 0, x, torch.full_like(x, float("inf")))  # empty pixels never win the min
    x = x.view(b, n, hl, stride, wl, stride)  # (B, N, H', W') -> (B, N, hl, s, wl, s): split rows/cols into patches
    x = x.amin(dim=(3, 5))  # (B, N, hl, wl)
    return torch.where(torch.isfinite(x), x, torch.zeros_like(x))


def depth_one_hot(depth: torch.Tensor, grid: Grid) -> tuple[torch.Tensor, torch.Tensor]:
    """One-hot depth bins of a target map; ``bin = floor(d / step)``, valid only if ``0 <= bin < D`` and d > 0.

    Args:
        depth: (B, N, h, w) metres, 0 = no target.
        grid: gives D = ``grid.depth_bins`` and ``step = grid.max_depth / D``.

    Returns:
        ``(one_hot, valid)``: (B, N, D, h, w) in depth's dtype (all-zero where invalid), and (B, N, h, w) bool.
    """
    nbins = grid.depth_bins
    k = torch.floor(depth / grid.depth_bin_size)
    valid = (depth > 0) & (k >= 0) & (k < nbins)
    oh = F.one_hot(k.clamp(0, nbins - 1).long(), nbins).to(depth.dtype)  # (B, N, h, w, D)
    oh = oh * valid[..., None].to(depth.dtype)
    return oh.permute(0, 1, 4, 2, 3), valid  # (B, N, h, w, D) -> (B, N, D, h, w)


def radar_depth_targets(
    points: torch.Tensor, mask: torch.Tensor, img_T_radar: torch.Tensor, image_shape: tuple[int, int],
    strides: tuple[int, ...], grid: Grid,
) -> tuple[tuple[torch.Tensor, torch.Tensor, torch.Tensor], ...]:
    """Radar-derived depth targets for every level (the paper's "Depth Supervise" ground truth).

    Args:
        points: (B, P, F) radar points, x, y, z in metres first.
        mask: (B, P) bool, real points.
        img_T_radar: (B, N, 4, 4) radar -> ``[u*d, v*d, d, 1]``.
        image_shape: (H, W) of the padded input image.
        strides: the levels' strides.
        grid: depth bins (D, ``max_depth``).

    Returns:
        Per level ``(depth, one_hot, valid)``: (B, N, h_l, w_l) target depth in metres (0 = none),
        (B, N, D, h_l, w_l) one-hot bins and (B, N, h_l, w_l) bool "has a target", with ``h_l = ceil(H / s_l)``.
    """
    full = pixel_depth_map(points, mask, img_T_radar, image_shape, grid.max_depth)  # (B, N, H, W)
    out = []
    for s in strides:
        dl = downsample_min_depth(full, int(s))
        out.append((dl, *depth_one_hot(dl, grid)))
    return tuple(out)


def depth_bce(probs: torch.Tensor, one_hot: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """BEVDepth's depth loss on one level, unweighted: BCE on the pixels with a target, over their number.

    Computed with autocast off in at least float32 (half precision is promoted; float64 stays float64).

    Args:
        probs: (B, N, D, h, w) predicted depth probabilities (softmax over D).
        one_hot: (B, N, D, h, w) target.
        valid: (B, N, h, w) bool, pixels that have a target.

    Returns:
        Scalar ``sum(BCE(probs[fg], one_hot[fg])) / max(1, #fg)``; exactly 0 (with a gradient path) if no pixel has
        a target.
    """
    dtype = torch.promote_types(probs.dtype, torch.float32)
    with torch.autocast(device_type=probs.device.type, enabled=False):
        p = probs.to(dtype).movedim(2, -1)[valid]  # (B, N, D, h, w) -> (B, N, h, w, D) -> (#fg, D)
        t = one_hot.to(dtype).movedim(2, -1)[valid]  # same layout as p
        loss = F.binary_cross_entropy(p, t, reduction="sum")
        return loss / valid.sum().clamp(min=1).to(dtype)


@VIEW_TRANSFORMS.register("depth_supervised")
class DepthSupervised(ViewTransform):
    """Depth-based sampling with a radar-supervised BEVDepth depth loss (values in
    ``conf/view_transform/depth_supervised.yaml``).

    Args:
        grid, in_channels, out_channels, strides: as :class:`ViewTransform`.
        num_convs: convs of the height compression.
        depth_loss_weight: weight of the depth loss (BEVDepth / CRN: 3.0).
        impl: ``"fast"`` (cached look-up table + one ``embedding_bag``, as ``depth_sampling``) or ``"literal"``
            (``grid_sample``); same numbers.
        cache_size: calibrations kept by the look-up-table cache.
    """

    needs = frozenset({IMAGE_FEATS, DEPTH, RADAR_POINTS})
    impls = ("fast", "literal")
    summary = "`depth_sampling` + BEVDepth-style BCE on depth targets made from radar points (`vt/depth`)"
    paper = "Sampling / Depth Supervise (Sec. IV-D)"

    def __init__(self, grid, in_channels: int, out_channels: int, strides, num_convs: int,
                 depth_loss_weight: float, impl: str, cache_size: int) -> None:
        super().__init__(grid, in_channels, out_channels, strides)
        self.lifter = SamplingLift(grid, (DEPTH_WEIGHTED,), self.select_impl(impl), cache_size)
        self.impl = self.lifter.impl
        self.compress = HeightCompression(in_channels, grid.nz, out_channels, num_convs)
        self.depth_loss_weight = float(depth_loss_weight)

    def depth_targets(self, inp: ViewTransformInput):
        """Per level ``(depth, one_hot, valid)`` of :func:`radar_depth_targets` (no gradient)."""
        if inp.radar_points is None or inp.radar_points_mask is None:
            raise ValueError(f"view transform {self.name!r}: ViewTransformInput.radar_points and radar_points_mask "
                             "are required (the depth targets come from the radar)")
        with torch.no_grad():
            return radar_depth_targets(inp.radar_points, inp.radar_points_mask, inp.img_T_radar, inp.image_shape,
                                       self.strides, self.grid)

    def depth_loss(self, inp: ViewTransformInput) -> torch.Tensor:
        """Weighted mean over levels of :func:`depth_bce` on ``inp.depth``; a scalar."""
        targets = self.depth_targets(inp)
        losses = []
        for level, (probs, (_, one_hot, valid)) in enumerate(zip(inp.depth, targets)):
            if probs.shape[-2:] != valid.shape[-2:]:
                raise ValueError(
                    f"view transform {self.name!r}: depth level {level} is {tuple(probs.shape[-2:])} but stride "
                    f"{self.strides[level]} on the {tuple(inp.image_shape)} input gives {tuple(valid.shape[-2:])}")
            losses.append(depth_bce(probs, one_hot, valid))
        return self.depth_loss_weight * torch.stack(losses).mean()

    def forward(self, inp: ViewTransformInput) -> ViewTransformOutput:
        aux = {"vt/depth": self.depth_loss(inp)}
        res = self.lifter(inp)  # voxels (B, C, Z, Y, X), exactly depth_sampling's
        return ViewTransformOutput(bev=self.compress(res.folded), aux_losses=aux, voxels=res.voxels)
