"""YOLOX-S CSPDarknet / PAFPN state-dict keys and shapes against the table of MODEL.md §7.2 (written out by hand)."""

import pytest
import torch

from lxl.image import CSPDarknet

# ConvModule name -> (C_out, C_in, k), restated from MODEL.md §7.2 / §7.1 without looking at lxl.image.
BACKBONE_CONVS = {
    "stem.conv": (32, 12, 3),
    "stage1.0": (64, 32, 3),
    "stage1.1.main_conv": (32, 64, 1),
    "stage1.1.short_conv": (32, 64, 1),
    "stage1.1.final_conv": (64, 64, 1),
    "stage1.1.blocks.0.conv1": (32, 32, 1),
    "stage1.1.blocks.0.conv2": (32, 32, 3),
    "stage2.0": (128, 64, 3),
    "stage2.1.main_conv": (64, 128, 1),
    "stage2.1.short_conv": (64, 128, 1),
    "stage2.1.final_conv": (128, 128, 1),
    "stage2.1.blocks.0.conv1": (64, 64, 1),
    "stage2.1.blocks.0.conv2": (64, 64, 3),
    "stage2.1.blocks.1.conv1": (64, 64, 1),
    "stage2.1.blocks.1.conv2": (64, 64, 3),
    "stage2.1.blocks.2.conv1": (64, 64, 1),
    "stage2.1.blocks.2.conv2": (64, 64, 3),
    "stage3.0": (256, 128, 3),
    "stage3.1.main_conv": (128, 256, 1),
    "stage3.1.short_conv": (128, 256, 1),
    "stage3.1.final_conv": (256, 256, 1),
    "stage3.1.blocks.0.conv1": (128, 128, 1),
    "stage3.1.blocks.0.conv2": (128, 128, 3),
    "stage3.1.blocks.1.conv1": (128, 128, 1),
    "stage3.1.blocks.1.conv2": (128, 128, 3),
    "stage3.1.blocks.2.conv1": (128, 128, 1),
    "stage3.1.blocks.2.conv2": (128, 128, 3),
    "stage4.0": (512, 256, 3),
    "stage4.1.conv1": (256, 512, 1),
    "stage4.1.conv2": (512, 1024, 1),
    "stage4.2.main_conv": (256, 512, 1),
    "stage4.2.short_conv": (256, 512, 1),
    "stage4.2.final_conv": (512, 512, 1),
    "stage4.2.blocks.0.conv1": (256, 256, 1),
    "stage4.2.blocks.0.conv2": (256, 256, 3),
}

NECK_CONVS = {
    "reduce_layers.0": (256, 512, 1),
    "reduce_layers.1": (128, 256, 1),
    "top_down_blocks.0.main_conv": (128, 512, 1),
    "top_down_blocks.0.short_conv": (128, 512, 1),
    "top_down_blocks.0.final_conv": (256, 256, 1),
    "top_down_blocks.0.blocks.0.conv1": (128, 128, 1),
    "top_down_blocks.0.blocks.0.conv2": (128, 128, 3),
    "top_down_blocks.1.main_conv": (64, 256, 1),
    "top_down_blocks.1.short_conv": (64, 256, 1),
    "top_down_blocks.1.final_conv": (128, 128, 1),
    "top_down_blocks.1.blocks.0.conv1": (64, 64, 1),
    "top_down_blocks.1.blocks.0.conv2": (64, 64, 3),
    "downsamples.0": (128, 128, 3),
    "downsamples.1": (256, 256, 3),
    "bottom_up_blocks.0.main_conv": (128, 256, 1),
    "bottom_up_blocks.0.short_conv": (128, 256, 1),
    "bottom_up_blocks.0.final_conv": (256, 256, 1),
    "bottom_up_blocks.0.blocks.0.conv1": (128, 128, 1),
    "bottom_up_blocks.0.blocks.0.conv2": (128, 128, 3),
    "bottom_up_blocks.1.main_conv": (256, 512, 1),
    "bottom_up_blocks.1.short_conv": (256, 512, 1),
    "bottom_up_blocks.1.final_conv": (512, 512, 1),
    "bottom_up_blocks.1.blocks.0.conv1": (256, 256, 1),
    "bottom_up_blocks.1.blocks.0.conv2": (256, 256, 3),
    "out_convs.0": (128, 128, 1),
    "out_convs.1": (128, 256, 1),
    "out_convs.2": (128, 512, 1),
}

# Known YOLOX-S counts, computed by hand from the tables: sum over ConvModules of C_out*C_in*k*k + 2*C_out (BN).
YOLOX_S_BACKBONE_PARAMS = 4_212_672
YOLOX_S_NECK_PARAMS = 2_950_144
YOLOX_S_STAGE_PARAMS = {"stem": 3_520, "stage1": 37_376, "stage2": 230_912, "stage3": 920_576, "stage4": 3_020_288}


def expected_state(convs: dict[str, tuple[int, int, int]]) -> dict[str, tuple[int, ...]]:
    """ConvModule table -> the mmdet state-dict keys and shapes (conv without bias, BN with its 5 entries)."""
    out = {}
    for name, (c_out, c_in, k) in convs.items():
        out[f"{name}.conv.weight"] = (c_out, c_in, k, k)
        for buf in ("weight", "bias", "running_mean", "running_var"):
            out[f"{name}.bn.{buf}"] = (c_out,)
        out[f"{name}.bn.num_batches_tracked"] = ()
    return out


