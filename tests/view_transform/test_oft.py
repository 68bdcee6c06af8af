"""``oft``: the integral-image box means against explicit box averages (values and gradients, fp64), the boxes of a
hand-placed voxel, and the occupancy assistance."""

import dataclasses

import numpy as np
import pytest
import torch

from lxl.api import compose
from lxl.testing import make_view_transform_input, plugin_from_yaml
from lxl.view_transform.oft import cell_range, voxel_boxes

SMOKE = compose(["experiment=smoke"])


def _pair(**overrides):
    inp, grid = make_view_transform_input(SMOKE, in_channels=3, dtype=torch.float64)
    torch.manual_seed(0)
    fast = plugin_from_yaml("oft", grid, 3, (8, 16, 32), out_channels=4, impl="fast", **overrides).double()
    lit = plugin_from_yaml("oft", grid, 3, (8, 16, 32), out_channels=4, impl="literal", **overrides).double()
    lit.load_state_dict(fast.state_dict())
    return fast, lit, inp, grid


def test_integral_images_equal_explicit_box_means_in_values_and_gradients():
    fast, lit, inp, grid = _pair()
    a = fast.lift(inp)
    b = lit.lift(inp)
    assert a.shape == (2, 3, grid.nz, grid.ny, grid.nx)
    assert float((a - b).detach().abs().max()) <= 1e-10  # fp64, absolute (the features are O(1))
    assert float(b.detach().abs().max()) > 0.1
    filled = (b.detach().abs().sum(1) > 0).float().mean()
    assert 0.2 < float(filled) < 1.0  # the camera sees part of the grid, and only part
    g = torch.randn_like(a)
    ga = torch.autograd.grad(a, inp.image_feats, g)
    gb = torch.autograd.grad(b, inp.image_feats, g)
    for x, y in zip(ga, gb):
        assert float((x - y).abs().max()) <= 1e-10 and float(y.abs().max()) > 0


def test_the_box_of_a_voxel_is_its_projected_cell():
    _, _, inp, grid = _pair()
    box, valid = voxel_boxes(grid, inp.img_T_radar[0, 0], inp.image_shape)
    z, y, x = 2, grid.ny // 2, grid.nx // 3
    v = (z * grid.ny + y) * grid.nx + x
    t = inp.img_T_radar[0, 0].double().numpy()
    c = grid.voxel_centres(dtype=torch.float64)[z, y, x].numpy()
    half = np.asarray(grid.cell_size) / 2
    corners = np.array([[c[0] + sx * half[0], c[1] + sy * half[1], c[2] + sz * half[2]]
                        for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    cam = corners @ t[:3, :3].T + t[:3, 3]
    u, w = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
    assert bool(valid[v])
    np.testing.assert_allclose(box[v].numpy(), [u.min(), w.min(), u.max(), w.max()], rtol=1e-12)
    centre = t[:3, :3] @ c + t[:3, 3]
    assert box[v, 0] <= centre[0] / centre[2] <= box[v, 2] and box[v, 1] <= centre[1] / centre[2] <= box[v, 3]


def test_cell_range_snaps_outward_and_clips():
    lo, hi = torch.tensor([-5.0, 3.0, 17.0, 100.0]), torch.tensor([2.0, 3.5, 33.0, 120.0])
    a, b = cell_range(lo, hi, 8, 6)
    assert a.tolist() == [0, 0, 2, 6] and b.tolist() == [1, 1, 5, 6]  # the last box is off the map: empty


def test_occupancy_assistance_concatenates_the_weighted_copy():
    fast, _, inp, grid = _pair(assist="occupancy")
    assert "radar_occupancy" in fast.needs and fast.compress.in_channels == 6
    out = fast(inp)
    v = fast.lift(inp)
    torch.testing.assert_close(out.voxels, torch.cat([v, v * inp.radar_occupancy[:, None]], 1), rtol=0, atol=0)
    with pytest.raises(ValueError, match="radar_occupancy is required"):
        fast(dataclasses.replace(inp, radar_occupancy=None))


def test_the_height_collapse_is_a_learnt_linear_map_first():
    fast, _, _, grid = _pair()
    first = fast.compress.convs[0]
    assert first.kernel_size == (1, 1) and first.in_channels == 3 * grid.nz
    rest = [m for m in fast.compress.convs if isinstance(m, torch.nn.Conv2d) and m is not first]
    assert rest and all(m.kernel_size == (3, 3) for m in rest)
