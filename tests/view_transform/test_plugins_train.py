"""Every registered plugin composes from Hydra with the small and the paper presets and trains a step."""

import pytest
import torch

from lxl.api import build_model, compose
from lxl.testing import make_batch
from lxl.view_transform import VIEW_TRANSFORMS


def _train_step(cfg, batch_size):
    torch.manual_seed(0)
    model = build_model(cfg).train()
    vt = model.camera.view_transform
    assert type(vt) is VIEW_TRANSFORMS.get(cfg.view_transform.name)  # the composed option built its plugin
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-3)
    before = {n: p.detach().clone() for n, p in vt.named_parameters()}
    losses = model.loss(make_batch(cfg, batch_size=batch_size))
    assert torch.isfinite(losses["loss"])
    opt.zero_grad()
    losses["loss"].backward()
    opt.step()
    changed = [n for n, p in vt.named_parameters() if not torch.equal(p, before[n])]
    assert changed, "no view-transform parameter was updated"
    return losses


@pytest.mark.parametrize("name", VIEW_TRANSFORMS.names())
def test_small_preset_trains_a_step(name):
    losses = _train_step(compose(["experiment=small", f"view_transform={name}"]), batch_size=2)
    assert ("vt/depth" in losses) == (name == "depth_supervised")


@pytest.mark.slow
@pytest.mark.parametrize("name", VIEW_TRANSFORMS.names())
def test_paper_preset_trains_a_step(name):
    _train_step(compose(["experiment=lxl_vod", f"view_transform={name}"]), batch_size=1)