def conv_params(convs: dict[str, tuple[int, int, int]], prefix: str = "") -> int:
    return sum(o * i * k * k + 2 * o for name, (o, i, k) in convs.items() if name.startswith(prefix))


@pytest.mark.parametrize("index, table", [(0, BACKBONE_CONVS), (1, NECK_CONVS)], ids=["backbone", "neck"])
def test_state_dict_keys_and_shapes_equal_mmdet_table(index, table, yolox_s):
    state = yolox_s()[index].state_dict()
    expected = expected_state(table)
    assert set(state) == set(expected), (sorted(set(state) - set(expected)), sorted(set(expected) - set(state)))
    for key, shape in expected.items():
        assert tuple(state[key].shape) == shape, key


def test_spot_check_keys_from_checkpoint_issue_lists(yolox_s):
    backbone, neck = (m.state_dict() for m in yolox_s())
    assert backbone["stem.conv.conv.weight"].shape == (32, 12, 3, 3)
    assert backbone["stage1.0.conv.weight"].shape == (64, 32, 3, 3)
    assert backbone["stage1.1.main_conv.conv.weight"].shape == (32, 64, 1, 1)
    assert backbone["stage2.1.blocks.0.conv2.bn.running_mean"].shape == (64,)
    assert backbone["stage4.1.conv1.conv.weight"].shape == (256, 512, 1, 1)
    assert backbone["stage4.1.conv2.conv.weight"].shape == (512, 1024, 1, 1)
    assert neck["reduce_layers.0.conv.weight"].shape == (256, 512, 1, 1)
    assert neck["top_down_blocks.0.main_conv.conv.weight"].shape == (128, 512, 1, 1)
    assert neck["downsamples.1.conv.weight"].shape == (256, 256, 3, 3)
    assert neck["bottom_up_blocks.1.final_conv.conv.weight"].shape == (512, 512, 1, 1)
    assert neck["out_convs.2.conv.weight"].shape == (128, 512, 1, 1)
    assert backbone["stem.conv.bn.num_batches_tracked"].dtype == torch.long


def test_parameter_counts_per_stage_and_total(yolox_s):
    backbone, neck = yolox_s()
    assert conv_params(BACKBONE_CONVS) == YOLOX_S_BACKBONE_PARAMS
    assert conv_params(NECK_CONVS) == YOLOX_S_NECK_PARAMS
    for stage, n in YOLOX_S_STAGE_PARAMS.items():
        assert conv_params(BACKBONE_CONVS, stage) == n
        assert sum(p.numel() for p in getattr(backbone, stage).parameters()) == n, stage
    assert sum(p.numel() for p in backbone.parameters()) == YOLOX_S_BACKBONE_PARAMS
    assert sum(p.numel() for p in neck.parameters()) == YOLOX_S_NECK_PARAMS


def test_convmodule_norm_and_activation_settings(yolox_s):
    for m in [m for module in yolox_s() for m in module.modules()]:
        if isinstance(m, torch.nn.Conv2d):
            assert m.bias is None
        if isinstance(m, torch.nn.BatchNorm2d):
            assert m.momentum == 0.03 and m.eps == 0.001


def test_identity_shortcuts_as_mmdet(yolox_s):
    backbone, neck = yolox_s()
    for stage in ("stage1", "stage2", "stage3"):
        assert all(b.add_identity for b in getattr(backbone, stage)[1].blocks)
    assert not backbone.stage4[2].blocks[0].add_identity
    for blocks in (neck.top_down_blocks, neck.bottom_up_blocks):
        assert not any(b.add_identity for layer in blocks for b in layer.blocks)


def test_out_channels_and_strides(yolox_s):
    backbone, neck = yolox_s()
    assert backbone.out_channels == (128, 256, 512)
    assert backbone.strides == (8, 16, 32)
    assert yolox_s(widen_factor=0.125)[0].out_channels == (32, 64, 128)
    assert yolox_s(out_indices=(1, 2, 3, 4))[0].strides == (4, 8, 16, 32)
    assert neck.out_channels == 128


def test_depth_rule_and_p6():
    # num_blocks = max(round(n * deepen), 1): YOLOX-L (1.0) has 3 / 9 / 9 / 3 bottlenecks, P6 adds a 5th stage
    large = CSPDarknet(deepen_factor=1.0, widen_factor=0.125)
    assert [len(getattr(large, f"stage{i}")[-1].blocks) for i in (1, 2, 3, 4)] == [3, 9, 9, 3]
    p6 = CSPDarknet(deepen_factor=0.33, widen_factor=0.125, arch="P6", out_indices=(2, 3, 4, 5))
    assert p6.out_channels == (32, 64, 96, 128) and p6.strides == (8, 16, 32, 64)


@pytest.mark.parametrize("kwargs", [{"arch": "P7"}, {"out_indices": (2, 9)}])
def test_bad_arguments_are_named(kwargs):
    with pytest.raises(ValueError, match="arch|out_indices"):
        CSPDarknet(deepen_factor=0.33, widen_factor=0.5, **kwargs)
