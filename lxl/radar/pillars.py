"""Radar pillars: padded radar points -> pillar BEV map (PointPillars, Lang et al., CVPR 2019).

LXL (Xiong et al., IEEE T-IV 2023, Sec. III-B "Radar Branch") pillarises the 4D-radar cloud as PointPillars does,
with mmdet3d's modules: mmcv's hard ``Voxelization``, ``PillarFeatureNet`` (``legacy=False``) and
``PointPillarsScatter``. This file restates those three steps in plain torch:

1. :func:`hard_pillarize`: each point goes to the pillar ``floor((p - min) / size)`` (one z bin spanning the whole
   z range); points outside the range are dropped; per frame, first come first served in point order, at most
   ``max_points_per_pillar`` points per pillar and ``max_pillars`` pillars, pillars ordered by first appearance.
2. :class:`PillarFeatureNet`: raw features + cluster offsets + pillar-centre offsets, a shared
   Linear-BN-ReLU per point and a max over the pillar's point slots.
3. :class:`PointPillarsScatter`: pillar features written into a dense (B, C, Y, X) canvas.

Shapes: points (B, P, F) + mask (B, P) -> :class:`Pillars` (points (M, T, F), num_points (M,), coords (M, 4)
= (b, z, y, x)) -> pillar features (M, C) -> BEV (B, C, pillar_ny, pillar_nx) with the axes of
:mod:`lxl.geometry.grid` (X along radar +x, index 0 at the range minimum). M = pillars of the whole batch,
T = ``max_points_per_pillar``.
"""

from collections.abc import Sequence
from typing import NamedTuple

import einops
import torch
from torch import Tensor, nn

from lxl.geometry.grid import Grid

#: mmdet3d's ``norm_cfg`` for the PFN and the SECOND backbone / neck: ``BN(eps=1e-3, momentum=0.01)``.
BN_EPS = 1e-3
BN_MOMENTUM = 0.01


class Pillars(NamedTuple):
    """Hard pillarisation of a batch (mmcv ``Voxelization`` output with the batch index prepended to coords).

    Attributes:
        points: (M, T, F) the pillars' points in arrival order, zero in unused slots.
        num_points: (M,) int64 number of used slots, in ``[1, T]``.
        coords: (M, 4) int32 ``(b, z, y, x)`` pillar indices (``z`` is always 0). Pillars are grouped by frame
            and, within a frame, ordered by the first appearance of one of their points.
    """

    points: Tensor
    num_points: Tensor
    coords: Tensor


def _as_pair(value: int | Sequence[int], name: str) -> tuple[int, int]:
    """``n`` -> ``(n, n)``; ``(train, eval)`` -> itself (Hydra lists included)."""
    if isinstance(value, int):
        return (value, value)
    pair = tuple(int(v) for v in value)
    if len(pair) != 2:
        raise ValueError(f"radar pillars: {name}={value!r}, expected an int or a (train, eval) pair")
    return pair  # type: ignore[return-value]


