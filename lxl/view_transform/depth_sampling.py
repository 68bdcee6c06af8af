"""``depth_sampling`` — depth-based sampling (LXL paper Sec. III-D "Depth-Based Sampling").

As ``sampling``, but each level's sampled feature is weighted by that level's predicted depth probability,
sampled trilinearly at the voxel's (u, v, d): ``F'_3D = sum_l F_l(u, v) * D_l(u, v, d)``. Then height
compression.

``impl: literal`` is the ``grid_sample`` formula (:func:`depth_weighted_lift`, the oracle); ``impl: fast`` (default,
:func:`depth_weighted_lift_fast`) samples the depth from the cached look-up table's trilinear taps and gathers all
levels in one ``embedding_bag`` weighted by bilinear weight x sampled depth probability
(:mod:`lxl.view_transform.fast_lift`); same numbers.

Input -> output: per level features (B, N, C_I, h_l, w_l) and depth (B, N, D, h_l, w_l) -> (B, out_channels, Y, X).
Differs from ``sampling`` by the depth weighting, and from ``lxl_occupancy`` by having no radar branch.
"""

from __future__ import annotations

import torch

from lxl.view_transform.base import (
    DEPTH,
    IMAGE_FEATS,
    VIEW_TRANSFORMS,
    HeightCompression,
    ViewTransform,
    ViewTransformInput,
    ViewTransformOutput,
)
from lxl.view_transform.fast_lift import (
    LiftCache,
    LiftResult,
    check_impl,
    gather_lift,
    get_lut,
    occupancy_scale,
    sample_volumes,
)
from lxl.view_transform.lift import project_voxels, sample_depth_literal, sample_features_literal, to_voxels


def depth_weighted_lift(grid, inp: ViewTransformInput, with_plain: bool = False):
    """``sum_l F_l * D_l`` (and optionally ``sum_l F_l``), masked and summed over cameras (the literal formula).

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


def depth_weighted_lift_fast(cache: LiftCache, grid, inp: ViewTransformInput,
                             occupancy: torch.Tensor | None = None) -> LiftResult:
    """The fast :func:`depth_weighted_lift`: branch 0 ``sum_l F_l D_l``; with ``occupancy`` branch 1 ``O sum_l F_l``.

    Args:
        cache: the plugin's look-up-table cache.
        inp: features and depth per level.
        occupancy: (B, Z, Y, X) voxel occupancy, or None for the depth branch only.

    Returns:
        :class:`~lxl.view_transform.fast_lift.LiftResult` with ``1 + (occupancy is not None)`` branches: ``folded``
        (B, Z*K*C, Y, X) for the height compression, ``voxels`` (B, K*C, Z, Y, X).
    """
    lut = get_lut(cache, grid, inp, branches=1 + (occupancy is not None))
    scales = [sample_volumes(inp.depth, lut)]  # (Q, L) sampled depth probability of every voxel and level
    if occupancy is not None:
        scales.append(occupancy_scale(occupancy, lut))  # (Q, 1)
    return gather_lift(inp.image_feats, lut, scales)


@VIEW_TRANSFORMS.register("depth_sampling")
class DepthSampling(ViewTransform):
    """Depth-based sampling. Args as :class:`ViewTransform`, plus:

    Args:
        num_convs: convs of the height compression.
        impl: ``"fast"`` (cached look-up table + one ``embedding_bag``) or ``"literal"`` (``grid_sample``).
        cache_size: calibrations kept by the look-up-table cache.
    """

    needs = frozenset({IMAGE_FEATS, DEPTH})

    def __init__(self, grid, in_channels: int, out_channels: int, strides, num_convs: int = 3, impl: str = "fast",
                 cache_size: int = 16) -> None:
        super().__init__(grid, in_channels, out_channels, strides)
        self.impl = check_impl(impl, "depth_sampling")
        self.compress = HeightCompression(in_channels, grid.nz, out_channels, num_convs)
        self.lift_cache = LiftCache(max_cameras=cache_size)  # plain attribute: not in the state dict

    def forward(self, inp: ViewTransformInput) -> ViewTransformOutput:
        if self.impl == "literal":
            vox, _ = depth_weighted_lift(self.grid, inp)
            return ViewTransformOutput(bev=self.compress(vox), voxels=vox)
        res = depth_weighted_lift_fast(self.lift_cache, self.grid, inp)
        return ViewTransformOutput(bev=self.compress(res.folded), voxels=res.voxels)
