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


class _NoTracker:
    run_id = None

    def __getattr__(self, name):
        return lambda *a, **k: None


@pytest.mark.parametrize("other", [["view_transform=sampling"], ["view_transform=crn_occupancy"], ["model=lxl_r"]])
def test_every_model_of_a_seed_draws_the_same_bev_flips(tmp_path, other):
    """The BEV flip draws from the global RNG; building different models draws different amounts from it. After
    setup every model of one seed is at the same point of the stream (so the rows of a sweep get the same flips,
    as they get the same data order), and another seed is elsewhere."""
    from lxl.harness.runtime import DistInfo
    from lxl.harness.trainer import Trainer

    def flips(*ov, seed=0):
        cfg = compose(["experiment=smoke", f"paths.data_dir={tmp_path / 'data'}", f"seed={seed}", *ov])
        Trainer(cfg, tmp_path / "run", _NoTracker(), DistInfo()).setup()
        return torch.rand(16)

    ref = flips("view_transform=lxl_occupancy")
    assert torch.equal(flips(*other), ref)
    assert not torch.equal(flips(*other, seed=1), ref)