def hard_pillarize(points: Tensor, mask: Tensor, grid: Grid, max_points_per_pillar: int = 10,
                   max_pillars: int = 16000) -> Pillars:
    """Hard pillarisation with mmcv ``Voxelization`` semantics, vectorised over points and frames.

    A point is kept when ``mask`` is set and ``0 <= floor((p - min) / size) < n`` along x, y and z, where the
    single z bin has the size of the whole z range (so ``z_min <= z < z_max`` up to float32 rounding, as in
    mmcv's float32 kernel). Within each frame, points are taken in order: a point opens a new pillar if the frame
    has fewer than ``max_pillars`` pillars (otherwise it is dropped) and is stored if its pillar holds fewer than
    ``max_points_per_pillar`` points. The computation is deterministic.

    Args:
        points: (B, P, F) zero-padded points; the first three features are x, y, z (radar frame, metres).
        mask: (B, P) bool, True for real points.
        grid: gives ``pcr``, ``pillar_size`` and the pillar counts ``pillar_nx``, ``pillar_ny``.
        max_points_per_pillar: T, the slots per pillar.
        max_pillars: the most pillars per frame.

    Returns:
        :class:`Pillars` with M = the number of kept pillars over the batch (possibly 0).
    """
    if points.dim() != 3 or points.shape[-1] < 3 or mask.shape != points.shape[:2]:
        raise ValueError(f"hard_pillarize: expected points (B, P, F>=3) and mask (B, P), got "
                         f"{tuple(points.shape)} and {tuple(mask.shape)}")
    B, P, F = points.shape
    T, nx, ny = max_points_per_pillar, grid.pillar_nx, grid.pillar_ny
    device = points.device
    x0, y0, z0, _, _, z1 = grid.pcr
    # mmcv computes the index in float32 from float32 range and size; do the same in the points' dtype.
    lo = torch.tensor((x0, y0, z0), dtype=points.dtype, device=device)
    size = torch.tensor((*grid.pillar_size, z1 - z0), dtype=points.dtype, device=device)
    extent = torch.tensor((nx, ny, 1), dtype=points.dtype, device=device)
    cell = torch.floor((points[..., :3] - lo) / size)  # (B, P, 3) float (x, y, z) indices
    valid = mask.bool() & ((cell >= 0) & (cell < extent)).all(dim=-1)  # (B, P); NaN coordinates fail too

    b_idx, p_idx = valid.nonzero(as_tuple=True)  # (Nv,) each, row-major: frame by frame, in point order
    n_valid = b_idx.numel()
    ixy = cell[b_idx, p_idx, :2].long()  # (Nv, 2) (x, y)
    key = (b_idx * ny + ixy[:, 1]) * nx + ixy[:, 0]  # (Nv,) flat (b, y, x); frame is the most significant part

    # Pillars ordered by first appearance. A stable sort by key puts each pillar's points together, in arrival
    # order, so the first point of a group is the pillar's first appearance.
    key_sorted, perm = torch.sort(key, stable=True)  # (Nv,) each
    new_group = torch.ones_like(key_sorted, dtype=torch.bool)
    new_group[1:] = key_sorted[1:] != key_sorted[:-1]
    group_of_sorted = torch.cumsum(new_group.long(), 0) - 1  # (Nv,) group id (in key order) of each sorted point
    first_point = perm[new_group]  # (U,) arrival index of each group's first point
    group_key = key_sorted[new_group]  # (U,)
    order = torch.argsort(first_point)  # (U,) groups by first appearance (distinct values: no ties)
    rank = torch.empty_like(order)
    rank[order] = torch.arange(order.numel(), device=device)  # (U,) group id -> pillar id by first appearance
    pillar_key = group_key[order]  # (U,) key of each pillar, by first appearance
    pillar_count = torch.bincount(group_of_sorted, minlength=order.numel())[order]  # (U,)

    # Slot of each point inside its pillar: its position within its (arrival-ordered) group.
    start_pos = torch.nonzero(new_group).squeeze(1)  # (U,) sorted position where each group starts
    slot_sorted = torch.arange(n_valid, device=device) - start_pos[group_of_sorted]  # (Nv,)
    slot = torch.empty_like(slot_sorted)
    slot[perm] = slot_sorted  # (Nv,) back to arrival order
    pillar_of_point = torch.empty_like(slot_sorted)
    pillar_of_point[perm] = rank[group_of_sorted]  # (Nv,) pillar id (first-appearance order) of each point

    # Per-frame cap on pillars: pillars are grouped by frame, so the rank within a frame is id - frame start.
    pillar_b = torch.div(pillar_key, nx * ny, rounding_mode="floor")  # (U,)
    frame_count = torch.bincount(pillar_b, minlength=B)  # (B,)
    frame_start = torch.cumsum(frame_count, 0) - frame_count  # (B,)
    rank_in_frame = torch.arange(pillar_key.numel(), device=device) - frame_start[pillar_b]  # (U,)
    keep_pillar = rank_in_frame < max_pillars  # (U,)
    new_id = torch.cumsum(keep_pillar.long(), 0) - 1  # (U,) compact index among kept pillars
    M = int(keep_pillar.sum())

    keep_point = keep_pillar[pillar_of_point] & (slot < T)  # (Nv,)
    out = points.new_zeros(M, T, F)
    out[new_id[pillar_of_point[keep_point]], slot[keep_point]] = points[b_idx[keep_point], p_idx[keep_point]]

    kept_key = pillar_key[keep_pillar]  # (M,)
    yx = kept_key % (nx * ny)
    coords = torch.stack([pillar_b[keep_pillar], torch.zeros_like(kept_key),
                          torch.div(yx, nx, rounding_mode="floor"), yx % nx], dim=1).to(torch.int32)  # (M, 4)
    num_points = pillar_count[keep_pillar].clamp(max=T)  # (M,)
    return Pillars(out, num_points, coords)


