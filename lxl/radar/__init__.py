"""Radar branch: padded radar points -> pillar BEV -> SECOND + SECONDFPN radar BEV features (LXL Sec. III-B)."""

from lxl.radar.backbone import SECOND, SECONDFPN, RadarBranch
from lxl.radar.pillars import (
    PFNLayer,
    PillarEncoder,
    PillarFeatureNet,
    Pillars,
    PointPillarsScatter,
    hard_pillarize,
)

__all__ = [
    "PFNLayer",
    "PillarEncoder",
    "PillarFeatureNet",
    "Pillars",
    "PointPillarsScatter",
    "RadarBranch",
    "SECOND",
    "SECONDFPN",
    "hard_pillarize",
]
