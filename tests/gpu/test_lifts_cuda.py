"""Every registered lift on CUDA computes what it computes on the CPU: the whole detector at the smoke preset, the
same weights and batch, every loss term and every gradient of one backward pass; and each lift's implementations
(fast and literal) agree on CUDA as they do on the CPU."""

import pytest
import torch

from lxl.api import compose
from lxl.testing import compare_devices, make_view_transform_input, plugin_from_yaml
from lxl.view_transform import VIEW_TRANSFORMS

pytestmark = pytest.mark.gpu

# Eval mode: the two devices compute one function and differ by fp32 rounding in other reduction orders. The loss
# terms are sums over the BEV (1e-5 relative); a gradient passes through the whole network backwards (1e-4).
LOSS_RTOL, GRAD_RTOL = 1e-5, 1e-4
# Training mode: BatchNorm divides by the batch's standard deviation, which amplifies the rounding differences of
# near-constant channels of a random network at batch 2; only the gradient as a whole is held (5e-2).
TRAIN_GRAD_TOTAL_RTOL = 5e-2
MODELS = [[f"view_transform={n}"] for n in VIEW_TRANSFORMS.names()] + [["model=lxl_r"]]
IDS = VIEW_TRANSFORMS.names() + ["lxl_r"]


@pytest.mark.parametrize("extra", MODELS, ids=IDS)
def test_forward_and_backward_match_the_cpu(extra, device):
    r = compare_devices(["experiment=smoke", *extra], device)
    assert r["loss"] <= LOSS_RTOL, r
    assert r["grad"] <= GRAD_RTOL, r


@pytest.mark.parametrize("extra", MODELS, ids=IDS)
def test_training_mode_gradients_match_the_cpu_as_a_whole(extra, device):
    r = compare_devices(["experiment=smoke", *extra], device, train=True)
    assert r["loss"] <= 1e-3, r
    assert r["grad_total"] <= TRAIN_GRAD_TOTAL_RTOL, r


WITH_IMPLS = [n for n in VIEW_TRANSFORMS.names() if len(VIEW_TRANSFORMS.get(n).impls) > 1]


@pytest.mark.parametrize("name", WITH_IMPLS)
def test_every_implementation_agrees_on_cuda(name, device):
    cfg = compose(["experiment=smoke", f"view_transform={name}"])
    inp, grid = make_view_transform_input(cfg, in_channels=8, dtype=torch.float64, device=device)
    cls = VIEW_TRANSFORMS.get(name)
    torch.manual_seed(0)
    plugins = {impl: plugin_from_yaml(name, grid, 8, (8, 16, 32), cfg, impl=impl).double().to(device).eval()
               for impl in cls.impls}
    outs = {}
    for impl, vt in plugins.items():
        vt.load_state_dict(plugins[cls.impls[0]].state_dict())  # the same weights
        with torch.no_grad():
            outs[impl] = vt(inp.restrict(vt.needs)).bev
    ref = outs[cls.impls[0]]
    assert ref.device.type == torch.device(device).type
    for impl, got in outs.items():
        err = float((got - ref).abs().max() / ref.abs().max().clamp_min(1e-30))
        assert err <= 1e-9, f"{name}: {impl} vs {cls.impls[0]} on CUDA: max relative error {err:.2e}"
