"""Radar BEV backbone and neck: SECOND + SECONDFPN (Yan et al., Sensors 2018), as LXL uses them.

LXL (Xiong et al., IEEE T-IV 2023, Sec. III-B "Radar Branch", and Sec. IV-B for the stride) runs mmdet3d's
``SECOND`` backbone and ``SECONDFPN`` neck on the pillar BEV map. With the VoD config the backbone makes three
levels at strides 2, 4, 8 of the 320 x 320 pillar grid, and the neck brings each back to stride 2 and
concatenates them: the radar BEV feature ``F_P`` of shape (B, 384, 160, 160).

Shapes: points (B, P, F) + mask (B, P) -> pillar BEV (B, 64, 320, 320) -> SECOND: (B, 64, 160, 160),
(B, 128, 80, 80), (B, 256, 40, 40) -> SECONDFPN: (B, 3 * 128, 160, 160) (VoD numbers; ``out_channels`` says C).

Weight init follows mmdet3d's ``init_cfg`` defaults: Kaiming-normal (``mode='fan_out'``, ReLU gain, the mmcv
``Kaiming`` default) for the backbone's ``Conv2d`` and the neck's ``ConvTranspose2d`` layers; BN weight 1, bias 0;
everything else (the PFN ``Linear``, a strided ``Conv2d`` in the neck for a stride < 1) keeps PyTorch's default.
"""

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import Tensor, nn

from lxl.geometry.grid import Grid
from lxl.radar.pillars import BN_EPS, BN_MOMENTUM, PillarEncoder


def _ints(values: Sequence[int], name: str) -> tuple[int, ...]:
    """A Hydra list / tuple of ints -> tuple of python ints."""
    if isinstance(values, int | float | str):
        raise ValueError(f"radar backbone: {name}={values!r}, expected a list of ints")
    return tuple(int(v) for v in values)


def _conv_bn_relu(conv: nn.Module, channels: int) -> list[nn.Module]:
    return [conv, nn.BatchNorm2d(channels, eps=BN_EPS, momentum=BN_MOMENTUM), nn.ReLU(inplace=True)]


class SECOND(nn.Module):
    """mmdet3d ``SECOND`` backbone: per stage a strided 3x3 conv, then ``layer_nums[i]`` 3x3 convs (all Conv-BN-ReLU).

    Args:
        in_channels: C of the input BEV map.
        out_channels: widths of the stages.
        layer_nums: extra stride-1 convs per stage.
        layer_strides: stride of each stage's first conv.

    Attributes:
        out_channels: the stage widths (tuple).
    """

    def __init__(self, in_channels: int, out_channels: Sequence[int], layer_nums: Sequence[int],
                 layer_strides: Sequence[int]) -> None:
        super().__init__()
        outs = _ints(out_channels, "out_channels")
        nums = _ints(layer_nums, "layer_nums")
        strides = _ints(layer_strides, "layer_strides")
        if not len(outs) == len(nums) == len(strides):
            raise ValueError(f"SECOND: out_channels {outs}, layer_nums {nums} and layer_strides {strides} "
                             "must have the same length")
        ins = (int(in_channels), *outs[:-1])
        self.blocks = nn.ModuleList()
        for cin, cout, num, stride in zip(ins, outs, nums, strides):
            layers = _conv_bn_relu(nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False), cout)
            for _ in range(num):
                layers += _conv_bn_relu(nn.Conv2d(cout, cout, 3, padding=1, bias=False), cout)
            self.blocks.append(nn.Sequential(*layers))
        self.in_channels = int(in_channels)
        self.out_channels = outs
        self.strides = strides
        self.init_weights()

    def init_weights(self) -> None:
        """mmdet3d ``init_cfg=dict(type='Kaiming', layer='Conv2d')``."""
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x: Tensor) -> list[Tensor]:
        """(B, Cin, H, W) -> one map per stage, (B, out_channels[i], H / s_i, W / s_i), s_i = prod(strides[:i+1])."""
        outs = []
        for block in self.blocks:
            x = block(x)
            outs.append(x)
        return outs


