"""The Trainer's schedule pieces against their formulas (whole-run behaviour is in test_train.py)."""

import logging
import math
import os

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


def test_determinism_switches_torch_to_deterministic_algorithms(monkeypatch):
    """``trainer.deterministic=true``: deterministic algorithms (warning, not failing, where an op has none), cuDNN
    autotuning off, cuBLAS's fixed workspace; false leaves torch as it is."""
    from lxl.harness.runtime import use_determinism

    monkeypatch.delenv("CUBLAS_WORKSPACE_CONFIG", raising=False)
    before = (torch.are_deterministic_algorithms_enabled(), torch.backends.cudnn.benchmark,
              torch.backends.cudnn.deterministic)
    use_determinism(False)
    assert not torch.are_deterministic_algorithms_enabled() and "CUBLAS_WORKSPACE_CONFIG" not in os.environ
    try:
        use_determinism(True)
        assert torch.are_deterministic_algorithms_enabled()
        assert torch.is_deterministic_algorithms_warn_only_enabled()
        assert not torch.backends.cudnn.benchmark and torch.backends.cudnn.deterministic
        assert os.environ["CUBLAS_WORKSPACE_CONFIG"] == ":4096:8"
    finally:
        torch.use_deterministic_algorithms(before[0])
        torch.backends.cudnn.benchmark, torch.backends.cudnn.deterministic = before[1:]
        logging.captureWarnings(False)


def test_under_torchrun_a_process_group_is_made_at_world_size_one(monkeypatch):
    """``torchrun --nproc_per_node=1`` runs the DDP path (a gloo group on the CPU, NCCL on a GPU); a plain command
    makes none."""
    import torch.distributed as td

    from lxl.harness.runtime import init_distributed

    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert init_distributed("cpu").group is False and not td.is_initialized()
    for k, v in {"WORLD_SIZE": "1", "RANK": "0", "LOCAL_RANK": "0", "MASTER_ADDR": "127.0.0.1",
                 "MASTER_PORT": str(29500 + os.getpid() % 1000)}.items():
        monkeypatch.setenv(k, v)
    try:
        d = init_distributed("cpu")
        assert d.group and d.world == 1 and d.main and td.get_backend() == "gloo"
    finally:
        if td.is_initialized():
            td.destroy_process_group()
