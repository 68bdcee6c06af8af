"""CSPDarknet / YOLOXPAFPN forward: output shapes, the Focus patch order and literal oracles of the dataflow."""

import pytest
import torch
import torch.nn.functional as F

from lxl.image import YOLOXPAFPN, CSPDarknet, CSPLayer, Focus, SPPBottleneck

SMALL = {"deepen_factor": 0.33, "widen_factor": 0.125}


def identity_bn(module: torch.nn.Module) -> None:
    """Make every BN an identity in eval mode: running var 1 - eps, so (x - 0) / sqrt(var + eps) = x."""
    for m in module.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.zero_()
            m.running_var.fill_(1.0 - m.eps)
            m.weight.data.fill_(1.0)
            m.bias.data.zero_()
    module.eval()


@torch.no_grad()
def test_yolox_s_paper_size_shapes(yolox_s):
    """VoD paper input 1216 x 1952 (1936 padded to a multiple of 32): 128 channels at 152x244, 76x122, 38x61."""
    backbone, neck = (m.eval() for m in yolox_s())
    feats = backbone(torch.randn(1, 3, 1216, 1952))
    assert [tuple(f.shape) for f in feats] == [(1, 128, 152, 244), (1, 256, 76, 122), (1, 512, 38, 61)]
    outs = neck(feats)
    assert [tuple(o.shape) for o in outs] == [(1, 128, 152, 244), (1, 128, 76, 122), (1, 128, 38, 61)]
    assert all(torch.isfinite(o).all() for o in outs)


@torch.no_grad()
@pytest.mark.parametrize("hw, expected", [((256, 320), [(32, 40), (16, 20), (8, 10)]),
                                          ((304, 484), [(38, 61), (19, 31), (10, 16)])])
def test_small_preset_shapes_including_non_multiple_of_32(hw, expected):
    backbone = CSPDarknet(**SMALL).eval()
    neck = YOLOXPAFPN(backbone.out_channels, 32, num_csp_blocks=1).eval()
    feats = backbone(torch.randn(2, 3, *hw))
    assert [f.shape[1] for f in feats] == [32, 64, 128]
    outs = neck(feats)
    assert [tuple(o.shape) for o in outs] == [(2, 32, h, w) for h, w in expected]


def test_focus_patch_order_tl_bl_tr_br():
    x = torch.zeros(1, 3, 4, 6)
    x[..., 0::2, 0::2] = 1.0  # top-left
    x[..., 0::2, 1::2] = 2.0  # top-right
    x[..., 1::2, 0::2] = 3.0  # bottom-left
    x[..., 1::2, 1::2] = 4.0  # bottom-right
    stacked = Focus.space_to_depth(x)
    assert stacked.shape == (1, 12, 2, 3)
    expected = torch.tensor([1.0, 3.0, 2.0, 4.0]).repeat_interleave(3)  # channel blocks TL, BL, TR, BR
    assert torch.equal(stacked[0, :, 0, 0], expected)
    assert torch.equal(stacked.amin(dim=(2, 3)), stacked.amax(dim=(2, 3)))  # each channel is one constant
    # through the module: 1x1 identity conv + identity BN -> SiLU of the stacked channels
    focus = Focus(3, 12, kernel_size=1)
    focus.conv.conv.weight.data.copy_(torch.eye(12).view(12, 12, 1, 1))  # (12, 12) -> (C_out, C_in, 1, 1)
    identity_bn(focus)
    with torch.no_grad():
        out = focus(x)
    assert torch.allclose(out[0, :, 0, 0], F.silu(expected))


def test_stem_is_focus_with_3x3_conv(yolox_s):
    backbone, _ = yolox_s()
    assert isinstance(backbone.stem, Focus)
    assert backbone.stem.conv.conv.kernel_size == (3, 3) and backbone.stem.conv.conv.stride == (1, 1)
    with pytest.raises(ValueError, match="even"):
        backbone(torch.zeros(1, 3, 33, 64))


@torch.no_grad()
def test_csp_layer_and_spp_oracles():
    torch.manual_seed(0)
    csp = CSPLayer(16, 24, num_blocks=2, add_identity=True).eval()
    x = torch.randn(2, 16, 8, 8)
    main = csp.main_conv(x)
    for block in csp.blocks:
        main = block.conv2(block.conv1(main)) + main
    assert torch.allclose(csp(x), csp.final_conv(torch.cat([main, csp.short_conv(x)], 1)), atol=1e-6)

    spp = SPPBottleneck(16, 8).eval()
    y = spp.conv1(x)
    pooled = [F.max_pool2d(y, k, stride=1, padding=k // 2) for k in (5, 9, 13)]
    assert torch.allclose(spp(x), spp.conv2(torch.cat([y, *pooled], 1)), atol=1e-6)


@torch.no_grad()
def test_pafpn_dataflow_oracle():
    """The mmdet YOLOXPAFPN forward for 3 levels, written out literally."""
    torch.manual_seed(0)
    neck = YOLOXPAFPN((8, 16, 32), 8, num_csp_blocks=1).eval()
    c3, c4, c5 = torch.randn(1, 8, 16, 16), torch.randn(1, 16, 8, 8), torch.randn(1, 32, 4, 4)

    def up(t):
        return F.interpolate(t, scale_factor=2, mode="nearest")

    r5 = neck.reduce_layers[0](c5)
    p4 = neck.top_down_blocks[0](torch.cat([up(r5), c4], 1))
    r4 = neck.reduce_layers[1](p4)
    p3 = neck.top_down_blocks[1](torch.cat([up(r4), c3], 1))
    n4 = neck.bottom_up_blocks[0](torch.cat([neck.downsamples[0](p3), r4], 1))
    n5 = neck.bottom_up_blocks[1](torch.cat([neck.downsamples[1](n4), r5], 1))
    expected = [neck.out_convs[0](p3), neck.out_convs[1](n4), neck.out_convs[2](n5)]
    for got, want in zip(neck((c3, c4, c5)), expected):
        assert torch.allclose(got, want, atol=1e-6)


@torch.no_grad()
def test_backbone_returns_the_stage_outputs():
    torch.manual_seed(0)
    backbone = CSPDarknet(**SMALL).eval()
    x = torch.randn(1, 3, 64, 64)
    s1 = backbone.stage1(backbone.stem(x))
    s2 = backbone.stage2(s1)
    s3 = backbone.stage3(s2)
    s4 = backbone.stage4(s3)
    for got, want in zip(backbone(x), (s2, s3, s4)):
        assert torch.equal(got, want)


def test_bad_inputs_are_named():
    neck = YOLOXPAFPN((8, 16, 32), 8, num_csp_blocks=1)
    with pytest.raises(ValueError, match="expected 3 input levels"):
        neck([torch.zeros(1, 8, 4, 4)])
    with pytest.raises(ValueError, match="level 1"):
        neck([torch.zeros(1, 8, 8, 8), torch.zeros(1, 15, 4, 4), torch.zeros(1, 32, 2, 2)])
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        CSPDarknet(**SMALL)(torch.zeros(1, 1, 3, 32, 32))
