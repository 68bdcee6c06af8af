"""SECOND, SECONDFPN and the full radar branch (lxl.radar.backbone)."""

import pytest
import torch
from omegaconf import OmegaConf
from torch import nn

from lxl.radar import SECOND, SECONDFPN, RadarBranch

SMALL_PRESET = {
    "pillar": {"feat_channels": [32], "max_pillars": [4000, 8000]},
    "second": {"out_channels": [32, 64, 128]},
    "fpn": {"out_channels": [64, 64, 64]},
}


def test_second_structure_matches_mmdet3d(paper_radar):
    net = SECOND(in_channels=64, **paper_radar["second"])
    convs = [m for m in net.modules() if isinstance(m, nn.Conv2d)]
    assert len(convs) == 3 + 1 + 5 + 1 + 5 + 1  # per stage: one strided conv + layer_nums convs
    assert all(c.kernel_size == (3, 3) and c.padding == (1, 1) and c.bias is None for c in convs)
    assert [c.stride[0] for c in convs] == [2, 1, 1, 1, 2, 1, 1, 1, 1, 1, 2, 1, 1, 1, 1, 1]
    assert [(c.in_channels, c.out_channels) for c in convs[:5]] == [(64, 64)] * 4 + [(64, 128)]
    bns = [m for m in net.modules() if isinstance(m, nn.BatchNorm2d)]
    assert len(bns) == len(convs) and all(b.eps == 1e-3 and b.momentum == 0.01 for b in bns)
    # Conv -> BN -> ReLU repeated
    assert [type(m) for m in net.blocks[0]][:3] == [nn.Conv2d, nn.BatchNorm2d, nn.ReLU]
    outs = net.eval()(torch.zeros(1, 64, 32, 32))
    assert [tuple(o.shape) for o in outs] == [(1, 64, 16, 16), (1, 128, 8, 8), (1, 256, 4, 4)]


def test_fpn_structure_matches_mmdet3d(paper_radar):
    fpn = SECONDFPN(in_channels=(64, 128, 256), **paper_radar["fpn"])
    ups = [block[0] for block in fpn.deblocks]
    assert all(isinstance(u, nn.ConvTranspose2d) and u.bias is None for u in ups)  # stride 1 is a k=1 deconv
    assert [(u.kernel_size[0], u.stride[0]) for u in ups] == [(1, 1), (2, 2), (4, 4)]
    assert fpn.out_channels == 384
    x = [torch.zeros(1, 64, 16, 16), torch.zeros(1, 128, 8, 8), torch.zeros(1, 256, 4, 4)]
    assert fpn.eval()(x).shape == (1, 384, 16, 16)
    # stride < 1 is a strided conv; use_conv_for_no_stride turns stride 1 into a conv
    down = SECONDFPN(in_channels=(8, 8), out_channels=(4, 4), upsample_strides=(0.5, 1), use_conv_for_no_stride=True)
    assert all(isinstance(b[0], nn.Conv2d) for b in down.deblocks)
    assert down.deblocks[0][0].kernel_size == (2, 2) and down.deblocks[0][0].stride == (2, 2)
    assert down.deblocks[1][0].kernel_size == (1, 1)


def test_vod_radar_branch_shape(vod_grid, random_batch, paper_radar):
    torch.manual_seed(0)
    branch = RadarBranch(7, vod_grid, **paper_radar).eval()
    assert branch.out_channels == 384 and branch.pillars.max_pillars == (16000, 40000)
    assert branch.pillars.max_points_per_pillar == 10
    # mmdet3d's parameter count: PFN 13*64 + BN; SECOND 3x3 convs + BNs; FPN deconvs k*k + BNs
    pfn = 13 * 64 + 2 * 64
    second = sum(9 * cin * cout + 9 * num * cout * cout + 2 * cout * (num + 1)
                 for cin, cout, num in [(64, 64, 3), (64, 128, 5), (128, 256, 5)])
    fpn = sum(k * k * cin * 128 + 2 * 128 for cin, k in [(64, 1), (128, 2), (256, 4)])
    assert sum(p.numel() for p in branch.parameters()) == pfn + second + fpn == 4_807_360
    points, mask = random_batch(vod_grid, [800], seed=0)
    with torch.no_grad():
        bev = branch(points, mask)
    assert bev.shape == (1, 384, 160, 160) and torch.isfinite(bev).all()


def _with(base: dict, delta: dict) -> dict:
    """``base`` with the sub-dicts of ``delta`` merged in (the preset's changes to the paper's radar)."""
    return {k: {**base[k], **delta.get(k, {})} for k in base}


def test_small_preset_from_hydra_config(small_grid, random_batch, paper_radar):
    cfg = OmegaConf.create(_with(paper_radar, SMALL_PRESET))
    branch = RadarBranch(7, small_grid, **cfg)
    assert branch.out_channels == 192 and branch.pillars.max_pillars == (4000, 8000)
    assert branch.backbone.in_channels == 32 and branch.neck.in_channels == (32, 64, 128)
    points, mask = random_batch(small_grid, [200, 50], seed=1)
    branch.train()
    bev = branch(points, mask)
    assert bev.shape == (2, 192, 40, 40)
    bev.mean().backward()
    assert branch.pillars.pfn.pfn_layers[0].linear.weight.grad.abs().sum() > 0


def test_radar_branch_batch_independence_in_eval(small_grid, random_batch, paper_radar):
    torch.manual_seed(1)
    branch = RadarBranch(7, small_grid, **_with(paper_radar, SMALL_PRESET)).eval()
    points, mask = random_batch(small_grid, [150, 60], seed=2)
    other, other_mask = random_batch(small_grid, [150, 150], seed=3)
    other[0], other_mask[0] = points[0], mask[0]
    with torch.no_grad():
        torch.testing.assert_close(branch(points, mask)[0], branch(other, other_mask)[0])
        empty = branch(points, torch.zeros_like(mask))
    assert empty.shape == (2, 192, 40, 40) and torch.isfinite(empty).all()


def test_bad_configs_fail_loudly(small_grid, paper_radar):
    with pytest.raises(ValueError, match="bev_stride"):
        RadarBranch(7, small_grid, **_with(paper_radar, {"second": {"layer_strides": (1, 2, 2)}}))
    with pytest.raises(ValueError, match="in_channels is wired"):
        RadarBranch(7, small_grid, **_with(paper_radar, {"second": {"in_channels": 64}}))
    with pytest.raises(ValueError, match="same length"):
        SECOND(in_channels=64, out_channels=(64, 128), layer_nums=(3, 5, 5), layer_strides=(2, 2, 2))
