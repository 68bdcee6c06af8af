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
    return losses, model


@pytest.mark.parametrize("name", VIEW_TRANSFORMS.names())
def test_small_preset_trains_a_step(name):
    losses, _ = _train_step(compose(["experiment=small", f"view_transform={name}"]), batch_size=2)
    assert ("vt/depth" in losses) == (name == "depth_supervised")


@pytest.mark.slow
@pytest.mark.parametrize("name", VIEW_TRANSFORMS.names())
def test_paper_preset_trains_a_step(name):
    _train_step(compose(["experiment=lxl_vod", f"view_transform={name}"]), batch_size=1)


# every option cell of the lift x assistance axis, and deformable attention's radar-initialised queries
CELLS = [(n, [f"assist={a}"]) for n in VIEW_TRANSFORMS.names() for a in VIEW_TRANSFORMS.get(n).assists if a != "none"]
CELLS += [("deformable_attention", ["view_transform.query_init=radar"]),
          ("deformable_attention", ["view_transform.query_init=radar", "assist=occupancy"])]


@pytest.mark.parametrize("name,options", CELLS, ids=[f"{n}-{'-'.join(o)}" for n, o in CELLS])
def test_small_preset_trains_a_step_in_every_option_cell(name, options):
    cfg = compose(["experiment=small", f"view_transform={name}", *options])
    losses, model = _train_step(cfg, batch_size=2)
    vt = model.camera.view_transform
    # the builder wires what the cell needs: the occupancy net for occupancy, the radar BEV for radar queries
    assert (model.occupancy is not None) == ("radar_occupancy" in vt.needs)
    assert ("vt/depth" in losses) == ("assist=depth_supervision" in options)
    if "view_transform.query_init=radar" in options:  # the radar BEV reaches the queries: its projection trains
        assert vt.query_init == "radar" and "radar_bev" in vt.needs
        radar = [p for n, p in vt.named_parameters() if n.startswith("radar_proj")]
        assert radar and all(p.grad is not None and p.grad.abs().sum() > 0 for p in radar)