class PFNLayer(nn.Module):
    """One mmdet3d ``PFNLayer``: shared ``Linear(bias=False)`` + ``BN1d`` + ReLU per point slot, max over slots.

    As in mmdet3d, the batch norm sees every slot (padding slots included) and the max runs over all T slots.
    A non-last layer outputs ``out_channels // 2`` per slot and concatenates the pillar max back onto every slot.

    Args:
        in_channels: per-slot input width.
        out_channels: output width (the last layer's pillar feature width).
        last_layer: whether this is the last layer (returns (M, C) instead of (M, T, C)).
    """

    #: False: the batch norm runs on the (M, u, T) view, as mmdet3d's; True (:func:`lxl.model.set_fast_kernels`):
    #: on the (M*T, u) rows, the same statistics over the same M*T values summed in another order (equal within
    #: fp32 rounding, and faster on the CPU, where the strided (M, u, T) form takes a slow kernel)
    fast_kernel = False

    def __init__(self, in_channels: int, out_channels: int, last_layer: bool = False) -> None:
        super().__init__()
        self.last_layer = last_layer
        units = out_channels if last_layer else out_channels // 2
        self.linear = nn.Linear(in_channels, units, bias=False)
        self.norm = nn.BatchNorm1d(units, eps=BN_EPS, momentum=BN_MOMENTUM)

    def forward(self, x: Tensor) -> Tensor:
        """(M, T, Cin) -> (M, C) for the last layer, else (M, T, C)."""
        y = self.linear(x)  # (M, T, u)
        if y.shape[0] == 0:
            pass  # no pillars at all: skip BN (it would count an empty batch)
        elif self.fast_kernel:  # (M, T, u) -> (M*T, u): BatchNorm1d normalises dim 1 of the rows
            y = self.norm(y.reshape(-1, y.shape[2])).view(y.shape)
        else:
            y = einops.rearrange(y, "m t u -> m u t")  # (M, T, u) -> (M, u, T): BatchNorm1d normalises dim 1
            y = einops.rearrange(self.norm(y), "m u t -> m t u")  # (M, u, T) -> (M, T, u)
        y = torch.relu(y)
        y_max = y.max(dim=1).values  # (M, u)
        if self.last_layer:
            return y_max
        return torch.cat([y, y_max.unsqueeze(1).expand_as(y)], dim=2)  # max (M, u) -> (M, T, u); cat (M, T, 2u)


class PillarFeatureNet(nn.Module):
    """mmdet3d ``PillarFeatureNet`` (``legacy=False``, cluster and voxel centres on, no distance, max mode).

    Each point slot gets ``[raw F, xyz - mean xyz of the pillar's points, xyz - pillar centre]`` (F + 6), with the
    centre ``coord * size + size / 2 + min`` for x, y and z (the z centre is that of the single z bin); padding
    slots are zeroed, then the :class:`PFNLayer` stack runs.

    Args:
        in_features: F, raw point features (x, y, z first).
        grid: pillar sizes and range.
        feat_channels: widths of the PFN layers (mmdet3d ``feat_channels``); non-last widths must be even.
    """

    def __init__(self, in_features: int, grid: Grid, feat_channels: Sequence[int]) -> None:
        super().__init__()
        widths = [int(in_features) + 6, *(int(c) for c in feat_channels)]
        if len(widths) < 2:
            raise ValueError("PillarFeatureNet: feat_channels is empty, expected at least one layer width")
        for c in widths[1:-1]:
            if c % 2:
                raise ValueError(f"PillarFeatureNet: feat_channels={tuple(feat_channels)}: a non-last width ({c}) "
                                 "must be even (it is two halves: per point and the pillar max)")
        self.in_features = int(in_features)
        self.pfn_layers = nn.ModuleList(
            PFNLayer(widths[i], widths[i + 1], last_layer=i == len(widths) - 2) for i in range(len(widths) - 1))
        self.out_channels = widths[-1]
        x0, y0, z0, _, _, z1 = grid.pcr
        # mmdet3d keeps these as python floats: centre = coord * size + (size / 2 + min).
        self.size = (float(grid.pillar_size[0]), float(grid.pillar_size[1]), float(z1 - z0))
        self.offset = tuple(s / 2 + m for s, m in zip(self.size, (x0, y0, z0)))

    def decorate(self, points: Tensor, num_points: Tensor, coords: Tensor) -> Tensor:
        """Per-slot input features.

        Args:
            points: (M, T, F) pillar points, zero in unused slots.
            num_points: (M,) used slots.
            coords: (M, 4) ``(b, z, y, x)``.

        Returns:
            (M, T, F + 6): raw, cluster offsets (x, y, z), centre offsets (x, y, z); unused slots are 0.
        """
        xyz = points[..., :3]  # (M, T, 3)
        count = num_points.to(points.dtype).view(-1, 1, 1)  # (M,) -> (M, 1, 1) to broadcast over slots and xyz
        mean = xyz.sum(dim=1, keepdim=True) / count  # (M, 1, 3); unused slots are zero, so the sum is of real points
        cxyz = coords[:, [3, 2, 1]].to(points.dtype)  # (M, 3) (b, z, y, x) -> (x, y, z) indices
        size = torch.tensor(self.size, dtype=points.dtype, device=points.device)
        offset = torch.tensor(self.offset, dtype=points.dtype, device=points.device)
        centre = cxyz * size + offset  # (M, 3)
        feats = torch.cat([points, xyz - mean, xyz - centre.unsqueeze(1)], dim=-1)  # (M, T, F + 6)
        used = torch.arange(points.shape[1], device=points.device) < num_points.unsqueeze(1)  # (M, T)
        return feats * used.unsqueeze(-1).to(feats.dtype)

    def forward(self, points: Tensor, num_points: Tensor, coords: Tensor) -> Tensor:
        """(M, T, F), (M,), (M, 4) -> (M, out_channels) pillar features."""
        if points.shape[-1] != self.in_features:
            raise ValueError(f"PillarFeatureNet: points have {points.shape[-1]} features, built for "
                             f"in_features={self.in_features}")
        x = self.decorate(points, num_points, coords)
        for layer in self.pfn_layers:
            x = layer(x)
        return x


