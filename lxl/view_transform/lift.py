"""Parameter-free lifting maths shared by the plugins, the literal formulas (LXL paper, Sec. III-D "Feature Lifting").

Voxel centres of the grid are projected into the image with ``img_T_radar``; each level's features are
sampled bilinearly at the projected pixel (``F.grid_sample``, ``align_corners=False``, zero padding, exactly
as the authors' ``SamplingBasedViewTrans``), and the depth distributions trilinearly at (u, v, d). These
literal ``grid_sample`` functions are the reference (oracle) implementation of the sampling family; the plugins' default
``impl: fast`` computes the same numbers from a cached look-up table (:mod:`lxl.view_transform.fast_lift`).

The sampling family's lifted voxels are a concatenation of *branches* over channels (:func:`lift_literal`), each
``sum_l F_l(u, v) * s_l`` masked and summed over cameras, with the per-branch scale ``s_l``:

* ``"plain"``: 1 (``sampling``; LXL's ``F'' = sum_l F_l`` before the occupancy);
* ``"depth"``: the level's depth probability sampled trilinearly at the voxel's (u, v, d) (``depth_sampling``);
* ``"occupancy"``: a (B, Z, Y, X) voxel occupancy, multiplied after the camera sum (``lxl_occupancy``);
* ``"frustum_occupancy"``: a per-camera (B, N, D, h, w) occupancy in the image frustum of one level, sampled
  trilinearly like the depth (``crn_occupancy``).

Also here: the projection of radar points into the image (:func:`project_points`) and the height fold
(:func:`fold_height`). This module imports no other module of the package; :mod:`~lxl.view_transform.fast_lift`
imports it, never the reverse.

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


def camera_coordinates(t: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
    """``R p + T`` of the (V, 3) points ``xyz`` for every (B, N, 4, 4) transform ``t``: (B, N, V, 3).

    Written as elementwise products and sums in a fixed order, not a matrix product: a batched ``einsum`` / ``bmm``
    picks its blocking (and so its float32 rounding) by the batch shape and the CPU's instruction set, so one camera
    projected alone and inside a batch could land ~1e-6 apart; the fast lift's look-up table (built per camera) and
    the literal lift (per batch) must see the same coordinates on every machine.
    """
    r = t[..., None, :3, :3]  # (B, N, 1, 3, 3)
    return ((r[..., 0] * xyz[:, 0:1] + r[..., 1] * xyz[:, 1:2]) + r[..., 2] * xyz[:, 2:3]) + t[..., None, :3, 3]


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
    with torch.autocast(img_T_radar.device.type, enabled=False):  # autocast would run the products in bf16 / fp16
        cam = camera_coordinates(t, centres)  # (B, N, V, 3)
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
    return x.reshape(x.shape[0], x.shape[1], grid.nz, grid.ny, grid.nx)  # V is z-major: (Z, Y, X)


def fold_height(voxels: torch.Tensor) -> torch.Tensor:
    """(B, C', Z, Y, X) -> (B, Z*C', Y, X), channel index ``z * C' + c`` (z-major): the height compression's input."""
    b, c, z, y, x = voxels.shape
    return voxels.transpose(1, 2).reshape(b, z * c, y, x)  # (B,C',Z,Y,X) -> (B,Z,C',Y,X) -> (B,Z*C',Y,X)


#: the branch kinds of :func:`lift_literal` and :func:`~lxl.view_transform.fast_lift.lift_fast`
PLAIN, DEPTH_WEIGHTED, OCCUPANCY, FRUSTUM_OCCUPANCY = "plain", "depth", "occupancy", "frustum_occupancy"
BRANCHES = (PLAIN, DEPTH_WEIGHTED, OCCUPANCY, FRUSTUM_OCCUPANCY)


def check_branches(branches: tuple[str, ...]) -> tuple[str, ...]:
    """Validate a branch list (at most one occupancy branch: there is one ``occupancy`` argument)."""
    branches = tuple(branches)
    if not branches or any(k not in BRANCHES for k in branches) or \
            sum(k in (OCCUPANCY, FRUSTUM_OCCUPANCY) for k in branches) > 1:
        raise ValueError(f"sampling lift branches {branches}: expected a non-empty tuple drawn from {BRANCHES} "
                         "with at most one occupancy branch")
    return branches


def lift_literal(grid: Grid, inp, branches: tuple[str, ...], occupancy: torch.Tensor | None = None) -> torch.Tensor:
    """The sampling family's lift as the formula reads (``grid_sample`` per level; the oracle of the fast path).

    Args:
        grid: the voxel grid.
        inp: a :class:`~lxl.view_transform.base.ViewTransformInput` (features; depth when a branch needs it).
        branches: the branch kinds (module docstring), concatenated over channels in this order.
        occupancy: (B, Z, Y, X) for an ``"occupancy"`` branch, (B, N, D, h, w) for ``"frustum_occupancy"`` (on any
            level's frustum: the normalised (u, v, d) of a voxel centre are the same on every level).

    Returns:
        (B, K*C, Z, Y, X), channel ``k*C + c`` = branch k's channel c, in the features' dtype promoted to float32.
    """
    branches = check_branches(branches)
    proj = project_voxels(grid, inp.img_T_radar, inp.image_shape)
    want_plain = any(k != DEPTH_WEIGHTED for k in branches)
    weighted, plain = 0, 0
    for lvl, fl in enumerate(inp.image_feats):
        s = sample_features_literal(fl, proj)  # (B, N, C, V)
        if DEPTH_WEIGHTED in branches:
            weighted = weighted + s * sample_depth_literal(inp.depth[lvl], proj)[:, :, None]
        if want_plain:
            plain = plain + s
    per_camera = []  # (B, N, C, V) per branch, before the mask and the camera sum
    for kind in branches:
        if kind == DEPTH_WEIGHTED:
            per_camera.append(weighted)
        elif kind == FRUSTUM_OCCUPANCY:
            per_camera.append(plain * sample_depth_literal(occupancy.to(plain.dtype), proj)[:, :, None])
        else:  # plain, and the voxel occupancy (which multiplies after the camera sum)
            per_camera.append(plain)
    out = []
    for kind, f in zip(branches, per_camera):
        vox = to_voxels((f * proj.mask[:, :, None].to(f.dtype)).sum(1), grid)  # mask, sum cameras -> (B,C,Z,Y,X)
        if kind == OCCUPANCY:
            vox = vox * occupancy[:, None].to(vox.dtype)  # (B, Z, Y, X) -> (B, 1, Z, Y, X)
        out.append(vox)
    return out[0] if len(out) == 1 else torch.cat(out, dim=1)  # (B, K*C, Z, Y, X)


def project_points(points: torch.Tensor, img_T_radar: torch.Tensor, eps: float = 1e-5):
    """Radar points -> pixel coordinates and camera depth in every camera.

    The maths runs in at least float32 (float64 inputs stay float64, half precision is promoted).

    Args:
        points: (B, P, F) radar points; columns 0-2 are x, y, z in metres.
        img_T_radar: (B, N, 4, 4) radar -> ``[u*d, v*d, d, 1]``.
        eps: points with depth ``d <= eps`` are behind (or on) the camera plane.

    Returns:
        ``(u, v, d, front)``: (B, N, P) pixel column, pixel row, depth in metres, and the bool ``d > eps``
        (u and v are finite but meaningless where ``front`` is False).
    """
    dtype = torch.promote_types(points.dtype, torch.float32)
    xyz = points[..., :3].to(dtype)
    t = img_T_radar.to(device=points.device, dtype=dtype)
    cam = torch.einsum("bnij,bpj->bnpi", t[..., :3, :3], xyz) + t[..., None, :3, 3]  # (B, N, P, 3)
    d = cam[..., 2]
    d_safe = torch.clamp(d, min=eps)
    return cam[..., 0] / d_safe, cam[..., 1] / d_safe, d, d > eps
