"""Shared inputs for the radar-branch tests: grids and random padded radar batches."""

import copy
from dataclasses import replace

import pytest
import torch
from omegaconf import OmegaConf

from lxl.api import build_grid, compose
from lxl.geometry.grid import Grid

#: The LXL / VoD grid (conf/grid/vod.yaml): 320 x 320 pillars of 0.16 m, BEV 160 x 160.
VOD = build_grid(compose(["grid=vod"]))
#: The paper's radar branch arguments (conf/radar/pillars.yaml): {"pillar": {...}, "second": {...}, "fpn": {...}}.
PAPER_RADAR = OmegaConf.to_container(compose([]).radar, resolve=True)
#: A small grid for fast tests (VoD's resolutions): 20 x 20 pillars over 3.2 m x 3.2 m, BEV 10 x 10.
TINY = replace(VOD, pcr=(0.0, -1.6, -1.0, 3.2, 1.6, 1.0))
#: A mid-size grid for backbone tests: 80 x 80 pillars, BEV 40 x 40.
SMALL = replace(VOD, pcr=(0.0, -6.4, -3.0, 12.8, 6.4, 2.0))


def _random_batch(grid: Grid, counts: list[int], features: int = 7, margin: float = 0.1,
                 seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Random points in a box ``margin`` (fraction) larger than the grid range, zero-padded.

    Args:
        grid: gives the range.
        counts: real points per frame (the batch is padded to ``max(counts)``).
        features: F; columns 3.. are random extras.
        margin: how far outside the range points may fall, as a fraction of the extent.
        seed: generator seed.

    Returns:
        points (B, P, F) float32 and mask (B, P) bool.
    """
    gen = torch.Generator().manual_seed(seed)
    lo = torch.tensor(grid.pcr[:3])
    hi = torch.tensor(grid.pcr[3:])
    ext = hi - lo
    P = max(max(counts), 1)
    points = torch.zeros(len(counts), P, features)
    mask = torch.zeros(len(counts), P, dtype=torch.bool)
    for b, n in enumerate(counts):
        u = torch.rand(n, 3, generator=gen)
        points[b, :n, :3] = lo - margin * ext + u * (1 + 2 * margin) * ext
        points[b, :n, 3:] = torch.randn(n, features - 3, generator=gen)
        mask[b, :n] = True
    return points, mask


@pytest.fixture
def random_batch():
    """The :func:`_random_batch` factory."""
    return _random_batch


@pytest.fixture
def vod_grid() -> Grid:
    return VOD


@pytest.fixture
def tiny_grid() -> Grid:
    return TINY


@pytest.fixture
def small_grid() -> Grid:
    return SMALL


@pytest.fixture
def paper_radar() -> dict:
    """A fresh copy of :data:`PAPER_RADAR` (tests may change it)."""
    return copy.deepcopy(PAPER_RADAR)