class PointPillarsScatter(nn.Module):
    """mmdet3d ``PointPillarsScatter``: ``canvas[b, :, y, x] = feature`` on a zero canvas.

    Args:
        ny: canvas height (pillars along y).
        nx: canvas width (pillars along x).
    """

    def __init__(self, ny: int, nx: int) -> None:
        super().__init__()
        self.ny, self.nx = int(ny), int(nx)

    def forward(self, feats: Tensor, coords: Tensor, batch_size: int) -> Tensor:
        """Scatter pillar features.

        Args:
            feats: (M, C) pillar features.
            coords: (M, 4) ``(b, z, y, x)``; at most one pillar per ``(b, y, x)``.
            batch_size: B.

        Returns:
            (B, C, ny, nx) BEV map, zero where there is no pillar.
        """
        c = coords.long()
        flat = (c[:, 0] * self.ny + c[:, 2]) * self.nx + c[:, 3]  # (M,) index into (B, ny, nx)
        canvas = feats.new_zeros(batch_size * self.ny * self.nx, feats.shape[1])  # (B*ny*nx, C)
        canvas[flat] = feats
        # (B*ny*nx, C) -> (B, C, ny, nx): rows are row-major (b, y, x) cells
        return einops.rearrange(canvas, "(b y x) c -> b c y x", b=batch_size, y=self.ny, x=self.nx)


class PillarEncoder(nn.Module):
    """Radar points -> pillar BEV: :func:`hard_pillarize` + :class:`PillarFeatureNet` + :class:`PointPillarsScatter`.

    Args:
        in_features: F, point features per point (x, y, z first).
        grid: the shared grid (range, pillar size, pillar counts).
        max_points_per_pillar: T (LXL/VoD: 10).
        max_pillars: most pillars per frame, ``(train, eval)`` chosen by ``self.training``, or one int for both
            (LXL/VoD: (16000, 40000)).
        feat_channels: PFN widths (LXL/VoD: (64,)).

    Attributes:
        out_channels: C of the BEV map (the last PFN width).
    """

    def __init__(self, in_features: int, grid: Grid, max_points_per_pillar: int, max_pillars: int | Sequence[int],
                 feat_channels: Sequence[int]) -> None:
        super().__init__()
        self.grid = grid
        self.max_points_per_pillar = int(max_points_per_pillar)
        self.max_pillars = _as_pair(max_pillars, "max_pillars")
        self.pfn = PillarFeatureNet(in_features, grid, feat_channels)
        self.scatter = PointPillarsScatter(grid.pillar_ny, grid.pillar_nx)
        self.out_channels = self.pfn.out_channels

    @property
    def pillar_cap(self) -> int:
        """The per-frame pillar cap of the current mode (train or eval)."""
        return self.max_pillars[0] if self.training else self.max_pillars[1]

    def pillarize(self, points: Tensor, mask: Tensor) -> Pillars:
        """(B, P, F), (B, P) -> :class:`Pillars` (M pillars over the batch)."""
        return hard_pillarize(points, mask, self.grid, self.max_points_per_pillar, self.pillar_cap)

    def forward(self, points: Tensor, mask: Tensor) -> Tensor:
        """Encode a padded batch of radar points.

        Args:
            points: (B, P, F) zero-padded points (x, y, z first).
            mask: (B, P) bool, True for real points.

        Returns:
            (B, out_channels, pillar_ny, pillar_nx) pillar BEV map.
        """
        return self.encode(self.pillarize(points, mask), points.shape[0])

    def encode(self, pillars: Pillars, batch_size: int) -> Tensor:
        """The pillar feature net and the scatter of a pillarisation (the exported graph starts here)."""
        feats = self.pfn(pillars.points, pillars.num_points, pillars.coords)  # (M, C)
        return self.scatter(feats, pillars.coords, batch_size)
