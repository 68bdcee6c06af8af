"""``lxl_occupancy`` — LXL's radar occupancy-assisted depth-based sampling (paper Sec. III-D, Fig. 3).

Two lifted copies of the sampled image features are concatenated over channels before height compression:
the depth-assisted ``F' = sum_l F_l * D_l`` (as ``depth_sampling``) and the radar-occupancy-assisted
``F'' = (sum_l F_l) * O``, where ``O`` (B, Z, Y, X) is the radar 3-D occupancy predicted from the radar BEV
by the occupancy net (``Sigmoid(Conv1x1 C_P -> Z)``, unsupervised). ``O`` does not depend on the level, so
``sum_l (F_l * O) = (sum_l F_l) * O``.

``impl: literal`` is the ``grid_sample`` formula (the oracle); ``impl: fast`` (default) computes both branches in
ONE ``embedding_bag`` over all levels from a look-up table cached per calibration, with per-sample weights
bilinear x sampled depth probability (branch 0) and bilinear x occupancy (branch 1), written directly in the
(Z x 2C) channel layout of the height compression (:mod:`lxl.view_transform.fast_lift`); same numbers.

Input -> output: per level features (B, N, C_I, h_l, w_l), depth (B, N, D, h_l, w_l), occupancy (B, Z, Y, X)
-> (B, out_channels, Y, X); height compression reads 2 * C_I channels per height bin.
Differs from ``depth_sampling`` by the occupancy branch, and from ``crn_occupancy`` by predicting the occupancy
directly on the radar BEV grid instead of voxelising radar points in the image frustum.
"""

from __future__ import annotations

import torch

from lxl.view_transform.base import (
    DEPTH,
    IMAGE_FEATS,
    RADAR_OCCUPANCY,
    VIEW_TRANSFORMS,
    HeightCompression,
    ViewTransform,
    ViewTransformInput,
    ViewTransformOutput,
)
from lxl.view_transform.depth_sampling import depth_weighted_lift, depth_weighted_lift_fast
from lxl.view_transform.fast_lift import LiftCache, check_impl


@VIEW_TRANSFORMS.register("lxl_occupancy")
class LXLOccupancy(ViewTransform):
    """LXL's view transform. Args as :class:`ViewTransform`, plus:

    Args:
        num_convs: convs of the height compression.
        impl: ``"fast"`` (cached look-up table + one ``embedding_bag``) or ``"literal"`` (``grid_sample``).
        cache_size: calibrations kept by the look-up-table cache.
    """

    needs = frozenset({IMAGE_FEATS, DEPTH, RADAR_OCCUPANCY})

    def __init__(self, grid, in_channels: int, out_channels: int, strides, num_convs: int = 3, impl: str = "fast",
                 cache_size: int = 16) -> None:
        super().__init__(grid, in_channels, out_channels, strides)
        self.impl = check_impl(impl, "lxl_occupancy")
        self.compress = HeightCompression(2 * in_channels, grid.nz, out_channels, num_convs)
        self.lift_cache = LiftCache(max_cameras=cache_size)  # plain attribute: not in the state dict

    def forward(self, inp: ViewTransformInput) -> ViewTransformOutput:
        if self.impl == "literal":
            weighted, plain = depth_weighted_lift(self.grid, inp, with_plain=True)  # each (B, C, Z, Y, X)
            occ = inp.radar_occupancy[:, None].to(plain.dtype)  # (B, Z, Y, X) -> (B, 1, Z, Y, X)
            vox = torch.cat([weighted, plain * occ], dim=1)  # (B, 2C, Z, Y, X)
            return ViewTransformOutput(bev=self.compress(vox), voxels=vox)
        res = depth_weighted_lift_fast(self.lift_cache, self.grid, inp, occupancy=inp.radar_occupancy)
        return ViewTransformOutput(bev=self.compress(res.folded), voxels=res.voxels)  # voxels (B, 2C, Z, Y, X)
