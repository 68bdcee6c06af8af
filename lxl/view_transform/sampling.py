"""``sampling`` — plain bilinear sampling (LXL paper Sec. III-D "Feature Lifting"; Simple-BEV's lifter).

Every voxel centre of the grid is projected into the image; each level's features are sampled bilinearly at
that pixel and summed over levels: ``F_3D = sum_l F_l(u, v)``. Voxels behind the camera, outside the image or
outside the depth range are zero. Then height compression.

Input -> output: per level (B, N, C_I, h_l, w_l) -> (B, out_channels, Y, X).
Differs from ``depth_sampling`` by ignoring the predicted depth: every voxel along a pixel ray gets the same
feature.
"""

from __future__ import annotations

from lxl.view_transform.base import (
    IMAGE_FEATS,
    VIEW_TRANSFORMS,
    HeightCompression,
    ViewTransform,
    ViewTransformInput,
    ViewTransformOutput,
)
from lxl.view_transform.lift import project_voxels, sample_features_literal, to_voxels


@VIEW_TRANSFORMS.register("sampling")
class Sampling(ViewTransform):
    """Plain sampling. Args as :class:`ViewTransform`, plus ``num_convs`` of the height compression."""

    needs = frozenset({IMAGE_FEATS})

    def __init__(self, grid, in_channels: int, out_channels: int, strides, num_convs: int = 3) -> None:
        super().__init__(grid, in_channels, out_channels, strides)
        self.compress = HeightCompression(in_channels, grid.nz, out_channels, num_convs)

    def lift(self, inp: ViewTransformInput):
        """(B, C_I, Z, Y, X) masked ``sum_l F_l`` summed over cameras."""
        proj = project_voxels(self.grid, inp.img_T_radar, inp.image_shape)
        f = sum(sample_features_literal(fl, proj) for fl in inp.image_feats)  # (B, N, C, V)
        f = (f * proj.mask[:, :, None].to(f.dtype)).sum(1)  # mask, then sum over cameras -> (B, C, V)
        return to_voxels(f, self.grid)

    def forward(self, inp: ViewTransformInput) -> ViewTransformOutput:
        vox = self.lift(inp)
        return ViewTransformOutput(bev=self.compress(vox), voxels=vox)
