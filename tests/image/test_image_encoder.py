"""ImageEncoder: backbone -> neck -> shared projection, built from plain config values."""

import inspect
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from torch import nn

from lxl.api import compose
from lxl.image import YOLOXPAFPN, CSPDarknet, ImageEncoder

#: The paper's image branch (conf/image/yolox_s.yaml): YOLOX-S, 384-channel projection, no checkpoint.
PAPER = OmegaConf.to_container(compose(["experiment=lxl_vod"]).image, resolve=True)
SMALL = {**PAPER, "deepen_factor": 0.33, "widen_factor": 0.125, "neck_channels": 32, "channels": 48}


@pytest.fixture
def small_checkpoint(tmp_path) -> tuple[Path, YOLOXPAFPN]:
    ref_b = CSPDarknet(deepen_factor=0.33, widen_factor=0.125)
    ref_n = YOLOXPAFPN(ref_b.out_channels, 32, num_csp_blocks=1)
    for p in list(ref_b.parameters()) + list(ref_n.parameters()):
        nn.init.normal_(p)
    state = {**{f"backbone.{k}": v for k, v in ref_b.state_dict().items()},
             **{f"neck.{k}": v for k, v in ref_n.state_dict().items()}}
    path = tmp_path / "yolox_small.pth"
    torch.save({"state_dict": state, "meta": {"epoch": 1}}, path)
    return path, ref_n


def test_shapes_strides_and_channels():
    enc = ImageEncoder(**SMALL).eval()
    assert enc.out_channels == 48 and enc.strides == (8, 16, 32)
    with torch.no_grad():
        outs = enc(torch.randn(2, 3, 128, 192))
    assert [tuple(o.shape) for o in outs] == [(2, 48, 16, 24), (2, 48, 8, 12), (2, 48, 4, 6)]
    assert enc.neck.in_channels == (32, 64, 128)


def test_defaults_are_lxl_yolox_s_with_384_channel_projection():
    enc = ImageEncoder(**PAPER)
    assert enc.backbone.out_channels == (128, 256, 512) and enc.neck.out_channels == 128
    assert enc.out_channels == 384 and enc.proj.proj.weight.shape == (384, 128, 1, 1)
    assert not enc.frozen and all(p.requires_grad for p in enc.parameters()) and enc.load_report is None


def test_builds_from_the_image_config_keys():
    cfg = compose(["experiment=lxl_vod"]).image  # the composed node, as build_camera passes it
    enc = ImageEncoder(**cfg)
    assert enc.out_channels == cfg.channels and enc.neck.out_channels == cfg.neck_channels
    params = inspect.signature(ImageEncoder).parameters
    assert [k for k in cfg if params[k].default is not inspect.Parameter.empty] == []  # the YAML is the one place


def test_no_projection():
    enc = ImageEncoder(**{**SMALL, "channels": None})
    assert enc.proj is None and enc.out_channels == 32


def test_checkpoint_auto_freezes_and_norm_eval_survives_parent_train(small_checkpoint):
    path, ref_n = small_checkpoint
    enc = ImageEncoder(**{**SMALL, "checkpoint": str(path), "norm_eval": True})  # freeze: auto
    assert enc.frozen and enc.load_report is not None and enc.load_report.ok
    assert torch.equal(enc.neck.out_convs[0].conv.weight, ref_n.out_convs[0].conv.weight)
    trainable = {n for n, p in enc.named_parameters() if p.requires_grad}
    assert trainable == {"proj.proj.weight", "proj.proj.bias"}
    nn.ModuleDict({"image": enc}).train()  # what Detector.train() does
    assert not any(m.training for m in enc.modules() if isinstance(m, nn.BatchNorm2d))


def test_checkpoint_without_freeze_stays_trainable(small_checkpoint):
    enc = ImageEncoder(**{**SMALL, "checkpoint": str(small_checkpoint[0]), "freeze": False})
    assert not enc.frozen and all(p.requires_grad for p in enc.parameters())


def test_errors():
    with pytest.raises(ValueError, match="norm_eval=True only applies to a frozen backbone"):
        ImageEncoder(**{**SMALL, "norm_eval": True})
    with pytest.raises(ValueError, match="freeze: expected true, false or 'auto'"):
        ImageEncoder(**{**SMALL, "freeze": "yes"})
    with pytest.raises(ValueError, match="rearrange"):
        ImageEncoder(**SMALL)(torch.zeros(1, 1, 3, 64, 64))
    with pytest.raises(FileNotFoundError, match="missing.pth"):
        ImageEncoder(**{**SMALL, "checkpoint": "/nonexistent/missing.pth"})
