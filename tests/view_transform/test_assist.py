"""The radar-assistance axis (``lxl.view_transform.assist``): ``lss_splat`` with ``assist: none`` is the paper's
splatting row unchanged, ``occupancy`` is ``cat(V, V * O)``, ``depth_supervision`` is ``depth_supervised``'s loss;
the sampling family's paper rows are presets of the two axes: ``depth_sampling`` x ``occupancy`` is ``lxl_occupancy``
and x ``depth_supervision`` is ``depth_supervised``, module for module and number for number; CRN's frustum
occupancy and the oracle keep their own identity (no ``assist`` option)."""

from dataclasses import replace

import pytest
import torch

from lxl.api import build_model, compose
from lxl.errors import ConfigError
from lxl.testing import make_view_transform_input, plugin_from_yaml
from lxl.view_transform import VIEW_TRANSFORMS
from lxl.view_transform.assist import occupancy_assist
from lxl.view_transform.splat import pool_literal

SMOKE = compose(["experiment=smoke"])
# the rows whose assistance is their identity: the presets of the axes, CRN (its occupancy lives on the frustum) and
# the true-depth ceiling
OWN_IDENTITY = ["lxl_occupancy", "depth_supervised", "crn_occupancy", "oracle_depth"]


def _splat(assist):
    inp, grid = make_view_transform_input(SMOKE, in_channels=3, dtype=torch.float64)
    torch.manual_seed(0)
    return plugin_from_yaml("lss_splat", grid, 3, (8, 16, 32), out_channels=4, assist=assist).double(), inp, grid


