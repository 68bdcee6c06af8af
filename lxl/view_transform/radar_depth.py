"""Radar depth in the image, shared by the plugins that use it (``depth_supervised``, ``radar_depth_lss`` and the
``depth_supervision`` assistance of :mod:`lxl.view_transform.assist`).

* As a **target** (BEVDepth's depth supervision, ``docs/model.md`` §5.3): the radar points are projected into the
  padded input image, each lands on its nearest pixel (pixel (i, j) covers ``[j, j+1) x [i, i+1)``), pixels hit by
  several points get their mean depth, each level's ``stride x stride`` patch keeps its nearest (minimum) valid
  depth, and the depth is one-hot encoded over the D bins (``bin = floor(d / step)``); :func:`depth_bce` is the
  binary cross-entropy on the feature pixels that have a target, normalised by their number, and
  :func:`radar_depth_loss` its mean over levels times a weight.
* As an **input** (:func:`radar_input_maps`, the radar-guided depth of RCBEVDet / RaCFormer / LXLv2): per level
  the same nearest depth (scaled by ``max_depth``), a "has a radar point" indicator and the mean of one point
  feature (RCS) of the points in the patch.

Imports only :mod:`lxl.view_transform.lift` (for the projection); no plugin.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from lxl.geometry.grid import Grid
from lxl.view_transform.lift import project_points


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


def radar_depth_loss(depth: tuple[torch.Tensor, ...], targets, weight: float) -> torch.Tensor:
    """``weight`` x the mean over levels of :func:`depth_bce` (the per-level losses averaged, so the weight means
    what it means for BEVDepth's single level).

    Args:
        depth: per level (B, N, D, h_l, w_l) predicted probabilities.
        targets: per level ``(depth, one_hot, valid)`` of :func:`radar_depth_targets` for the same levels.
        weight: the loss weight (BEVDepth / CRN: 3.0).
    """
    losses = []
    for level, (probs, (_, one_hot, valid)) in enumerate(zip(depth, targets)):
        if probs.shape[-2:] != valid.shape[-2:]:
            raise ValueError(f"radar depth loss: depth level {level} is {tuple(probs.shape[-2:])} but its target is "
                             f"{tuple(valid.shape[-2:])}")
        losses.append(depth_bce(probs, one_hot, valid))
    return weight * torch.stack(losses).mean()


def radar_input_maps(
    points: torch.Tensor, mask: torch.Tensor, img_T_radar: torch.Tensor, image_shape: tuple[int, int],
    strides: tuple[int, ...], max_depth: float, value_column: int | None,
) -> tuple[torch.Tensor, ...]:
    """Sparse radar maps per level, the depth net's radar input (no gradient: they are data).

    A point is kept as in :func:`pixel_depth_map`; it falls in the feature cell ``(floor(v / s), floor(u / s))`` of
    a level of stride s (the cell covers ``[j s, (j + 1) s) x [i s, (i + 1) s)`` of the padded input image).

    Args:
        points: (B, P, F) radar points (x, y, z in metres first).
        mask: (B, P) bool, real points.
        img_T_radar: (B, N, 4, 4).
        image_shape: (H, W) of the padded input image.
        strides: the levels' strides.
        max_depth: metres; points at or beyond it are dropped, the depth channel is ``d / max_depth``.
        value_column: the column of ``points`` averaged per cell (RCS), or None (that channel is then 0).

    Returns:
        Per level (B, N, 3, ceil(H / s), ceil(W / s)) in the points' dtype (at least float32): channel 0 the nearest
        point depth / ``max_depth`` (0 = no point), channel 1 1 where a point falls, channel 2 the mean
        ``value_column`` of the cell's points (0 where none).
    """
    h, w = image_shape
    u, v, d, front = project_points(points, img_T_radar)  # each (B, N, P)
    b, n, p = d.shape
    keep = mask.to(torch.bool)[:, None] & front & (d < max_depth) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    value = (points[..., value_column].to(d.dtype)[:, None].expand(b, n, p) if value_column is not None
             else torch.zeros_like(d))  # (B, N, P)
    cam = torch.arange(b * n, device=d.device).view(b, n, 1)  # (B, N, 1) flat camera index
    out = []
    for s in strides:
        hl, wl = -(-h // int(s)), -(-w // int(s))
        row = torch.floor(v / s).clamp(0, hl - 1).long()
        col = torch.floor(u / s).clamp(0, wl - 1).long()
        flat = (cam * (hl * wl) + row * wl + col)[keep]  # (K,)
        size = b * n * hl * wl
        near = torch.full((size,), float("inf"), dtype=d.dtype, device=d.device).scatter_reduce_(
            0, flat, d[keep], "amin")
        count = d.new_zeros(size).index_add_(0, flat, torch.ones_like(d[keep]))
        total = d.new_zeros(size).index_add_(0, flat, value[keep])
        hit = count > 0
        maps = torch.stack([torch.where(hit, near / max_depth, torch.zeros_like(near)), hit.to(d.dtype),
                            total / count.clamp(min=1)], dim=0)  # (3, B*N*hl*wl)
        out.append(maps.view(3, b, n, hl, wl).permute(1, 2, 0, 3, 4))  # -> (B, N, 3, hl, wl)
    return tuple(out)