class SECONDFPN(nn.Module):
    """mmdet3d ``SECONDFPN`` neck: per level an up-sampling layer + BN + ReLU, then concatenation over channels.

    A stride >= 1 is a ``ConvTranspose2d(k=s, stride=s, bias=False)`` (stride 1 too: a k=1 deconv, mmdet3d's default
    ``use_conv_for_no_stride=False``); a stride < 1 is a ``Conv2d(k=1/s, stride=1/s, bias=False)``.

    Args:
        in_channels: widths of the incoming levels.
        out_channels: widths of the levels after up-sampling.
        upsample_strides: per-level up-sampling factor (e.g. 1, 2, 4; 0.5 down-samples by 2).
        use_conv_for_no_stride: use a 1x1 ``Conv2d`` instead of the k=1 deconv for stride 1.

    Attributes:
        out_channels: ``sum(out_channels)`` (the concatenated width).
    """

    def __init__(self, in_channels: Sequence[int], out_channels: Sequence[int], upsample_strides: Sequence[float],
                 use_conv_for_no_stride: bool = False) -> None:
        super().__init__()
        ins = _ints(in_channels, "in_channels")
        outs = _ints(out_channels, "out_channels")
        strides = tuple(float(s) for s in upsample_strides)
        if not len(ins) == len(outs) == len(strides):
            raise ValueError(f"SECONDFPN: in_channels {ins}, out_channels {outs} and upsample_strides {strides} "
                             "must have the same length")
        self.deblocks = nn.ModuleList()
        for cin, cout, s in zip(ins, outs, strides):
            if s > 1 or (s == 1 and not use_conv_for_no_stride):
                k = int(round(s))
                up: nn.Module = nn.ConvTranspose2d(cin, cout, k, stride=k, bias=False)
            else:
                k = int(round(1 / s))
                up = nn.Conv2d(cin, cout, k, stride=k, bias=False)
            self.deblocks.append(nn.Sequential(*_conv_bn_relu(up, cout)))
        self.in_channels = ins
        self.level_channels = outs
        self.upsample_strides = strides
        self.out_channels = sum(outs)
        self.init_weights()

    def init_weights(self) -> None:
        """mmdet3d ``init_cfg``: Kaiming for ``ConvTranspose2d`` (BN already 1 / 0)."""
        for m in self.modules():
            if isinstance(m, nn.ConvTranspose2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, feats: Sequence[Tensor]) -> Tensor:
        """Levels (B, in_channels[i], h_i, w_i) -> (B, out_channels, h, w), all levels brought to one (h, w)."""
        if len(feats) != len(self.deblocks):
            raise ValueError(f"SECONDFPN: got {len(feats)} levels, built for {len(self.deblocks)}")
        ups = [deblock(x) for deblock, x in zip(self.deblocks, feats)]
        return torch.cat(ups, dim=1) if len(ups) > 1 else ups[0]


class RadarBranch(nn.Module):
    """LXL radar branch: :class:`PillarEncoder` + :class:`SECOND` + :class:`SECONDFPN` -> radar BEV ``F_P``.

    Channel widths are wired here (PFN -> SECOND -> FPN), so the sub-configs hold no ``in_channels``.
    The output resolution must be the grid's BEV (``grid.ny``, ``grid.nx``): every level's stride
    ``prod(layer_strides[:i+1]) / upsample_strides[i]`` must equal ``grid.bev_stride``.

    Args:
        in_features: F, point features per radar point (x, y, z first).
        grid: the shared grid.
        pillar: :class:`PillarEncoder` kwargs (``max_points_per_pillar``, ``max_pillars``, ``feat_channels``).
        second: :class:`SECOND` kwargs (``out_channels``, ``layer_nums``, ``layer_strides``).
        fpn: :class:`SECONDFPN` kwargs (``out_channels``, ``upsample_strides``, ``use_conv_for_no_stride``).

    Attributes:
        out_channels: C of the radar BEV (sum of the FPN widths; 384 for VoD).
    """

    def __init__(self, in_features: int, grid: Grid, pillar: Mapping[str, Any], second: Mapping[str, Any],
                 fpn: Mapping[str, Any]) -> None:
        super().__init__()
        pillar, second, fpn = dict(pillar), dict(second), dict(fpn)
        for name, cfg in (("second", second), ("fpn", fpn)):
            if "in_channels" in cfg:
                raise ValueError(f"RadarBranch: {name}.in_channels is wired from the previous stage; remove it")
        self.grid = grid
        self.pillars = PillarEncoder(in_features, grid, **pillar)
        self.backbone = SECOND(in_channels=self.pillars.out_channels, **second)
        self.neck = SECONDFPN(in_channels=self.backbone.out_channels, **fpn)
        self.out_channels = self.neck.out_channels

        level_stride = 1
        for i, (s, up) in enumerate(zip(self.backbone.strides, self.neck.upsample_strides)):
            level_stride *= s
            if abs(level_stride / up - grid.bev_stride) > 1e-6:
                raise ValueError(f"RadarBranch: level {i} ends at stride {level_stride}/{up} = {level_stride / up:g} "
                                 f"of the pillar grid, expected grid.bev_stride={grid.bev_stride} "
                                 f"(second.layer_strides={self.backbone.strides}, "
                                 f"fpn.upsample_strides={self.neck.upsample_strides})")

    def forward(self, points: Tensor, mask: Tensor) -> Tensor:
        """Radar BEV features.

        Args:
            points: (B, P, F) zero-padded radar points (x, y, z first).
            mask: (B, P) bool, True for real points.

        Returns:
            (B, out_channels, grid.ny, grid.nx) radar BEV map (VoD: (B, 384, 160, 160)).
        """
        return self.from_canvas(self.pillars(points, mask))  # (B, C_pfn, pillar_ny, pillar_nx)

    def from_canvas(self, canvas: Tensor) -> Tensor:
        """SECOND + FPN on the pillar canvas (B, C_pfn, pillar_ny, pillar_nx)."""
        return self.neck(self.backbone(canvas))
