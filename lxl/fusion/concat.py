"""``concat`` fusion (LXL ``ConcatFusion``): concatenate the two BEV maps, then ``num_convs`` x (3x3 conv, BN,
ReLU). Input (B, C_img, Y, X), (B, C_radar, Y, X) -> (B, out_channels, Y, X)."""

from __future__ import annotations

import torch
from torch import nn

from lxl.fusion.base import FUSERS, Fusion


@FUSERS.register("concat")
class ConcatFusion(Fusion):
    def __init__(self, image_channels: int, radar_channels: int, out_channels: int, num_convs: int) -> None:
        super().__init__(image_channels, radar_channels, out_channels)
        layers: list[nn.Module] = []
        c = image_channels + radar_channels
        for _ in range(num_convs):
            layers += [nn.Conv2d(c, out_channels, 3, padding=1, bias=True), nn.BatchNorm2d(out_channels),
                       nn.ReLU(inplace=True)]
            c = out_channels
        self.convs = nn.Sequential(*layers)

    def forward(self, image_bev: torch.Tensor, radar_bev: torch.Tensor) -> torch.Tensor:
        return self.convs(torch.cat([image_bev, radar_bev], dim=1))  # (B, C_img + C_radar, Y, X)
