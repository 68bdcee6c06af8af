"""Fast path of the sampling-family lift: a per-calibration look-up table and ONE ``embedding_bag`` over all levels.

The literal lift (:mod:`lxl.view_transform.lift`) calls ``grid_sample`` once per level for the features and once per
level for the depth (5-D, trilinear), materialises ``levels x voxels x channels`` copies, multiplies, sums and masks.
Everything about *where* it samples depends only on the calibration, the image and level shapes and the grid, so
this module computes it once per calibration (:func:`camera_lut`, cached by
:class:`~lxl.view_transform.cache.CalibrationCache`) and per frame only
reads and accumulates features (``docs/performance.md`` §2 and §5):

* **LUT per camera** (:class:`CameraLUT`): the Q voxels whose centre passes the mask of
  :func:`~lxl.view_transform.lift.project_voxels`, and for each of them and each level l the 4 bilinear corner
  taps (row of the level map and weight) and the 8 trilinear depth taps (index ``(k * h_l + i) * w_l + j`` of the
  level's depth volume and weight). The weights reproduce ``grid_sample(align_corners=False,
  padding_mode="zeros")``, including the float32 rounding of its source coordinate (:func:`source_coordinate`):
  corners ``floor(s)`` and ``floor(s) + 1``, and a corner outside the map has weight 0 (its index is clamped to a
  valid row, so it reads a real value times 0). Masked voxels are not in the table at all (their bags are empty,
  so their output is exactly 0, as the literal mask gives).
* **Per frame**: the sampled depth probability of (voxel, level) is itself a weighted sum of depth-map entries,
  ``P_l(v) = sum_t w_t D_l[t]`` (bilinear in u, v x linear in d): a ``take`` of the 8 precomputed taps and a
  weighted sum (:func:`sample_volumes`). The features of all levels and cameras are concatenated into one
  ``(B*N*sum_l h_l w_l, C)`` table and ONE ``embedding_bag(mode="sum", per_sample_weights=...)`` computes every
  output row as ``sum_{n, l, corner} w_corner * s_branch(n, v, l) * F[row]``, where the per-branch scale ``s`` is
  ``P_l(v)`` (depth-assisted ``sum_l F_l D_l``), 1 (plain ``sum_l F_l``) or an occupancy ``O(v)`` (so
  ``O * sum_l F_l`` comes out of the same gather). No ``levels x voxels x C`` tensor is ever formed.
* **Output layout** = what height compression reads: bags are ordered ``(b, y, x, z, branch)``, so the
  ``(B*Y*X*Z*K, C)`` result *is* the ``(B, Y, X, Z*K*C)`` channels-last map whose channel ``z * (K*C) + k*C + c``
  is :meth:`HeightCompression.fold`'s ``z * C' + c'`` of ``cat(branches, dim=1)``; :func:`gather_lift` returns it
  as a (B, Z*K*C, Y, X) view in ``torch.channels_last`` memory format (no copy), plus a (B, K*C, Z, Y, X) view of
  the same storage for inspection.

Sizes at the paper config (C = 384, levels 152x244 / 76x122 / 38x61, D = 60, 160x160x5 voxels, one camera):
Q = 80,637 of the 128,000 voxels are in view; the table holds 48,678 rows x C; each voxel in view has L*4 = 12
feature taps and L*8 = 24 depth taps; with LXL's two branches the gather has S = Q*2*12 = 1.94 M samples. The LUT
(int64 indices, float64 master weights, the sorted sample list and bag offsets) is ~81 MB, built once (~0.1-0.3 s);
the backward adds the transposed sample order (~62 MB) on first use.

Gradients flow to the feature table, to the depth probabilities (through ``P_l`` in the per-sample weights) and to
the occupancy (:class:`_Gather`: the table gradient is the transposed gather, another ``embedding_bag`` over a
sample order precomputed per calibration, so no per-step sort; the scale gradients are dot products of the output
gradient with the per-level bilinear samples). Forward and backward are the same code in training and inference.

:class:`SamplingLift` is what the five sampling-family plugins hold: their branch list, the ``impl`` switch
between :func:`lift_fast` and the literal :func:`~lxl.view_transform.lift.lift_literal`, and the look-up-table cache.
This module imports :mod:`~lxl.view_transform.lift` (one way) and no plugin.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from einops import rearrange

from lxl.geometry.grid import Grid
from lxl.view_transform.cache import CalibrationCache
from lxl.view_transform.lift import (
    DEPTH_WEIGHTED,
    FRUSTUM_OCCUPANCY,
    OCCUPANCY,
    check_branches,
    fold_height,
    lift_literal,
    project_voxels,
)


# --- per camera LUT ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CameraLUT:
    """Sampling taps of one camera (one ``img_T_radar``), for the Q voxels inside its view, in output order.

    Attributes:
        out_pos: (Q,) int64 position ``(y * X + x) * Z + z`` of the voxel in the (Y, X, Z) output order, increasing.
        voxel: (Q,) int64 z-major voxel index ``(z * Y + y) * X + x`` (``Grid.voxel_centres`` order).
        feat_index: (Q, L, 4) int64 row ``off_l + i * w_l + j`` of each bilinear corner in the camera's table of
            ``sum_l h_l w_l`` rows (levels concatenated, ``off_l`` = rows of the levels before l).
        feat_weight: (Q, L, 4) float64 bilinear weight (0 for a corner outside the map).
        depth_index: (Q, L, 8) int64 index ``(k * h_l + i) * w_l + j`` of each trilinear tap in level l's depth volume.
        depth_weight: (Q, L, 8) float64 trilinear weight (0 for a tap outside the volume).
    """

    out_pos: torch.Tensor
    voxel: torch.Tensor
    feat_index: torch.Tensor
    feat_weight: torch.Tensor
    depth_index: torch.Tensor
    depth_weight: torch.Tensor


def source_coordinate(g: torch.Tensor, size: int, kernel: str) -> torch.Tensor:
    """``grid_sample``'s (align_corners=False) source coordinate of normalised coordinates, as the kernel rounds it.

    The float32 rounding of the source coordinate (~1e-5 px at a few hundred pixels) is the largest difference
    between two correct implementations, so the LUT reproduces the kernel the oracle runs: ATen's vectorised
    2-D CPU kernel computes ``fma(g + 1, size / 2, -0.5)`` (one rounding), its 3-D CPU kernel and the CUDA
    kernels ``((g + 1) * size - 1) / 2`` with a rounding after every step; float64 features are sampled in
    float64 (``kernel="float64"``).

    Args:
        g: (Q,) float32 normalised coordinates (``project_voxels`` computes them in float32).
        size: the axis length.
        kernel: ``"cpu2d"``, ``"generic"`` (3-D CPU and CUDA, float32) or ``"float64"``.

    Returns:
        (Q,) float64 source coordinates.
    """
    if kernel == "float64":
        return ((g.double() + 1) * size - 1) / 2
    g = g.float()
    if kernel == "cpu2d":  # the product of two floats is exact in float64, so this rounds once, as an FMA
        return ((g + 1).double() * (size / 2) - 0.5).float().double()
    return (((g + 1) * size - 1) / 2).double()


def _taps(s: torch.Tensor, size: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The two linear taps ``floor(s)`` and ``floor(s) + 1`` of source coordinates ``s`` along an axis of ``size``.

    Args:
        s: (Q,) float64 source coordinates.

    Returns:
        Indices (Q, 2) int64 clamped into [0, size), weights (Q, 2) float64 and in-bounds (Q, 2) bool (zero padding:
        a tap outside the axis contributes nothing).
    """
    i0 = torch.floor(s)
    w1 = s - i0
    idx = torch.stack([i0, i0 + 1], dim=-1)  # (Q, 2)
    inb = (idx >= 0) & (idx <= size - 1)
    return idx.clamp(0, size - 1).long(), torch.stack([1 - w1, w1], dim=-1), inb


