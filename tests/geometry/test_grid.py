"""The BEV/voxel axis definition."""

from dataclasses import replace

import pytest
import torch

from lxl.api import build_grid, compose
from lxl.geometry.grid import Grid

VOD = build_grid(compose(["grid=vod"]))  # conf/grid/vod.yaml


def test_vod_grid_sizes():
    assert (VOD.pillar_nx, VOD.pillar_ny) == (320, 320)
    assert (VOD.nx, VOD.ny, VOD.nz) == (160, 160, 5)
    assert VOD.cell_size == pytest.approx((0.32, 0.32, 1.0))


def test_voxel_centres_follow_the_axes():
    c = VOD.voxel_centres()
    assert c.shape == (5, 160, 160, 3)
    torch.testing.assert_close(c[0, 0, 0], torch.tensor([0.16, -25.44, -2.5]))
    # +x is a larger X index, +y a larger Y index, +z a larger Z index
    assert c[0, 0, 1, 0] > c[0, 0, 0, 0] and c[0, 1, 0, 1] > c[0, 0, 0, 1] and c[1, 0, 0, 2] > c[0, 0, 0, 2]
    torch.testing.assert_close(c[:, :, 3, 0], torch.full((5, 160), 0.32 * 3.5))


def test_bev_index_of_a_point():
    ix, iy = VOD.bev_index(torch.tensor([[10.0, 1.0]]))[0].tolist()
    assert (ix, iy) == (31, 83)  # 10 / 0.32 = 31.25, (1 + 25.6) / 0.32 = 83.1
    centres = VOD.voxel_centres()[0]
    assert abs(centres[iy, ix, 0] - 10.0) < 0.32 and abs(centres[iy, ix, 1] - 1.0) < 0.32


def test_depth_bins_are_centred():
    torch.testing.assert_close(VOD.depth_bin_centres()[:3], torch.tensor([0.5, 1.5, 2.5]))


def test_bad_range_is_rejected():
    with pytest.raises(ValueError, match="max > min"):
        replace(VOD, pcr=(10.0, 0.0, 0.0, 0.0, 1.0, 1.0))


def test_every_field_is_required():
    """No code default shadows conf/grid/*.yaml."""
    with pytest.raises(TypeError, match="missing"):
        Grid(pcr=VOD.pcr)
