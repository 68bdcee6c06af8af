"""Parameter-free lifting shared by the sampling-family plugins (LXL paper, Sec. III-D "Feature Lifting").

Voxel centres of the grid are projected into the image with ``img_T_radar``; each level's features are
sampled bilinearly at the projected pixel (``F.grid_sample``, ``align_corners=False``, zero padding, exactly
as the authors' ``SamplingBasedViewTrans``), and the depth distributions trilinearly at (u, v, d). These
literal ``grid_sample`` functions are the reference (oracle) implementation of the sampling family; the plugins' default
``impl: fast`` computes the same numbers from a cached look-up table (:mod:`lxl.view_transform.fast_lift`).

Voxel order everywhere: V = Z * Y * X flattened z-major, then y, then x (``Grid.voxel_centres``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from lxl.geometry.grid import Grid


@dataclass(frozen=True)
class VoxelProjection:
    """Voxel centres projected into the (padded) input image of every camera.

    Attributes:
        grid2d: (B, N, V, 2) normalised pixel coordinates in [-1, 1] (``grid_sample`` x = u, y = v).
        depth: (B, N, V) normalised depth ``(d / max_depth - 0.5) * 2``.
        mask: (B, N, V) bool: in front of the camera, inside the image and inside the depth range.
        pixels: (B, N, V, 2) pixel coordinates (u, v) in the padded input image.
        metric_depth: (B, N, V) camera depth in metres.
    """

    grid2d: torch.Tensor
    depth: torch.Tensor
    mask: torch.Tensor
    pixels: torch.Tensor
    metric_depth: torch.Tensor


def project_voxels(
    grid: Grid, img_T_radar: torch.Tensor, image_shape: tuple[int, int], eps: float = 1e-5
) -> VoxelProjection:
    """Project the grid's voxel centres (LXL ``prepare_sampling``).

    Args:
        grid: the voxel grid.
        img_T_radar: (B, N, 4, 4) radar -> ``[u*d, v*d, d, 1]``.
        image_shape: (H, W) of the padded network input.

    Returns:
        The :class:`VoxelProjection` (float32 maths on the transform's device, also under autocast).
    """
    h, w = image_shape
    centres = grid.voxel_centres(device=img_T_radar.device, dtype=torch.float32).reshape(-1, 3)  # (V, 3)
    t = img_T_radar.float()
    with torch.autocast(img_T_radar.device.type, enabled=False):  # an autocast einsum would run in bf16 / fp16
        cam = torch.einsum("bnij,vj->bnvi", t[..., :3, :3], centres) + t[..., None, :3, 3]  # (B, N, V, 3)
    d = cam[..., 2]
    valid = d > eps
    d_safe = torch.clamp(d, min=eps)
    u = cam[..., 0] / d_safe
    v = cam[..., 1] / d_safe
    gx = (u / w - 0.5) * 2
    gy = (v / h - 0.5) * 2
    gd = (d / grid.max_depth - 0.5) * 2
    mask = valid & (gx > -1) & (gx < 1) & (gy > -1) & (gy < 1) & (gd > -1) & (gd < 1)
    return VoxelProjection(
        grid2d=torch.stack([gx, gy], dim=-1), depth=gd, mask=mask,
        pixels=torch.stack([u, v], dim=-1), metric_depth=d,
    )


def sample_features_literal(feat: torch.Tensor, proj: VoxelProjection) -> torch.Tensor:
    """Bilinear sampling of one level at the projected voxel centres.

    Half-precision features (autocast) are sampled in float32: a bf16 grid would misplace the taps by up to a pixel.

    Args:
        feat: (B, N, C, h, w).
    Returns:
        (B, N, C, V) in the features' dtype promoted to at least float32.
    """
    b, n, c, h, w = feat.shape
    dtype = torch.promote_types(feat.dtype, torch.float32)
    g = proj.grid2d.reshape(b * n, -1, 1, 2).to(dtype)  # (B*N, V, 1, 2)
    out = F.grid_sample(feat.reshape(b * n, c, h, w).to(dtype), g, mode="bilinear", padding_mode="zeros",
                        align_corners=False)
    return out.reshape(b, n, c, -1)  # (B*N, C, V, 1) -> (B, N, C, V)


def sample_depth_literal(depth: torch.Tensor, proj: VoxelProjection) -> torch.Tensor:
    """Trilinear sampling of one level's depth distribution at (u, v, d) of the voxel centres.

    Args:
        depth: (B, N, D, h, w) probabilities.
    Returns:
        (B, N, V) sampled probability (bin k's centre is at depth ``(k + 0.5) * step``), in at least float32.
    """
    b, n, dd, h, w = depth.shape
    dtype = torch.promote_types(depth.dtype, torch.float32)
    g = torch.cat([proj.grid2d, proj.depth[..., None]], dim=-1).to(dtype)  # (B, N, V, 3) = (u, v, d)
    g = g.reshape(b * n, 1, -1, 1, 3)  # (B*N, 1, V, 1, 3)
    vol = depth.reshape(b * n, 1, dd, h, w).to(dtype)  # the D axis is grid_sample's depth axis
    out = F.grid_sample(vol, g, mode="bilinear", padding_mode="zeros", align_corners=False)  # (B*N,1,1,V,1)
    return out.reshape(b, n, -1)


def to_voxels(x: torch.Tensor, grid: Grid) -> torch.Tensor:
    """(B, C, V) -> (B, C, Z, Y, X)."""
    return x.reshape(x.shape[0], x.shape[1], grid.nz, grid.ny, grid.nx)
