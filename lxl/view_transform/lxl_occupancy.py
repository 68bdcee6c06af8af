"""``lxl_occupancy`` — LXL's radar occupancy-assisted depth-based sampling (paper Sec. III-D, Fig. 3).

Two lifted copies of the sampled image features are concatenated over channels before height compression:
the depth-assisted ``F' = sum_l F_l * D_l`` (as ``depth_sampling``) and the radar-occupancy-assisted
``F'' = (sum_l F_l) * O``, where ``O`` (B, Z, Y, X) is the radar 3-D occupancy predicted from the radar BEV
by the occupancy net (``Sigmoid(Conv1x1 C_P -> Z)``, unsupervised). ``O`` does not depend on the level, so
``sum_l (F_l * O) = (sum_l F_l) * O``.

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
from lxl.view_transform.depth_sampling import depth_weighted_lift


@VIEW_TRANSFORMS.register("lxl_occupancy")
class LXLOccupancy(ViewTransform):
    """LXL's view transform. Args as :class:`ViewTransform`, plus ``num_convs`` of the height compression."""

    needs = frozenset({IMAGE_FEATS, DEPTH, RADAR_OCCUPANCY})

    def __init__(self, grid, in_channels: int, out_channels: int, strides, num_convs: int = 3) -> None:
        super().__init__(grid, in_channels, out_channels, strides)
        self.compress = HeightCompression(2 * in_channels, grid.nz, out_channels, num_convs)

    def forward(self, inp: ViewTransformInput) -> ViewTransformOutput:
        weighted, plain = depth_weighted_lift(self.grid, inp, with_plain=True)  # each (B, C, Z, Y, X)
        occ = inp.radar_occupancy[:, None].to(plain.dtype)  # (B, Z, Y, X) -> (B, 1, Z, Y, X)
        vox = torch.cat([weighted, plain * occ], dim=1)  # (B, 2C, Z, Y, X)
        return ViewTransformOutput(bev=self.compress(vox), voxels=vox)
