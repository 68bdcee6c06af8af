"""Fusion of the image and radar BEV maps: base class and registry (attention fusion can be added later)."""

from __future__ import annotations

from abc import abstractmethod

import torch
from torch import nn

from lxl.registry import Registry


class Fusion(nn.Module):
    """(B, C_img, Y, X) + (B, C_radar, Y, X) -> (B, out_channels, Y, X).

    Args:
        image_channels: C of the image BEV. radar_channels: C of the radar BEV. out_channels: output C.
    """

    name = ""

    def __init__(self, image_channels: int, radar_channels: int, out_channels: int) -> None:
        super().__init__()
        self.image_channels, self.radar_channels, self.out_channels = image_channels, radar_channels, out_channels

    @abstractmethod
    def forward(self, image_bev: torch.Tensor, radar_bev: torch.Tensor) -> torch.Tensor:
        """Fuse two aligned BEV maps."""


FUSERS: Registry[Fusion] = Registry("fusion", Fusion, entry_point_group="lxl.fusers")
