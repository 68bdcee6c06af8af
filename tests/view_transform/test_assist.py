"""The radar-assistance axis (``lxl.view_transform.assist``): ``lss_splat`` with ``assist: none`` is the paper's
splatting row unchanged, ``occupancy`` is ``cat(V, V * O)``, ``depth_supervision`` is ``depth_supervised``'s loss;
the six paper rows keep their own identity (no ``assist`` option)."""

import torch

from lxl.api import build_model, compose
from lxl.testing import make_view_transform_input, plugin_from_yaml
from lxl.view_transform import VIEW_TRANSFORMS
from lxl.view_transform.assist import occupancy_assist
from lxl.view_transform.splat import pool_literal

SMOKE = compose(["experiment=smoke"])
PAPER_ROWS = ["sampling", "depth_sampling", "lxl_occupancy", "depth_supervised", "crn_occupancy", "oracle_depth"]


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


def test_the_paper_rows_have_no_assistance_option_and_the_new_lifts_do():
    for name in PAPER_ROWS:
        assert VIEW_TRANSFORMS.get(name).assists == ()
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
