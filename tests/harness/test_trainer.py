"""The Trainer's schedule pieces against their formulas (whole-run behaviour is in test_train.py)."""

import math

import pytest
import torch

from lxl.api import compose
from lxl.harness.trainer import CyclicBeta1


def _opt(beta1=0.9):
    return torch.optim.AdamW([torch.nn.Parameter(torch.zeros(1))], lr=1e-3, betas=(beta1, 0.999))


def test_cyclic_beta1_follows_mmcvs_cosine():
    opt = _opt()
    cyc = CyclicBeta1(opt, total_steps=100, target_ratio=(0.85 / 0.95, 1.0), step_ratio_up=0.4)
    lo = 0.85 / 0.95
    assert cyc.factor(0) == pytest.approx(1.0)
    assert cyc.factor(20) == pytest.approx(lo + (1 - lo) * (1 + math.cos(math.pi * 0.5)) / 2)
    assert cyc.factor(40) == pytest.approx(lo)
    assert cyc.factor(70) == pytest.approx(1.0 + (lo - 1.0) * (1 + math.cos(math.pi * 0.5)) / 2)
    assert cyc.factor(100) == pytest.approx(1.0) and cyc.factor(500) == pytest.approx(1.0)
    cyc.apply(40)
    assert opt.param_groups[0]["betas"] == pytest.approx((0.9 * lo, 0.999))


def test_the_paper_config_feeds_the_cycle():
    mc = compose(["experiment=lxl_vod"]).optim.momentum_cycle
    assert mc.enabled and tuple(mc.target_ratio) == pytest.approx((0.85 / 0.95, 1.0)) and mc.step_ratio_up == 0.4
