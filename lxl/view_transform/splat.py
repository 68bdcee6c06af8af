"""LSS splatting maths, shared by the splatting plugins (``lss_splat``, ``radar_depth_lss``): frustum geometry, the
literal pooling (materialise the lift, ``index_add``; the oracle) and the fast BEVPool-v2-style pooling (geometry
cached per calibration, one ``embedding_bag``). The formulas and their conventions are in
:mod:`lxl.view_transform.lss_splat`'s docstring.

Imports only :mod:`lxl.view_transform.cache`; no plugin.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from einops import rearrange

from lxl.geometry.grid import Grid
from lxl.geometry.linalg import inverse_4x4
from lxl.view_transform.cache import CalibrationCache


# --- geometry: frustum -> radar points -> voxel index (LSS create_frustum / get_geometry) -----------------------
def create_frustum(grid: Grid, level_shape: tuple[int, int], stride: int, device=None) -> torch.Tensor:
    """Homogeneous frustum of one level in the padded input image.

    Args:
        grid: gives the depth bins (centres ``(k + 0.5) * max_depth / depth_bins``).
        level_shape: (h, w) of the feature map.
        stride: its stride in input pixels (cell (i, j) is centred at pixel ``((j + 0.5) s, (i + 0.5) s)``).

    Returns:
        (D, h, w, 4) float32 ``[u * d, v * d, d, 1]``.
    """
    h, w = level_shape
    d = grid.depth_bin_centres().to(device)  # (D,)
    u = (torch.arange(w, device=device, dtype=torch.float32) + 0.5) * stride  # (w,)
    v = (torch.arange(h, device=device, dtype=torch.float32) + 0.5) * stride  # (h,)
    dd, vv, uu = torch.meshgrid(d, v, u, indexing="ij")  # each (D, h, w)
    return torch.stack([uu * dd, vv * dd, dd, torch.ones_like(dd)], dim=-1)


def frustum_points(grid: Grid, img_T_radar: torch.Tensor, level_shapes: Sequence[tuple[int, int]],
                   strides: Sequence[int]) -> list[torch.Tensor]:
    """Radar-frame position of every frustum point of every level (no gradient).

    Args:
        grid: the voxel grid (depth bins).
        img_T_radar: (B, N, 4, 4) radar -> ``[u*d, v*d, d, 1]``; inverted in float64.
        level_shapes: (h_l, w_l) per level.
        strides: s_l per level.

    Returns:
        Per level (B, N, D, h_l, w_l, 3) float32 radar ``(x, y, z)``.
    """
    radar_T_img = inverse_4x4(img_T_radar.detach().to(torch.float64)).to(torch.float32)  # (B, N, 4, 4); exports
    out = []
    for shape, s in zip(level_shapes, strides):
        hom = create_frustum(grid, shape, s, device=img_T_radar.device)  # (D, h, w, 4)
        xyz = torch.einsum("bnij,dhwj->bndhwi", radar_T_img[..., :3, :], hom)  # (B, N, D, h, w, 3)
        out.append(xyz)
    return out


def voxelise(points: torch.Tensor, grid: Grid) -> tuple[torch.Tensor, torch.Tensor]:
    """Voxel of each point: ``i = floor((p - min) / cell)`` per axis, flattened z-major (``(iz * Y + iy) * X + ix``).

    Args:
        points: (..., 3) float32 radar ``(x, y, z)``.

    Returns:
        Flat voxel index (...,) int64 (meaningless where invalid) and the validity mask (...,) bool (inside the grid).
    """
    lo = torch.tensor(grid.pcr[:3], dtype=points.dtype, device=points.device)
    size = torch.tensor(grid.cell_size, dtype=points.dtype, device=points.device)
    dims = torch.tensor([grid.nx, grid.ny, grid.nz], device=points.device)
    idx = torch.floor((points - lo) / size).long()  # (..., 3) = (ix, iy, iz)
    valid = ((idx >= 0) & (idx < dims)).all(dim=-1)
    flat = (idx[..., 2] * grid.ny + idx[..., 1]) * grid.nx + idx[..., 0]
    return flat, valid


# --- literal pooling (materialise the lift, then scatter-add) ------------------------------------------------------
def pool_literal(grid: Grid, image_feats: Sequence[torch.Tensor], depth: Sequence[torch.Tensor],
                 img_T_radar: torch.Tensor, strides: Sequence[int]) -> torch.Tensor:
    """LSS ``voxel_pooling`` as the formula reads: lift ``depth x feats`` per level, ``index_add`` into the voxels.

    Memory is that of the lifted tensor: B * N * D * h * w * C values per level (3.4 GB fp32 at the paper's
    stride-8 level), which is why :func:`pool_fast` exists. This is its oracle.

    Args:
        grid: the voxel grid.
        image_feats: per level (B, N, C, h_l, w_l).
        depth: per level (B, N, D, h_l, w_l) depth-bin probabilities.
        img_T_radar: (B, N, 4, 4).
        strides: s_l per level.

    Returns:
        (B, C, Z, Y, X) voxels in the features' dtype.
    """
    b, n, c = image_feats[0].shape[:3]
    v = grid.nz * grid.ny * grid.nx
    pts = frustum_points(grid, img_T_radar, [f.shape[-2:] for f in image_feats], strides)
    out = image_feats[0].new_zeros(b * v + 1, c)  # row B*V collects the points outside the grid
    frame = torch.arange(b, device=out.device).view(b, 1, 1, 1, 1)  # (B, 1, 1, 1, 1)
    for f, d, p in zip(image_feats, depth, pts):
        lifted = d.to(f.dtype)[..., None] * rearrange(f, "b n c h w -> b n 1 h w c")  # (B, N, D, h, w, C)
        flat, valid = voxelise(p, grid)  # (B, N, D, h, w)
        bag = torch.where(valid, flat + frame * v, b * v)  # (B, N, D, h, w): row of the output
        rows, vals = bag.reshape(-1), lifted.reshape(-1, c)  # (B*N*D*h*w,), (B*N*D*h*w, C)
        if torch.onnx.is_in_onnx_export():  # the exporter has no index_add with repeated rows; ScatterElements-add
            out = out.scatter_add(0, rows[:, None].expand(-1, c), vals)
        else:
            out = out.index_add(0, rows, vals)  # rows summed into voxels
    # (B*V, C) -> (B, C, Z, Y, X), dropping the outside row; V is z-major as in Grid.voxel_centres
    return rearrange(out[:-1], "(b z y x) c -> b c z y x", b=b, z=grid.nz, y=grid.ny, x=grid.nx)


# --- fast pooling (BEVPool-v2: precomputed geometry + embedding_bag) ------------------------------------------------
@dataclass(frozen=True)
class CameraGeometry:
    """The in-grid frustum points of one camera (one 4x4 ``img_T_radar``), sorted by voxel.

    Attributes:
        voxel: (P,) int64 flat voxel index in [0, Z*Y*X), non-decreasing.
        feat_row: (P,) int64 row of the point's feature in the camera's table of ``sum_l h_l w_l`` rows (levels
            concatenated, each row-major ``i * w + j``).
        depth_row: (P,) int64 index of the point's probability in the camera's ``sum_l D h_l w_l`` depth values
            (levels concatenated, each ``(k * h + i) * w + j``).
    """

    voxel: torch.Tensor
    feat_row: torch.Tensor
    depth_row: torch.Tensor


@dataclass(frozen=True)
class LSSGeometry:
    """Everything :func:`pool_fast` needs about a batch's calibration; computed once, reused per frame.

    Attributes:
        feat_index: (P,) int64 rows into the (B * N * sum_l h_l w_l, C) feature table, grouped by voxel.
        depth_index: (P,) int64 indices into the flattened (B * N * sum_l D h_l w_l) depth probabilities.
        voxel_index: (P,) int64 output row ``b * Z*Y*X + v`` of each point, non-decreasing.
        offsets: (B * Z*Y*X,) int64 start of each output row's points in the three arrays (``embedding_bag`` bags).
        batch_size: B.
        num_cameras: N.
        grid_shape: (Z, Y, X).
        level_shapes: (h_l, w_l) per level.
    """

    feat_index: torch.Tensor
    depth_index: torch.Tensor
    voxel_index: torch.Tensor
    offsets: torch.Tensor
    batch_size: int
    num_cameras: int
    grid_shape: tuple[int, int, int]
    level_shapes: tuple[tuple[int, int], ...]


@torch.no_grad()
def camera_geometry(grid: Grid, img_T_radar: torch.Tensor, level_shapes: Sequence[tuple[int, int]],
                    strides: Sequence[int]) -> CameraGeometry:
    """Voxel, feature row and depth index of every in-grid frustum point of one camera.

    Args:
        img_T_radar: (4, 4).
        level_shapes, strides: per level.
    """
    pts = frustum_points(grid, img_T_radar[None, None], level_shapes, strides)
    voxels, feat_rows, depth_rows = [], [], []
    feat_off = depth_off = 0
    for (h, w), p in zip(level_shapes, pts):
        flat, valid = voxelise(p[0, 0], grid)  # each (D, h, w), from (1, 1, D, h, w, 3)
        q = torch.arange(flat.numel(), device=flat.device)  # (D*h*w,) point index (k * h + i) * w + j
        keep = valid.reshape(-1)  # (D, h, w) -> (D*h*w,), same order as q
        voxels.append(flat.reshape(-1)[keep])  # (D, h, w) -> (D*h*w,) -> (P_l,)
        feat_rows.append(feat_off + q[keep] % (h * w))  # the point's pixel i * w + j
        depth_rows.append(depth_off + q[keep])
        feat_off += h * w
        depth_off += flat.numel()
    voxel = torch.cat(voxels)
    order = torch.argsort(voxel, stable=True)
    return CameraGeometry(voxel[order], torch.cat(feat_rows)[order], torch.cat(depth_rows)[order])


@torch.no_grad()
def combine_geometry(cameras: Sequence[CameraGeometry], batch_size: int, num_cameras: int, grid: Grid,
                     level_shapes: Sequence[tuple[int, int]]) -> LSSGeometry:
    """Stack per-camera geometries (in (b, n) order) into one batch geometry.

    Args:
        cameras: B * N camera geometries, index ``b * N + n``.
    """
    v = grid.nz * grid.ny * grid.nx
    rows = sum(h * w for h, w in level_shapes)  # feature rows per camera
    probs = grid.depth_bins * rows  # depth values per camera
    cam_id = torch.cat([torch.full_like(g.voxel, i) for i, g in enumerate(cameras)])  # (P,) b * N + n
    voxel = torch.cat([g.voxel for g in cameras]) + torch.div(cam_id, num_cameras, rounding_mode="floor") * v
    feat = torch.cat([g.feat_row for g in cameras]) + cam_id * rows
    dep = torch.cat([g.depth_row for g in cameras]) + cam_id * probs
    if num_cameras > 1:  # cameras of one frame interleave in voxel order; B alone keeps it sorted
        order = torch.argsort(voxel, stable=True)
        voxel, feat, dep = voxel[order], feat[order], dep[order]
    counts = torch.bincount(voxel, minlength=batch_size * v)  # (B*V,) points per output row
    offsets = torch.cumsum(counts, 0) - counts
    return LSSGeometry(
        feat_index=feat, depth_index=dep, voxel_index=voxel, offsets=offsets, batch_size=batch_size,
        num_cameras=num_cameras, grid_shape=(grid.nz, grid.ny, grid.nx),
        level_shapes=tuple((int(h), int(w)) for h, w in level_shapes),
    )


def batch_geometry(cache: CalibrationCache, grid: Grid, img_T_radar: torch.Tensor, image_shape: tuple[int, int],
                   level_shapes: Sequence[tuple[int, int]], strides: Sequence[int]) -> LSSGeometry:
    """The batch geometry for these calibrations (B, N, 4, 4) and shapes, from ``cache`` (computed only on a miss).

    One :class:`CameraGeometry` per camera and setting (grid, image shape, level shapes, strides), so batches with
    different calibrations, or in a different order, reuse what they share.
    """
    level_shapes = tuple((int(h), int(w)) for h, w in level_shapes)
    strides = tuple(int(s) for s in strides)
    setting = ("lss", grid, tuple(int(s) for s in image_shape), level_shapes, strides)
    return cache.get(img_T_radar, setting, camera=lambda t: camera_geometry(grid, t, level_shapes, strides),
                     combine=lambda cams, b, n: combine_geometry(cams, b, n, grid, level_shapes))


def pool_fast(image_feats: Sequence[torch.Tensor], depth: Sequence[torch.Tensor], geom: LSSGeometry) -> torch.Tensor:
    """BEVPool-v2 pooling: one ``embedding_bag(mode="sum", per_sample_weights=depth)`` over all levels.

    Differentiable w.r.t. ``image_feats`` (the table) and ``depth`` (the per-sample weights).

    Args:
        image_feats: per level (B, N, C, h_l, w_l).
        depth: per level (B, N, D, h_l, w_l) probabilities.
        geom: from :func:`batch_geometry` for these shapes and calibrations.

    Returns:
        (B, C, Z, Y, X) voxels in the features' dtype.
    """
    b, n, c = image_feats[0].shape[:3]
    shapes = tuple(tuple(f.shape[-2:]) for f in image_feats)
    if (b, n) != (geom.batch_size, geom.num_cameras) or shapes != geom.level_shapes:
        raise ValueError(f"lss_splat pool_fast: inputs (B, N) = {(b, n)}, levels {shapes}, but the geometry was "
                         f"computed for {(geom.batch_size, geom.num_cameras)}, {geom.level_shapes}")
    table = torch.cat([rearrange(f, "b n c h w -> (b n) (h w) c") for f in image_feats], dim=1)  # (B*N, R, C)
    table = table.reshape(-1, c)  # (B*N*R, C): row (b*N + n) * R + level offset + i*w + j
    probs = torch.cat([rearrange(d, "b n k h w -> (b n) (k h w)") for d in depth], dim=1)  # (B*N, sum D h w)
    weights = probs.reshape(-1)[geom.depth_index].to(table.dtype)  # (P,)
    out = F.embedding_bag(geom.feat_index, table, geom.offsets, mode="sum", per_sample_weights=weights)  # (B*V, C)
    z, y, x = geom.grid_shape
    # (B*V, C) -> (B, C, Z, Y, X): row b * V + v with v z-major, as the geometry was built
    return rearrange(out, "(b z y x) c -> b c z y x", b=b, z=z, y=y, x=x)


def check_levels(inp, grid: Grid, strides: Sequence[int], name: str = "lss_splat") -> tuple[tuple[int, int], ...]:
    """Validate a :class:`~lxl.view_transform.base.ViewTransformInput`'s levels, depth and strides; returns (h_l, w_l)
    per level. Errors name the plugin and the field."""
    feats, depth = inp.image_feats, inp.depth
    if depth is None or len(depth) != len(feats) or len(feats) != len(strides):
        raise ValueError(f"{name}: got {len(feats)} image_feats levels, "
                         f"{None if depth is None else len(depth)} depth levels and strides {tuple(strides)}; "
                         "expected one depth map and one stride per level")
    hh, ww = inp.image_shape
    shapes = []
    for lvl, (f, d, s) in enumerate(zip(feats, depth, strides)):
        b, n, _, h, w = f.shape
        if tuple(d.shape) != (b, n, grid.depth_bins, h, w):
            raise ValueError(f"{name}: depth[{lvl}] has shape {tuple(d.shape)}, expected "
                             f"(B, N, grid.depth_bins, h, w) = {(b, n, grid.depth_bins, h, w)}")
        if (h, w) != (-(-hh // s), -(-ww // s)):
            raise ValueError(f"{name}: image_feats[{lvl}] is {h} x {w}, but image_shape {tuple(inp.image_shape)} "
                             f"at stride {s} gives {-(-hh // s)} x {-(-ww // s)}")
        shapes.append((h, w))
    return tuple(shapes)


class Splatter:
    """The splat of a plugin: its ``impl`` (``fast`` = :func:`pool_fast` on the cached :func:`batch_geometry`,
    ``literal`` = :func:`pool_literal`; same numbers) and its geometry cache (a plain attribute of the plugin: not in
    the state dict).

    Args:
        grid: the voxel grid.
        strides: the image levels' strides.
        impl: ``"fast"`` or ``"literal"``.
        cache_size: calibrations whose frustum geometry is kept.
        name: the plugin's name (in error messages).
    """

    def __init__(self, grid: Grid, strides: Sequence[int], impl: str, cache_size: int, name: str) -> None:
        self.grid, self.strides, self.impl, self.name = grid, tuple(int(s) for s in strides), impl, name
        self.cache = CalibrationCache(cache_size)

    def geometry(self, inp, depth: Sequence[torch.Tensor]) -> LSSGeometry:
        """The (cached) :class:`LSSGeometry` of ``inp``'s calibrations and shapes (``depth`` validated too)."""
        shapes = check_levels(_with_depth(inp, depth), self.grid, self.strides, self.name)
        return batch_geometry(self.cache, self.grid, inp.img_T_radar, inp.image_shape, shapes, self.strides)

    def __call__(self, inp, depth: Sequence[torch.Tensor]) -> torch.Tensor:
        """``inp.image_feats`` lifted with ``depth`` (per level (B, N, D, h_l, w_l)) and pooled: (B, C, Z, Y, X)."""
        if self.impl == "literal":
            check_levels(_with_depth(inp, depth), self.grid, self.strides, self.name)
            return pool_literal(self.grid, inp.image_feats, depth, inp.img_T_radar, self.strides)
        return pool_fast(inp.image_feats, depth, self.geometry(inp, depth))


def _with_depth(inp, depth):
    from dataclasses import replace

    return inp if inp.depth is depth else replace(inp, depth=tuple(depth))