def test_lss_splat_without_assistance_is_the_paper_row():
    vt, inp, grid = _splat("none")
    out = vt(inp)
    vox = pool_literal(grid, inp.image_feats, inp.depth, inp.img_T_radar, (8, 16, 32))
    torch.testing.assert_close(out.voxels, vox, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(out.bev, vt.compress(vox), rtol=1e-10, atol=1e-12)
    assert vt.needs == {"image_feats", "depth"} and vt.compress.in_channels == 3 and out.aux_losses == {}
    # the state dict is the one a checkpoint of the paper row has: the height compression only
    assert {k.split(".")[0] for k in vt.state_dict()} == {"compress"}


def test_occupancy_assistance_concatenates_the_occupancy_weighted_copy():
    vt, inp, grid = _splat("occupancy")
    out = vt(inp)
    vox = pool_literal(grid, inp.image_feats, inp.depth, inp.img_T_radar, (8, 16, 32))
    torch.testing.assert_close(out.voxels, torch.cat([vox, vox * inp.radar_occupancy[:, None]], 1), rtol=1e-10,
                               atol=1e-12)
    assert vt.compress.in_channels == 6
    o = torch.rand(2, 3, 4, 5)
    v = torch.randn(2, 7, 3, 4, 5)
    c = occupancy_assist(v, o)
    assert torch.equal(c[:, :7], v) and torch.equal(c[:, 7:], v * o[:, None])


def test_depth_supervision_is_depth_supervised_s_loss():
    vt, inp, grid = _splat("depth_supervision")
    ref = plugin_from_yaml("depth_supervised", grid, 3, (8, 16, 32), out_channels=4).double()
    got = vt(inp).aux_losses["vt/depth"]
    torch.testing.assert_close(got, ref.depth_loss(inp), rtol=1e-12, atol=0)
    assert float(got.detach()) > 0


def _pair(preset, lift, assist, **kw):
    """The preset and the cell ``lift x assist``, built with the same seed (so the same initial parameters)."""
    inp, grid = make_view_transform_input(SMOKE, in_channels=3, dtype=torch.float64)
    out = []
    for name, extra in [(preset, {}), (lift, {"assist": assist})]:
        torch.manual_seed(0)
        out.append(plugin_from_yaml(name, grid, 3, (8, 16, 32), out_channels=4, **extra, **kw).double())
    return (*out, inp)


def _same_module(a, b):
    sa, sb = a.state_dict(), b.state_dict()
    assert list(sa) == list(sb)
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
    assert a.needs == b.needs and a.lifter.branches == b.lifter.branches


def test_depth_sampling_with_occupancy_is_lxl_occupancy():
    for impl in ("fast", "literal"):
        lxl, cell, inp = _pair("lxl_occupancy", "depth_sampling", "occupancy", impl=impl)
        _same_module(lxl, cell)
        a, b = lxl(inp), cell(inp)
        torch.testing.assert_close(b.bev, a.bev, rtol=0, atol=0)
        torch.testing.assert_close(b.voxels, a.voxels, rtol=0, atol=0)
        assert a.aux_losses == b.aux_losses == {}
        ga = torch.autograd.grad(a.bev.square().sum(), inp.radar_occupancy)[0]
        gb = torch.autograd.grad(b.bev.square().sum(), inp.radar_occupancy)[0]
        assert torch.equal(ga, gb) and ga.abs().sum() > 0  # the occupancy enters, and the same way
    with pytest.raises(ValueError, match="radar_occupancy is required"):
        cell(replace(inp, radar_occupancy=None))


def test_depth_sampling_with_depth_supervision_is_depth_supervised():
    ds, cell, inp = _pair("depth_supervised", "depth_sampling", "depth_supervision")
    _same_module(ds, cell)
    a, b = ds(inp), cell(inp)
    torch.testing.assert_close(b.bev, a.bev, rtol=0, atol=0)
    assert set(a.aux_losses) == set(b.aux_losses) == {"vt/depth"}
    torch.testing.assert_close(b.aux_losses["vt/depth"], a.aux_losses["vt/depth"], rtol=1e-12, atol=0)
    assert float(b.aux_losses["vt/depth"].detach()) > 0
    # inference without radar points (an exported graph): no loss, the same BEV
    for m in (ds, cell):
        m.eval()
    a, b = ds(replace(inp, radar_points=None)), cell(replace(inp, radar_points=None))
    assert a.aux_losses == b.aux_losses == {} and torch.equal(a.bev, b.bev)


def test_depth_sampling_without_assistance_is_unchanged_and_its_presets_build_the_same_detector():
    inp, grid = make_view_transform_input(SMOKE, in_channels=3, dtype=torch.float64)
    vt = plugin_from_yaml("depth_sampling", grid, 3, (8, 16, 32), out_channels=4).double()
    assert vt.assist == "none" and vt.lifter.branches == ("depth",) and vt.compress.in_channels == 3
    assert vt.needs == {"image_feats", "depth"} and vt(inp).aux_losses == {}
    for preset, assist in [("lxl_occupancy", "occupancy"), ("depth_supervised", "depth_supervision")]:
        models = []
        for over in ([f"view_transform={preset}"], ["view_transform=depth_sampling", f"assist={assist}"]):
            torch.manual_seed(0)
            models.append(build_model(compose(["experiment=smoke", *over])))
        a, b = (m.state_dict() for m in models)
        assert list(a) == list(b) and all(torch.equal(a[k], b[k]) for k in a), preset
        assert (models[0].occupancy is None) == (models[1].occupancy is None) == (assist != "occupancy")


def test_sampling_with_occupancy_concatenates_the_occupancy_weighted_copy():
    inp, grid = make_view_transform_input(SMOKE, in_channels=3, dtype=torch.float64)
    plain = plugin_from_yaml("sampling", grid, 3, (8, 16, 32), out_channels=4).double()
    for impl in ("fast", "literal"):
        vt = plugin_from_yaml("sampling", grid, 3, (8, 16, 32), out_channels=4, assist="occupancy",
                              impl=impl).double()
        assert vt.compress.in_channels == 6 and "radar_occupancy" in vt.needs
        v = plain.lift(inp)
        torch.testing.assert_close(vt(inp).voxels, torch.cat([v, v * inp.radar_occupancy[:, None]], 1),
                                   rtol=1e-10, atol=1e-12)
    with pytest.raises(ConfigError, match="view_transform.assist"):
        plugin_from_yaml("sampling", grid, 3, (8, 16, 32), assist="depth_supervision")


def test_the_rows_that_are_their_own_cell_have_no_assistance_option_and_the_lifts_do():
    for name in OWN_IDENTITY:
        assert VIEW_TRANSFORMS.get(name).assists == ()
    assert VIEW_TRANSFORMS.get("sampling").assists == ("none", "occupancy")
    assert VIEW_TRANSFORMS.get("depth_sampling").assists == ("none", "occupancy", "depth_supervision")
    assert VIEW_TRANSFORMS.get("lss_splat").assists == ("none", "occupancy", "depth_supervision")
    assert VIEW_TRANSFORMS.get("radar_depth_lss").assists == ("none", "occupancy", "depth_supervision")
    assert VIEW_TRANSFORMS.get("oft").assists == ("none", "occupancy")
    assert VIEW_TRANSFORMS.get("deformable_attention").assists == ("none", "occupancy")


def test_the_builder_creates_what_the_assistance_needs():
    """An occupancy net exactly when the instance needs the occupancy; a depth net exactly when it needs depth."""
    for vt, assist, occ, depth in [("lss_splat", "none", False, True), ("lss_splat", "occupancy", True, True),
                                   ("oft", "occupancy", True, False), ("oft", "none", False, False),
                                   ("radar_depth_lss", "none", False, False)]:
        model = build_model(compose(["experiment=smoke", f"view_transform={vt}", f"assist={assist}"]))
        assert (model.occupancy is not None) == occ and (model.camera.depth_head is not None) == depth, (vt, assist)