def _bilinear(gx, gy, h: int, w: int, kernel: str):
    """Corner index ``i * w + j`` (Q, 4) and weight (Q, 4), corners (y0, x0), (y0, x1), (y1, x0), (y1, x1)."""
    jx, wx, bx = _taps(source_coordinate(gx, w, kernel), w)
    iy, wy, by = _taps(source_coordinate(gy, h, kernel), h)
    row = (iy[:, :, None] * w + jx[:, None, :]).reshape(-1, 4)  # (Q, 2, 2) -> (Q, 4)
    wgt = (wy[:, :, None] * wx[:, None, :] * (by[:, :, None] & bx[:, None, :])).reshape(-1, 4)
    return row, wgt


@torch.no_grad()
def camera_lut(grid: Grid, img_T_radar: torch.Tensor, image_shape: tuple[int, int],
               level_shapes: Sequence[tuple[int, int]], float64: bool = False) -> CameraLUT:
    """The sampling taps of one camera (the projection of :func:`~lxl.view_transform.lift.project_voxels`).

    Args:
        grid: voxels and depth bins.
        img_T_radar: (4, 4) radar -> ``[u*d, v*d, d, 1]``.
        image_shape: (H, W) of the padded input image.
        level_shapes: (h_l, w_l) per level.
        float64: reproduce ``grid_sample`` on float64 features (else float32 and lower, which the literal path
            samples in float32).
    """
    proj = project_voxels(grid, img_T_radar[None, None], image_shape)  # float32 maths, as the literal path
    voxel = proj.mask[0, 0].nonzero()[:, 0]  # (Q,) z-major index of the voxels in view
    nx, ny, nz = grid.nx, grid.ny, grid.nz
    x, y, z = voxel % nx, (voxel // nx) % ny, voxel // (nx * ny)
    out_pos = (y * nx + x) * nz + z
    order = torch.argsort(out_pos)
    voxel, out_pos = voxel[order], out_pos[order]
    gx, gy = proj.grid2d[0, 0, voxel].unbind(-1)  # (Q,) each: the float32 (u, v) grid_sample sees
    gd = proj.depth[0, 0, voxel]  # (Q,) normalised depth
    feat_kernel = "float64" if float64 else "cpu2d" if img_T_radar.device.type == "cpu" else "generic"
    vol_kernel = "float64" if float64 else "generic"
    kd, wd, bd = _taps(source_coordinate(gd, grid.depth_bins, vol_kernel), grid.depth_bins)  # each (Q, 2)
    fi, fw, di, dw = [], [], [], []
    row_off = 0  # first row of the level in the camera's table of sum_l h_l w_l rows
    for h, w in level_shapes:
        row, wgt = _bilinear(gx, gy, h, w, feat_kernel)
        fi.append(row_off + row)
        fw.append(wgt)
        # the depth volume is sampled by the 3-D kernel, whose (u, v) rounding may differ from the 2-D one
        drow, dwgt = _bilinear(gx, gy, h, w, vol_kernel)
        # taps (corner, k): (Q, 4, 2) -> (Q, 8); index (k * h + i) * w + j = k * h * w + (i * w + j)
        di.append((kd[:, None, :] * (h * w) + drow[:, :, None]).reshape(-1, 8))
        dw.append((dwgt[:, :, None] * (wd * bd)[:, None, :]).reshape(-1, 8))
        row_off += h * w
    return CameraLUT(out_pos=out_pos, voxel=voxel, feat_index=torch.stack(fi, 1), feat_weight=torch.stack(fw, 1),
                     depth_index=torch.stack(di, 1), depth_weight=torch.stack(dw, 1))


# --- the batch LUT -------------------------------------------------------------------------------------------------
@dataclass
class LiftLUT:
    """The LUT of a batch of B frames x N cameras for K output branches; built once per set of calibrations.

    Rows ``q`` of the per-voxel arrays run over the (camera, voxel-in-view) pairs of all B*N cameras, camera
    ``b * N + n`` first. The gather's S = Q*K*L*4 samples are ``(q, branch, level, corner)`` in their natural order,
    sorted by output bag when N > 1 (cameras of one frame share output rows).

    Attributes:
        feat_index: (Q, L, 4) int64 rows into the (B*N*R, C) feature table (R = sum_l h_l w_l rows per camera).
        feat_weight: (Q, L, 4) float64 bilinear weights.
        depth_index: (Q, L, 8) int64 indices into the concatenated depth volumes (level-major: level l's
            (B*N*D*h_l*w_l) block at ``depth_offsets[l]``, camera c at ``c * D h_l w_l`` inside it).
        depth_weight: (Q, L, 8) float64 trilinear weights.
        depth_offsets: (L,) start of each level's block in the concatenated depth volumes.
        out_row: (Q,) int64 output voxel row ``b * V + (y * X + x) * Z + z``; its bag of branch k is ``out_row*K + k``.
        occ_index: (Q,) int64 index ``b * Z*Y*X + v`` of the voxel in a flattened (B, Z, Y, X) occupancy.
        sample_rows: (S,) int64 table row of every sample, sorted by bag.
        sample_bags: (S,) int64 bag of every sample, non-decreasing.
        offsets: (B*V*K,) int64 first sample of each bag (``embedding_bag`` offsets); bag
            ``((b * Y + y) * X + x) * Z * K + z * K + k``.
        perm: (S,) int64 natural -> sorted sample order, or None when they coincide (N = 1).
        num_rows: B*N*R rows of the feature table.
        batch_size, num_cameras, branches: B, N, K.
        grid_shape: (Z, Y, X).
        level_shapes: (h_l, w_l) per level.
    """

    feat_index: torch.Tensor
    feat_weight: torch.Tensor
    depth_index: torch.Tensor
    depth_weight: torch.Tensor
    depth_offsets: tuple[int, ...]
    out_row: torch.Tensor
    occ_index: torch.Tensor
    sample_rows: torch.Tensor
    sample_bags: torch.Tensor
    offsets: torch.Tensor
    perm: torch.Tensor | None
    num_rows: int
    batch_size: int
    num_cameras: int
    branches: int
    grid_shape: tuple[int, int, int]
    level_shapes: tuple[tuple[int, int], ...]
    _memo: dict = field(default_factory=dict, repr=False)

    def weights(self, name: str, dtype: torch.dtype) -> torch.Tensor:
        """``feat_weight`` or ``depth_weight`` in ``dtype`` (cast once per dtype, then reused)."""
        key = (name, dtype)
        if key not in self._memo:
            with torch.inference_mode(False):  # a normal tensor even when first asked for in inference mode
                self._memo[key] = getattr(self, name).to(dtype)
        return self._memo[key]

    def transposed(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The gather transposed, for the feature gradient: samples grouped by table row (built on first use).

        Returns:
            ``(order, bags, offsets)``: (S,) positions of the sorted samples grouped by table row, (S,) their bags,
            and (num_rows,) the first entry of every table row.
        """
        if "t" not in self._memo:
            order = torch.argsort(self.sample_rows, stable=True)  # (only called from the backward, never inference)
            counts = torch.bincount(self.sample_rows, minlength=self.num_rows)
            self._memo["t"] = (order, self.sample_bags[order], torch.cumsum(counts, 0) - counts)
        return self._memo["t"]

    @property
    def num_levels(self) -> int:
        return len(self.level_shapes)

    @property
    def num_voxels(self) -> int:
        """Q, the (camera, voxel in view) pairs."""
        return int(self.out_row.numel())

    @property
    def nbytes(self) -> int:
        """Bytes held by the LUT tensors (without the lazily built transposed gather)."""
        ts = [self.feat_index, self.feat_weight, self.depth_index, self.depth_weight, self.out_row, self.occ_index,
              self.sample_rows, self.sample_bags, self.offsets] + ([self.perm] if self.perm is not None else [])
        return sum(t.numel() * t.element_size() for t in ts)


@torch.no_grad()
def combine_luts(cameras: Sequence[CameraLUT], batch_size: int, num_cameras: int, grid: Grid,
                 level_shapes: Sequence[tuple[int, int]], branches: int) -> LiftLUT:
    """Stack per-camera LUTs (index ``b * N + n``) into the batch LUT with ``branches`` output branches."""
    z, y, x = grid.nz, grid.ny, grid.nx
    v = z * y * x
    k = int(branches)
    nlev = len(level_shapes)
    rows = sum(h * w for h, w in level_shapes)
    vol = [grid.depth_bins * h * w for h, w in level_shapes]  # depth values per camera and level
    ncam = batch_size * num_cameras
    depth_offsets, off = [], 0
    for n_l in vol:
        depth_offsets.append(off)
        off += ncam * n_l
    cam = torch.cat([torch.full_like(c.voxel, i) for i, c in enumerate(cameras)])  # (Q,) camera b * N + n
    frame = torch.div(cam, num_cameras, rounding_mode="floor")  # (Q,) b
    out_row = frame * v + torch.cat([c.out_pos for c in cameras])  # (Q,)
    feat_index = torch.cat([c.feat_index for c in cameras]) + (cam * rows)[:, None, None]  # (Q, L, 4)
    lev_off = torch.tensor(depth_offsets, device=cam.device)[None, :, None]  # (1, L, 1)
    lev_vol = torch.tensor(vol, device=cam.device)[None, :, None]
    depth_index = torch.cat([c.depth_index for c in cameras]) + lev_off + cam[:, None, None] * lev_vol  # (Q, L, 8)
    q = out_row.numel()
    # samples (q, branch, level, corner): the same feature rows for every branch, bag = out_row * K + branch
    sample_rows = feat_index[:, None].expand(q, k, nlev, 4).reshape(-1)  # (S,), S = Q * K * L * 4
    bag = out_row[:, None] * k + torch.arange(k, device=cam.device)[None]  # (Q, K)
    sample_bags = bag.repeat_interleave(nlev * 4, dim=1).reshape(-1)  # (Q, K * L * 4) -> (S,)
    perm = None
    if num_cameras > 1:
        perm = torch.argsort(sample_bags, stable=True)
        sample_rows, sample_bags = sample_rows[perm], sample_bags[perm]
    counts = torch.bincount(sample_bags, minlength=batch_size * v * k)  # (B*V*K,) samples per bag
    return LiftLUT(
        feat_index=feat_index, feat_weight=torch.cat([c.feat_weight for c in cameras]), depth_index=depth_index,
        depth_weight=torch.cat([c.depth_weight for c in cameras]), depth_offsets=tuple(depth_offsets),
        out_row=out_row, occ_index=frame * v + torch.cat([c.voxel for c in cameras]), sample_rows=sample_rows,
        sample_bags=sample_bags, offsets=torch.cumsum(counts, 0) - counts, perm=perm, num_rows=ncam * rows,
        batch_size=batch_size, num_cameras=num_cameras, branches=k, grid_shape=(z, y, x),
        level_shapes=tuple((int(h), int(w)) for h, w in level_shapes),
    )


def batch_lut(cache: CalibrationCache, grid: Grid, img_T_radar: torch.Tensor, image_shape: tuple[int, int],
              level_shapes: Sequence[tuple[int, int]], branches: int = 1,
              dtype: torch.dtype = torch.float32) -> LiftLUT:
    """The batch LUT for these calibrations (B, N, 4, 4), shapes, branch count and feature dtype, from ``cache``.

    One :class:`CameraLUT` per camera and setting (grid, image shape, level shapes, float64 features or not; the
    branch count only changes how they are combined, so it is the cache's batch slot).
    """
    level_shapes = tuple((int(h), int(w)) for h, w in level_shapes)
    float64 = dtype == torch.float64
    setting = ("lut", grid, tuple(int(s) for s in image_shape), level_shapes, float64)
    return cache.get(
        img_T_radar, setting, slot=branches,
        camera=lambda t: camera_lut(grid, t, image_shape, level_shapes, float64=float64),
        combine=lambda cams, b, n: combine_luts(cams, b, n, grid, level_shapes, branches))


# --- per frame -----------------------------------------------------------------------------------------------------
def sample_volumes(volumes: Sequence[torch.Tensor], lut: LiftLUT, levels: Sequence[int] | None = None) -> torch.Tensor:
    """Trilinear samples of per-level (B, N, D, h_l, w_l) volumes at every (camera, voxel in view) of the LUT.

    Equals ``sample_depth_literal`` at those voxels; used for the depth probabilities and CRN's frustum occupancy.
    ``take`` of the 8 taps and a weighted sum (the backward is a serial ``put_`` accumulate of Q*L*8 values).

    Args:
        volumes: one (B, N, D, h_l, w_l) volume per entry of ``levels``.
        lut: the batch LUT.
        levels: which LUT levels the volumes live on (default: all, in order).

    Returns:
        (Q, len(levels)) samples, in the volumes' dtype promoted to at least float32.
    """
    dtype = torch.promote_types(volumes[0].dtype, torch.float32)
    flat = torch.cat([v.reshape(-1) for v in volumes]).to(dtype)  # (sum B N D h w,)
    idx, w = lut.depth_index, lut.weights("depth_weight", dtype)  # (Q, L, 8) each
    if levels is not None and list(levels) != list(range(lut.num_levels)):
        # the chosen levels' taps, re-based from the full concatenation onto the smaller table of ``volumes``
        starts, off = [], 0
        for l, v in zip(levels, volumes):
            starts.append(lut.depth_offsets[l] - off)
            off += v.numel()
        idx = idx[:, list(levels)] - torch.tensor(starts, device=idx.device)[None, :, None]  # (Q, L', 8)
        w = w[:, list(levels)]
    return (flat.take(idx) * w).sum(-1)  # (Q, L', 8) -> (Q, L')


def feature_table(image_feats: Sequence[torch.Tensor]) -> torch.Tensor:
    """Per level (B, N, C, h_l, w_l) -> the (B*N*sum_l h_l w_l, C) table: row ``(b N + n) R + off_l + i w_l + j``."""
    c = image_feats[0].shape[2]
    table = torch.cat([rearrange(f, "b n c h w -> (b n) (h w) c") for f in image_feats], dim=1)  # (B*N, R, C)
    return table.reshape(-1, c)  # (B*N, R, C) -> (B*N*R, C)


def _sample_weights(lut: LiftLUT, scales: Sequence[torch.Tensor | None], dtype: torch.dtype) -> torch.Tensor:
    """(S,) per-sample weights ``bilinear * scale_k`` in bag order."""
    bil = lut.weights("feat_weight", dtype)  # (Q, L, 4)
    per_branch = [bil if s is None else bil * s.to(dtype)[..., None] for s in scales]  # each (Q, L, 4)
    psw = torch.stack(per_branch, dim=1).reshape(-1)  # (Q, K, L, 4) -> (S,) natural order
    return psw if lut.perm is None else psw[lut.perm]


class _Gather(torch.autograd.Function):
    """``out[bag] = sum_{s in bag} w_s * table[row_s]`` with ``w = bilinear * scale_k``; sort-free backward.

    Forward is one ``embedding_bag``. Backward: the table gradient is the transposed gather (an ``embedding_bag`` of
    the output gradient over the samples grouped by table row, precomputed once per LUT, so no per-step sort as in
    ``embedding_bag``'s own backward); the scale gradients use ``d out_k(q) / d scale_k(q, l) = S_l(q)``, the
    bilinear sample of level l, computed level by level (one (Q, C) buffer at a time).
    """

    @staticmethod
    def forward(ctx, table, lut, *scales):
        psw = _sample_weights(lut, scales, table.dtype)
        out = F.embedding_bag(lut.sample_rows, table, lut.offsets, mode="sum", per_sample_weights=psw)
        ctx.lut = lut
        ctx.scale_shapes = [None if s is None else s.shape for s in scales]
        ctx.save_for_backward(table, psw)  # the scales enter only through psw; their shapes suffice
        return out  # (B*V*K, C)

    @staticmethod
    def backward(ctx, grad):
        lut = ctx.lut
        table, psw = ctx.saved_tensors
        grad = grad.contiguous()
        grad_table = None
        if ctx.needs_input_grad[0]:
            order, bags, offsets = lut.transposed()
            grad_table = F.embedding_bag(bags, grad, offsets, mode="sum", per_sample_weights=psw[order])
        need = [ctx.needs_input_grad[2 + k] for k in range(len(ctx.scale_shapes))]
        grads: list[torch.Tensor | None] = [None] * len(need)
        if any(need):
            with torch.autocast(grad.device.type, enabled=False):  # keep the dot products out of an enclosing autocast
                grads = _scale_grads(lut, table, grad, ctx.scale_shapes, need)
        return (grad_table, None, *grads)


def _scale_grads(lut: LiftLUT, table: torch.Tensor, grad: torch.Tensor, shapes, need) -> list[torch.Tensor | None]:
    """Gradients of the branch scales: ``<g_k(q), S_l(q)>`` per level, or ``<g_k(q), sum_l S_l(q)>`` per voxel.

    Args:
        grad: (B*V*K, C) output gradient.
        shapes: per branch the scale's shape ((Q, L) or (Q, 1)) or None; need: per branch whether to compute it.

    Returns:
        Per branch a gradient shaped like its scale, or None.
    """
    k_all, c = lut.branches, table.shape[1]
    rows = grad.view(-1, k_all, c)  # (B*V*K, C) -> (B*V, K, C)
    # (Q, C) output gradient of branch k at the voxels in view
    g = {k: rows[:, k].index_select(0, lut.out_row) for k, n in enumerate(need) if n}
    bil = lut.weights("feat_weight", table.dtype)  # (Q, L, 4)
    levelwise = [k for k in g if shapes[k][-1] != 1]  # per-level scales (the depth probability)
    voxelwise = [k for k in g if shapes[k][-1] == 1]  # per-voxel scales (an occupancy)
    dots: dict[int, list[torch.Tensor]] = {k: [] for k in levelwise}
    plain = None
    for lvl in range(lut.num_levels):
        # S_l: (Q, C) bilinear sample of level l at every voxel in view (one level at a time in memory)
        s_l = F.embedding_bag(lut.feat_index[:, lvl], table, mode="sum", per_sample_weights=bil[:, lvl])
        for k in levelwise:
            dots[k].append(torch.linalg.vecdot(g[k], s_l, dim=1))  # d/dP_l = <g_k, S_l>
        if voxelwise:
            plain = s_l if plain is None else plain.add_(s_l)  # (Q, C) sum_l S_l
    out: list[torch.Tensor | None] = [None] * len(need)
    for k in levelwise:
        out[k] = torch.stack(dots[k], dim=1)  # (Q, L)
    for k in voxelwise:
        out[k] = torch.linalg.vecdot(g[k], plain, dim=1)[:, None]  # d/dO = <g_k, sum_l S_l>, (Q, 1)
    return out


@dataclass(frozen=True)
class LiftResult:
    """The output of :func:`gather_lift`; both fields are views of one (B*Y*X*Z*K, C) buffer.

    Attributes:
        folded: (B, Z*K*C, Y, X) in ``torch.channels_last`` memory format, channel ``z * K*C + k*C + c``
            (:meth:`HeightCompression.fold` of ``voxels``): the height compression's input.
        voxels: (B, K*C, Z, Y, X) strided view, channel ``k*C + c`` = branch k's channel c.
    """

    folded: torch.Tensor
    voxels: torch.Tensor


def gather_lift(image_feats: Sequence[torch.Tensor], lut: LiftLUT,
                scales: Sequence[torch.Tensor | None]) -> LiftResult:
    """``sum_{n, l, corner} w_corner * scale_k * F_l[corner]`` for every branch k, in one ``embedding_bag``.

    Args:
        image_feats: per level (B, N, C, h_l, w_l).
        lut: from :func:`batch_lut` with ``branches == len(scales)``.
        scales: per branch, a (Q, L) per-(camera voxel, level) factor (e.g. the sampled depth probability), a (Q, 1)
            per-voxel factor broadcast over levels (e.g. an occupancy), or None for 1 (plain sampling).

    Returns:
        :class:`LiftResult` in the features' dtype.
    """
    b, n, c = image_feats[0].shape[:3]
    shapes = tuple(tuple(f.shape[-2:]) for f in image_feats)
    if (b, n, len(scales)) != (lut.batch_size, lut.num_cameras, lut.branches) or shapes != lut.level_shapes:
        raise ValueError(f"fast lift: inputs (B, N, branches) = {(b, n, len(scales))}, levels {shapes}, but the LUT "
                         f"was built for {(lut.batch_size, lut.num_cameras, lut.branches)}, {lut.level_shapes}")
    table = feature_table(image_feats)
    out = _Gather.apply(table, lut, *scales)  # (B*Y*X*Z*K, C)
    z, y, x = lut.grid_shape
    k = lut.branches
    nhwc = out.view(b, y, x, z * k * c)  # bag ((b Y + y) X + x) Z K + z K + k -> (B, Y, X, Z*K*C)
    folded = nhwc.permute(0, 3, 1, 2)  # (B, Y, X, Z*K*C) -> (B, Z*K*C, Y, X), channels_last strides
    voxels = out.view(b, y, x, z, k * c).permute(0, 4, 3, 1, 2)  # (B, Y, X, Z, K*C) -> (B, K*C, Z, Y, X)
    return LiftResult(folded=folded, voxels=voxels)


def level_shapes(inp) -> tuple[tuple[int, int], ...]:
    """(h_l, w_l) of every level of a :class:`~lxl.view_transform.base.ViewTransformInput`."""
    return tuple((int(f.shape[-2]), int(f.shape[-1])) for f in inp.image_feats)


def get_lut(cache: CalibrationCache, grid: Grid, inp, branches: int) -> LiftLUT:
    """The cached LUT of a :class:`~lxl.view_transform.base.ViewTransformInput` (its calibration, shapes, dtype)."""
    return batch_lut(cache, grid, inp.img_T_radar, inp.image_shape, level_shapes(inp), branches=branches,
                     dtype=inp.image_feats[0].dtype)


def occupancy_scale(occupancy: torch.Tensor, lut: LiftLUT) -> torch.Tensor:
    """(B, Z, Y, X) voxel occupancy -> (Q, 1) per (camera, voxel in view) scale for :func:`gather_lift`."""
    return occupancy.reshape(-1)[lut.occ_index][:, None]  # (B*Z*Y*X,) -> (Q, 1)


def lift_fast(cache: CalibrationCache, grid: Grid, inp, branches: tuple[str, ...],
              occupancy: torch.Tensor | None = None, occupancy_level: int | None = None) -> LiftResult:
    """:func:`~lxl.view_transform.lift.lift_literal` from the cached LUT, all branches in ONE ``embedding_bag``.

    Per branch the scale of :func:`gather_lift`: ``"plain"`` 1, ``"depth"`` the sampled depth probability (Q, L),
    ``"occupancy"`` the (B, Z, Y, X) voxel occupancy at the voxel (Q, 1), ``"frustum_occupancy"`` the (B, N, D, h, w)
    occupancy of level ``occupancy_level`` sampled with the same trilinear taps as the depth (Q, 1).

    Returns:
        :class:`LiftResult` with ``len(branches)`` branches: ``folded`` (B, Z*K*C, Y, X), ``voxels`` (B, K*C, Z, Y, X).
    """
    branches = check_branches(branches)
    lut = get_lut(cache, grid, inp, branches=len(branches))
    depth = sample_volumes(inp.depth, lut) if DEPTH_WEIGHTED in branches else None  # (Q, L)
    scales: list[torch.Tensor | None] = []
    for kind in branches:
        if kind == DEPTH_WEIGHTED:
            scales.append(depth)
        elif kind == OCCUPANCY:
            scales.append(occupancy_scale(occupancy, lut))  # (Q, 1)
        elif kind == FRUSTUM_OCCUPANCY:
            scales.append(sample_volumes([occupancy], lut, levels=[occupancy_level]))  # (Q, 1): the depth's taps
        else:
            scales.append(None)  # plain: weight 1
    return gather_lift(inp.image_feats, lut, scales)


class SamplingLift:
    """The sampling family's lift, composed once and held by each of its plugins (not a module: no parameters).

    Args:
        grid: the voxel grid.
        branches: the branch kinds (:mod:`lxl.view_transform.lift`), concatenated over channels in this order.
        impl: ``"fast"`` (:func:`lift_fast`) or ``"literal"`` (:func:`~lxl.view_transform.lift.lift_literal`),
            validated by the plugin (:meth:`~lxl.view_transform.base.ViewTransform.select_impl`).
        cache_size: calibrations whose LUT is kept.
        occupancy_level: the level whose frustum a ``"frustum_occupancy"`` lives on.

    Attributes:
        cache: the :class:`~lxl.view_transform.cache.CalibrationCache` of LUTs (not in the state dict).
    """

    def __init__(self, grid: Grid, branches: tuple[str, ...], impl: str, cache_size: int,
                 occupancy_level: int | None = None) -> None:
        self.grid, self.branches, self.impl = grid, check_branches(branches), impl
        self.occupancy_level = occupancy_level
        self.cache = CalibrationCache(cache_size)

    @property
    def channels_factor(self) -> int:
        """K: the lifted voxels have K * C_I channels per height bin."""
        return len(self.branches)

    def __call__(self, inp, occupancy: torch.Tensor | None = None) -> LiftResult:
        """The height compression's input and the voxels.

        Returns:
            :class:`LiftResult`: ``folded`` (B, Z*K*C, Y, X), ``voxels`` (B, K*C, Z, Y, X) (on the fast path
            views of one buffer; on the literal path ``folded`` is :func:`~lxl.view_transform.lift.fold_height`
            of ``voxels``).
        """
        if self.impl == "literal":
            vox = lift_literal(self.grid, inp, self.branches, occupancy)
            return LiftResult(folded=fold_height(vox), voxels=vox)
        return lift_fast(self.cache, self.grid, inp, self.branches, occupancy, self.occupancy_level)


__all__ = ["CameraLUT", "LiftLUT", "LiftResult", "SamplingLift", "batch_lut", "camera_lut", "combine_luts",
           "feature_table", "gather_lift", "get_lut", "level_shapes", "lift_fast", "occupancy_scale",
           "sample_volumes"]
