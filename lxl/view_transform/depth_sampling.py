"""``depth_sampling`` — depth-based sampling (LXL paper Sec. III-D "Depth-Based Sampling").

As ``sampling``, but each level's sampled feature is weighted by that level's predicted depth probability,
sampled trilinearly at the voxel's (u, v, d): ``F'_3D = sum_l F_l(u, v) * D_l(u, v, d)``. Then height
compression.

``impl: literal`` is the ``grid_sample`` formula (:func:`lxl.view_transform.lift.lift_literal`, the oracle);
``impl: fast`` (:func:`lxl.view_transform.fast_lift.lift_fast`) samples the depth from the cached look-up table's
trilinear taps and gathers all levels in one ``embedding_bag`` weighted by bilinear weight x sampled depth
probability; same numbers. Both come from :class:`~lxl.view_transform.fast_lift.SamplingLift` with the single
branch ``"depth"``.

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
from lxl.view_transform.fast_lift import SamplingLift
from lxl.view_transform.lift import DEPTH_WEIGHTED


@VIEW_TRANSFORMS.register("depth_sampling")
class DepthSampling(ViewTransform):
    """Depth-based sampling. Args as :class:`ViewTransform`, plus (values in
    ``conf/view_transform/depth_sampling.yaml``):

    Args:
        num_convs: convs of the height compression.
        compress_kernel: kernel of its first conv (wiring: ``model.compress_kernel``; 3 as in LXL).
        impl: ``"fast"`` (cached look-up table + one ``embedding_bag``) or ``"literal"`` (``grid_sample``).
        cache_size: calibrations kept by the look-up-table cache.
    """

    needs = frozenset({IMAGE_FEATS, DEPTH})
    impls = ("fast", "literal")
    summary = "sampling weighted by the trilinearly sampled depth probability"
    paper = "(extra row; Sec. III-D \"Depth-Based Sampling\")"

    def __init__(self, grid, in_channels: int, out_channels: int, strides, num_convs: int, impl: str,
                 cache_size: int, compress_kernel: int = 3) -> None:
        super().__init__(grid, in_channels, out_channels, strides)
        self.lifter = SamplingLift(grid, (DEPTH_WEIGHTED,), self.select_impl(impl), cache_size)
        self.impl = self.lifter.impl
        self.compress = HeightCompression(in_channels, grid.nz, out_channels, num_convs, first_kernel=compress_kernel)

    def forward(self, inp: ViewTransformInput) -> ViewTransformOutput:
        res = self.lifter(inp)  # voxels (B, C, Z, Y, X)
        return ViewTransformOutput(bev=self.compress(res.folded), voxels=res.voxels)
