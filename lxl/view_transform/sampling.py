"""``sampling`` — plain bilinear sampling (LXL paper Sec. III-D "Feature Lifting"; Simple-BEV's lifter).

Every voxel centre of the grid is projected into the image; each level's features are sampled bilinearly at
that pixel and summed over levels: ``F_3D = sum_l F_l(u, v)``. Voxels behind the camera, outside the image or
outside the depth range are zero. Then height compression.

Two implementations give the same numbers (``impl``): ``literal`` is one ``grid_sample`` per level
(:mod:`lxl.view_transform.lift`, the oracle); ``fast`` (default) gathers all levels at once from a look-up table
cached per calibration (:mod:`lxl.view_transform.fast_lift`), straight into the height compression's layout.

Input -> output: per level (B, N, C_I, h_l, w_l) -> (B, out_channels, Y, X).
Differs from ``depth_sampling`` by ignoring the predicted depth: every voxel along a pixel ray gets the same
feature.
"""

from __future__ import annotations

import torch

from lxl.view_transform.base import (
    IMAGE_FEATS,
    VIEW_TRANSFORMS,
    HeightCompression,
    ViewTransform,
    ViewTransformInput,
    ViewTransformOutput,
)
from lxl.view_transform.fast_lift import LiftCache, check_impl, gather_lift, get_lut
from lxl.view_transform.lift import project_voxels, sample_features_literal, to_voxels


@VIEW_TRANSFORMS.register("sampling")
class Sampling(ViewTransform):
    """Plain sampling. Args as :class:`ViewTransform`, plus:

    Args:
        num_convs: convs of the height compression.
        impl: ``"fast"`` (cached look-up table + one ``embedding_bag``) or ``"literal"`` (``grid_sample``).
        cache_size: calibrations kept by the look-up-table cache.
    """

    needs = frozenset({IMAGE_FEATS})

    def __init__(self, grid, in_channels: int, out_channels: int, strides, num_convs: int = 3, impl: str = "fast",
                 cache_size: int = 16) -> None:
        super().__init__(grid, in_channels, out_channels, strides)
        self.impl = check_impl(impl, "sampling")
        self.compress = HeightCompression(in_channels, grid.nz, out_channels, num_convs)
        self.lift_cache = LiftCache(max_cameras=cache_size)  # plain attribute: not in the state dict

    def _lift(self, inp: ViewTransformInput) -> tuple[torch.Tensor, torch.Tensor]:
        """The height compression's input and the (B, C_I, Z, Y, X) voxels (views of one buffer on the fast path)."""
        if self.impl == "literal":
            proj = project_voxels(self.grid, inp.img_T_radar, inp.image_shape)
            f = sum(sample_features_literal(fl, proj) for fl in inp.image_feats)  # (B, N, C, V)
            f = (f * proj.mask[:, :, None].to(f.dtype)).sum(1)  # mask, then sum over cameras -> (B, C, V)
            vox = to_voxels(f, self.grid)
            return vox, vox
        lut = get_lut(self.lift_cache, self.grid, inp, branches=1)
        res = gather_lift(inp.image_feats, lut, [None])
        return res.folded, res.voxels

    def lift(self, inp: ViewTransformInput) -> torch.Tensor:
        """(B, C_I, Z, Y, X) masked ``sum_l F_l`` summed over cameras."""
        return self._lift(inp)[1]

    def forward(self, inp: ViewTransformInput) -> ViewTransformOutput:
        x, vox = self._lift(inp)
        return ViewTransformOutput(bev=self.compress(x), voxels=vox)
