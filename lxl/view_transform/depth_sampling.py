"""``depth_sampling`` — depth-based sampling (LXL paper Sec. III-D "Depth-Based Sampling").

As ``sampling``, but each level's sampled feature is weighted by that level's predicted depth probability,
sampled trilinearly at the voxel's (u, v, d): ``F'_3D = sum_l F_l(u, v) * D_l(u, v, d)``. Then height
compression.

Input -> output: per level features (B, N, C_I, h_l, w_l) and depth (B, N, D, h_l, w_l) -> (B, out_channels, Y, X).
Differs from ``sampling`` by the depth weighting, and from ``lxl_occupancy`` by having no radar branch.
"""

from __future__ import annotations

from lxl.view_transform.base import (
    DEPTH,
    IMAGE_FEATS,
    VIEW_TRANSFORMS,
    HeightCompression,
    ViewTransform,
    ViewTransformInput,
    ViewTransformOutput,
)
from lxl.view_transform.lift import project_voxels, sample_depth_literal, sample_features_literal, to_voxels


def depth_weighted_lift(grid, inp: ViewTransformInput, with_plain: bool = False):
    """``sum_l F_l * D_l`` (and optionally ``sum_l F_l``), masked and summed over cameras.

    Returns:
        (B, C, Z, Y, X) depth-weighted voxels, and the plain voxels (B, C, Z, Y, X) or None.
    """
    proj = project_voxels(grid, inp.img_T_radar, inp.image_shape)
    m = proj.mask[:, :, None].float()  # (B, N, 1, V)
    weighted, plain = 0, 0
    for fl, dl in zip(inp.image_feats, inp.depth):
        s = sample_features_literal(fl, proj)  # (B, N, C, V)
        weighted = weighted + s * sample_depth_literal(dl, proj)[:, :, None]
        if with_plain:
            plain = plain + s
    weighted = to_voxels((weighted * m.to(weighted.dtype)).sum(1), grid)
    plain = to_voxels((plain * m.to(plain.dtype)).sum(1), grid) if with_plain else None
    return weighted, plain


@VIEW_TRANSFORMS.register("depth_sampling")
class DepthSampling(ViewTransform):
    """Depth-based sampling. Args as :class:`ViewTransform`, plus ``num_convs`` of the height compression."""

    needs = frozenset({IMAGE_FEATS, DEPTH})

    def __init__(self, grid, in_channels: int, out_channels: int, strides, num_convs: int = 3) -> None:
        super().__init__(grid, in_channels, out_channels, strides)
        self.compress = HeightCompression(in_channels, grid.nz, out_channels, num_convs)

    def forward(self, inp: ViewTransformInput) -> ViewTransformOutput:
        vox, _ = depth_weighted_lift(self.grid, inp)
        return ViewTransformOutput(bev=self.compress(vox), voxels=vox)
