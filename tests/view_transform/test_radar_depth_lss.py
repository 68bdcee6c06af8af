"""``radar_depth_lss``: the sparse radar maps of hand-placed points, the radar as an input of the depth net, the
splat being ``lss_splat``'s, and the depth supervision being ``depth_supervised``'s loss."""

import dataclasses

import pytest
import torch

from lxl.api import compose
from lxl.testing import make_view_transform_input, plugin_from_yaml
from lxl.view_transform.radar_depth import radar_depth_loss, radar_depth_targets, radar_input_maps
from lxl.view_transform.splat import pool_literal

SMOKE = compose(["experiment=smoke"])


def _camera_point(t: torch.Tensor, u: float, v: float, d: float) -> torch.Tensor:
    """The radar-frame point that projects to pixel (u, v) at depth d through ``t`` (4 x 4)."""
    return torch.linalg.solve(t.double(), torch.tensor([u * d, v * d, d, 1.0], dtype=torch.float64))[:3]


def test_radar_maps_of_hand_placed_points():
    inp, grid = make_view_transform_input(SMOKE, in_channels=4, dtype=torch.float64)
    t = inp.img_T_radar[0, 0]
    # two points in the same stride-8 cell (row 2, col 5), nearer 10 m and 14 m, RCS 4 and -2; one in another cell
    pts = torch.zeros(1, 3, 4, dtype=torch.float64)
    for i, (u, v, d, rcs) in enumerate([(43.0, 17.5, 10.0, 4.0), (46.5, 22.0, 14.0, -2.0), (100.0, 60.0, 30.0, 1.0)]):
        pts[0, i, :3] = _camera_point(t, u, v, d)
        pts[0, i, 3] = rcs
    mask = torch.ones(1, 3, dtype=torch.bool)
    maps = radar_input_maps(pts, mask, inp.img_T_radar[:1], inp.image_shape, (8, 16), grid.max_depth, 3)
    m8 = maps[0][0, 0]  # (3, h, w) at stride 8
    assert m8.shape[-2:] == (-(-inp.image_shape[0] // 8), -(-inp.image_shape[1] // 8))
    torch.testing.assert_close(m8[:, 2, 5], torch.tensor([10.0 / grid.max_depth, 1.0, 1.0], dtype=torch.float64))
    torch.testing.assert_close(m8[:, 7, 12], torch.tensor([30.0 / grid.max_depth, 1.0, 1.0], dtype=torch.float64))
    assert int(m8[1].sum()) == 2 and float(m8[2, 2, 5]) == pytest.approx(1.0)  # mean RCS (4 - 2) / 2
    m16 = maps[1][0, 0]
    assert float(m16[2, 1, 2]) == pytest.approx(1.0) and float(m16[0, 1, 2]) == pytest.approx(10.0 / grid.max_depth)
    masked = radar_input_maps(pts, torch.zeros_like(mask), inp.img_T_radar[:1], inp.image_shape, (8,),
                              grid.max_depth, 3)
    assert float(masked[0].abs().sum()) == 0.0


def _plugin(**overrides):
    inp, grid = make_view_transform_input(SMOKE, in_channels=4, dtype=torch.float64)
    torch.manual_seed(0)
    vt = plugin_from_yaml("radar_depth_lss", grid, 4, (8, 16, 32), cfg=SMOKE, out_channels=5, **overrides)
    return vt.double().eval(), inp, grid


def test_the_radar_is_an_input_of_the_depth_net_and_the_splat_is_lss():
    vt, inp, grid = _plugin()
    assert vt.needs == {"image_feats", "radar_points"} and vt.value_column(inp.point_features) == 3
    with torch.no_grad():
        probs, _ = vt.depth(inp)
        moved = dataclasses.replace(inp, radar_points=inp.radar_points * torch.tensor([1.3, 1.0, 1.0, 1.0, 1.0,
                                                                                       1.0, 1.0], dtype=torch.float64))
        probs2, _ = vt.depth(moved)
        assert float(max((a - b).abs().max() for a, b in zip(probs, probs2))) > 1e-6
        assert all(torch.allclose(p.sum(2), torch.ones_like(p.sum(2))) for p in probs)
        out = vt(inp)
        torch.testing.assert_close(out.voxels, pool_literal(grid, inp.image_feats, probs, inp.img_T_radar,
                                                            (8, 16, 32)), rtol=1e-10, atol=1e-12)


def test_depth_supervision_is_depth_supervised_s_loss_on_the_radar_guided_depth():
    vt, inp, grid = _plugin(assist="depth_supervision", depth_loss_weight=2.5)
    out = vt(inp)
    probs, _ = vt.depth(inp)
    targets = radar_depth_targets(inp.radar_points, inp.radar_points_mask, inp.img_T_radar, inp.image_shape,
                                  (8, 16, 32), grid)
    torch.testing.assert_close(out.aux_losses["vt/depth"], radar_depth_loss(probs, targets, 2.5))
    assert float(out.aux_losses["vt/depth"]) > 0
    plain, _, _ = _plugin()
    assert plain(inp).aux_losses == {}


def test_without_a_value_column_the_third_map_is_zero():
    vt, inp, grid = _plugin(value_features=["snr"])
    assert vt.value_column(inp.point_features) is None
    maps = vt.radar_maps(inp)
    assert float(maps[0][:, :, 2].abs().sum()) == 0.0 and float(maps[0][:, :, 1].sum()) > 0
