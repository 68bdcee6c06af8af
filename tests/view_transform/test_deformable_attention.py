"""``deformable_attention``: the multi-scale deformable sampling against its literal per-point loop (values and
gradients, fp64), the reference points, both query initialisations and the occupancy assistance."""

import dataclasses

import pytest
import torch

from lxl.api import compose
from lxl.testing import make_view_transform_input, plugin_from_yaml
from lxl.view_transform.deformable_attention import (
    ms_deform_sample,
    ms_deform_sample_literal,
    reference_points,
)

SMOKE = compose(["experiment=smoke"])


def _sampling_inputs(seed=0):
    g = torch.Generator().manual_seed(seed)
    values = [torch.randn(3, 2, h, w, generator=g, dtype=torch.float64, requires_grad=True)
              for h, w in ((5, 7), (3, 4))]
    # locations partly outside [0, 1] (zero padding) and never on a cell centre (bilinear weights are smooth there)
    loc = (torch.rand(3, 4, 2, 3, 2, generator=g, dtype=torch.float64) * 1.3 - 0.15).requires_grad_(True)
    wts = torch.rand(3, 4, 2, 3, generator=g, dtype=torch.float64, requires_grad=True)
    return values, loc, wts


def test_deformable_sampling_equals_the_literal_loop_in_values_and_gradients():
    values, loc, wts = _sampling_inputs()
    fast = ms_deform_sample(values, loc, wts)
    lit = ms_deform_sample_literal(values, loc, wts)
    assert fast.shape == (3, 2, 4)
    assert float((fast - lit).detach().abs().max()) <= 1e-10
    grad_out = torch.randn_like(fast)
    gf = torch.autograd.grad(fast, [*values, loc, wts], grad_out)
    gl = torch.autograd.grad(lit, [*values, loc, wts], grad_out)
    for a, b in zip(gf, gl):
        assert float((a - b).abs().max()) <= 1e-10
    assert all(float(g.abs().sum()) > 0 for g in gf)


def test_a_location_outside_every_map_reads_zero():
    values, loc, wts = _sampling_inputs(1)
    far = torch.full_like(loc.detach(), 3.0)  # 3 x the map's size: every corner outside
    assert float(ms_deform_sample(values, far, wts).abs().max()) == 0.0


def test_reference_points_are_the_pillar_centres_projected():
    inp, grid = make_view_transform_input(SMOKE, in_channels=4)
    loc, hit, valid = reference_points(grid, inp.img_T_radar, inp.image_shape)
    q = grid.ny * grid.nx
    assert loc.shape == (2, 1, q, grid.nz, 2) and hit.shape == (2, 1, q) and valid.shape == (2, 1, q, grid.nz)
    assert torch.equal(hit, valid.any(-1)) and 0.2 < hit.float().mean() < 1.0  # a camera sees part of the BEV
    # one reference point by hand: cell (y, x) = (3, 17), height 2
    y, x, z = 3, 17, 2
    c = grid.voxel_centres(dtype=torch.float64)[z, y, x]
    t = inp.img_T_radar[0, 0].double()
    p = t[:3, :3] @ c + t[:3, 3]
    h, w = inp.image_shape
    expect = torch.tensor([p[0] / p[2] / w, p[1] / p[2] / h])
    torch.testing.assert_close(loc[0, 0, y * grid.nx + x, z].double(), expect, rtol=0, atol=1e-5)


def _plugin(**overrides):
    torch.manual_seed(0)
    return plugin_from_yaml("deformable_attention", make_view_transform_input(SMOKE, 8)[1], 8, (8, 16, 32),
                            out_channels=6, radar_channels=6, dropout=0.0, **overrides).double().eval()


def _inp():
    inp, _ = make_view_transform_input(SMOKE, in_channels=8, dtype=torch.float64)
    return inp


@pytest.mark.parametrize("init", ["learned", "radar"])
def test_query_initialisation(init):
    vt = _plugin(query_init=init)
    inp = _inp()
    assert ("radar_bev" in vt.needs) == (init == "radar") and hasattr(vt, "radar_proj") == (init == "radar")
    with torch.no_grad():
        ref = vt(inp.restrict(vt.needs)).bev
        moved = vt(dataclasses.replace(inp, radar_bev=inp.radar_bev * 2 + 1).restrict(vt.needs)).bev
    # the radar BEV changes the output exactly when the queries start from it
    assert (float((moved - ref).abs().max()) > 0) == (init == "radar")
    if init == "radar":
        with pytest.raises(ValueError, match="radar_bev is required"):
            vt(dataclasses.replace(inp, radar_bev=None))


def test_zero_occupancy_switches_the_image_off():
    """assist: occupancy multiplies every attention weight by O: with O = 0 the cross-attention reads nothing of the
    image, so the output no longer depends on the image features; with O = 1 it equals the unassisted plugin."""
    assisted, plain = _plugin(assist="occupancy"), _plugin(assist="none")
    plain.load_state_dict(assisted.state_dict())
    inp = _inp()
    assert "radar_occupancy" in assisted.needs and "radar_occupancy" not in plain.needs
    with torch.no_grad():
        ones = assisted(dataclasses.replace(inp, radar_occupancy=torch.ones_like(inp.radar_occupancy))).bev
        torch.testing.assert_close(ones, plain(inp.restrict(plain.needs)).bev, rtol=1e-12, atol=1e-12)
        zero = dataclasses.replace(inp, radar_occupancy=torch.zeros_like(inp.radar_occupancy))
        a = assisted(zero).bev
        b = assisted(dataclasses.replace(zero, image_feats=tuple(f * 3 - 1 for f in zero.image_feats))).bev
        assert float((a - b).abs().max()) == 0.0
        assert float((assisted(inp).bev - a).abs().max()) > 0


def test_options_are_validated():
    from lxl.errors import ConfigError

    with pytest.raises(ConfigError, match="view_transform.query_init: expected one of learned, radar"):
        _plugin(query_init="lidar")
    with pytest.raises(ConfigError, match="view_transform.num_layers: expected 1, 2 or 3"):
        _plugin(num_layers=4)
    with pytest.raises(ConfigError, match="view_transform.assist: expected one of none, occupancy"):
        _plugin(assist="depth_supervision")
