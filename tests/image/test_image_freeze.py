"""freeze(): no trainable parameters; BatchNorm pinned to eval (norm_eval=True) or following the parent (False)."""

import copy
import io

import pytest
import torch
from torch import nn

from lxl.image import YOLOXPAFPN, CSPDarknet, freeze

SMALL = {"deepen_factor": 0.33, "widen_factor": 0.125}


class Parent(nn.Module):
    """A stand-in for the Detector: a frozen image part plus a trainable layer."""

    def __init__(self) -> None:
        super().__init__()
        self.img_backbone = CSPDarknet(**SMALL)
        self.head = nn.Sequential(nn.Conv2d(128, 4, 1), nn.BatchNorm2d(4))

    def forward(self, x):
        return self.head(self.img_backbone(x)[-1])


def bn_stats(module):
    return {k: v.clone() for k, v in module.state_dict().items() if "running" in k or "num_batches" in k}


def batch_norms(module):
    return [m for m in module.modules() if isinstance(m, nn.BatchNorm2d)]


def test_norm_eval_true_keeps_bn_in_eval_under_parent_train():
    parent = Parent()
    keys = list(parent.state_dict())
    freeze(parent.img_backbone, norm_eval=True)
    assert not any(p.requires_grad for p in parent.img_backbone.parameters())
    assert all(p.requires_grad for p in parent.head.parameters())
    parent.train()
    assert all(not bn.training for bn in batch_norms(parent.img_backbone))
    assert parent.img_backbone.training and parent.head.training and parent.head[1].training
    before = bn_stats(parent.img_backbone)
    parent(torch.randn(2, 3, 64, 64)).sum().backward()
    after = bn_stats(parent.img_backbone)
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert parent.head[1].num_batches_tracked.item() == 1  # the trainable BN still trains
    assert list(parent.state_dict()) == keys and all(isinstance(bn, nn.BatchNorm2d) for bn in batch_norms(parent))


def test_norm_eval_false_updates_running_stats_as_lxl():
    backbone = freeze(CSPDarknet(**SMALL), norm_eval=False)
    assert sum(p.requires_grad for p in backbone.parameters()) == 0
    parent = nn.Sequential(backbone).train()
    assert all(bn.training for bn in batch_norms(backbone))
    before = bn_stats(backbone)
    with torch.no_grad():
        parent(torch.randn(2, 3, 64, 64))
    after = bn_stats(backbone)
    assert not torch.equal(before["stem.conv.bn.running_mean"], after["stem.conv.bn.running_mean"])
    assert after["stem.conv.bn.num_batches_tracked"].item() == 1


def test_frozen_module_survives_deepcopy_pickle_and_eval_switches():
    neck = freeze(YOLOXPAFPN((32, 64, 128), 32, num_csp_blocks=1), norm_eval=True)
    clone = copy.deepcopy(neck).train()
    assert all(not bn.training for bn in batch_norms(clone))
    buf = io.BytesIO()
    torch.save(neck, buf)
    buf.seek(0)
    loaded = torch.load(buf, weights_only=False).train()
    assert all(not bn.training for bn in batch_norms(loaded))
    freeze(neck, norm_eval=True)  # idempotent
    neck.eval().train()
    assert all(not bn.training for bn in batch_norms(neck))


def test_gradient_still_reaches_the_input_through_a_frozen_module():
    backbone = freeze(CSPDarknet(**SMALL), norm_eval=True)
    x = torch.randn(1, 3, 32, 32, requires_grad=True)
    backbone(x)[-1].sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0
    assert all(p.grad is None for p in backbone.parameters())


def test_unsupported_norm_is_named():
    with pytest.raises(TypeError, match="SyncBatchNorm"):
        freeze(nn.Sequential(nn.SyncBatchNorm(4)), norm_eval=True)
