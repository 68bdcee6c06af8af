"""``trainer.fast_step``: each fast kernel against the form it replaces (the literal formula), and the switch."""

import copy
import logging

import pytest
import torch
from omegaconf import OmegaConf

from lxl.api import build_model, compose
from lxl.harness.steps import build_optimizer
from lxl.model import set_fast_kernels
from lxl.radar.pillars import PFNLayer
from lxl.testing import make_batch
from lxl.view_transform.base import HeightCompression


def _close(b, a, tol=1e-5):
    """Equal within fp32 rounding at the tensor's scale: max |b - a| <= tol * max |a| (a gradient that is a
    difference of large sums, as a batch norm's, loses digits in its small elements in either order)."""
    assert b.shape == a.shape
    err, scale = float((b - a).detach().abs().max()), float(a.detach().abs().max())
    assert err <= tol * scale, (err, scale)


def _bias_before_bn(name):
    return name.startswith("convs.") and name.endswith(".bias") and int(name.split(".")[1]) % 3 == 0


def _pair(module):
    ref, fast = module, copy.deepcopy(module)
    set_fast_kernels(fast)
    assert fast.fast_kernel and not ref.fast_kernel
    return ref, fast


@pytest.mark.parametrize("last_layer", [False, True])
def test_the_pfn_norm_on_rows_is_the_norm_on_slots(last_layer):
    """Train mode: outputs, input and weight gradients and the running statistics of the (M*T, u) batch norm equal
    the (M, u, T) one's within fp32 rounding (inputs without ties, so the max over slots picks the same slot)."""
    torch.manual_seed(0)
    ref, fast = _pair(PFNLayer(13, 64, last_layer=last_layer).train())
    x = torch.randn(300, 10, 13) * 2 + 0.5
    g = torch.randn(300, 64) if last_layer else torch.randn(300, 10, 64)
    outs = []
    for mod in (ref, fast):
        xi = x.clone().requires_grad_()
        y = mod(xi)
        y.backward(g)
        outs.append((y, xi.grad, mod.linear.weight.grad, mod.norm.weight.grad, mod.norm.running_var))
    for a, b in zip(*outs):
        _close(b, a)
    assert outs[0][0].shape == outs[1][0].shape
    # eval mode (running statistics) and no pillar at all: the same in both
    ref.eval(), fast.eval()
    torch.testing.assert_close(fast(x), ref(x), rtol=1e-5, atol=1e-5)
    assert fast(torch.zeros(0, 10, 13)).shape == ref(torch.zeros(0, 10, 13)).shape


def test_the_1x1_height_compression_as_a_matmul_is_the_conv():
    """The fold of a fast lift (channels-last) and a plain contiguous map: the output and every gradient of the
    matmul form equal the conv's within fp32 rounding; a 3x3 first conv ignores the switch."""
    torch.manual_seed(0)
    ref, fast = _pair(HeightCompression(48, 5, 32, num_convs=3, first_kernel=1).train())
    for channels_last in (True, False):
        x = torch.randn(2, 240, 16, 24)
        if channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        g = torch.randn(2, 32, 16, 24)
        outs = []
        for mod in (ref, fast):
            mod.zero_grad(set_to_none=True)
            xi = x.clone(memory_format=torch.preserve_format).requires_grad_()
            y = mod(xi)
            y.backward(g)
            # a conv bias before a batch norm has no gradient but rounding's: its own tolerance
            outs.append((y, xi.grad, *[p.grad for n, p in mod.named_parameters() if not _bias_before_bn(n)]))
            assert all(float(p.grad.abs().max()) < 1e-4 for n, p in mod.named_parameters() if _bias_before_bn(n))
        for a, b in zip(*outs):
            _close(b, a)
    three = HeightCompression(48, 5, 32, num_convs=2, first_kernel=3)
    x = torch.randn(1, 240, 8, 8)
    before = three(x)
    set_fast_kernels(three)
    assert torch.equal(three(x), before)


@pytest.mark.parametrize("row", ["view_transform=lxl_occupancy", "view_transform=sampling", "model=lxl_r"])
def test_the_whole_model_with_fast_kernels_in_float64(row):
    """A smoke-preset detector in float64 (where the summation order is below every tolerance), from cached neck
    features as the small preset trains: the same loss and the same gradient of every parameter with and without the
    fast kernels."""
    from lxl.harness.feature_cache import neck_outputs

    cfg = compose(["experiment=smoke", row, "image.checkpoint=null", "image.norm_eval=false", "head.init=prior",
                   "model.compress_kernel=1"])  # the small preset's 1x1 height compression
    torch.manual_seed(0)
    ref = build_model(cfg).train()
    batch = make_batch(cfg, batch_size=2, seed=0, num_points=256)
    if ref.camera is not None:
        feats = neck_outputs(ref.camera.encoder, batch, cfg.dataset.image_mean, cfg.dataset.image_std)
        batch = type(batch)(**{**batch.__dict__, "neck_feats": tuple(f.double().unsqueeze(1) for f in feats)})
    batch = type(batch)(**{k: (v.double() if torch.is_tensor(v) and v.is_floating_point() else v)
                           for k, v in batch.__dict__.items()})
    ref = ref.double()
    fast = copy.deepcopy(ref)
    assert set_fast_kernels(fast) == (2 if ref.camera is not None else 1)  # the PFN layer (+ the compression)
    losses = []
    for mod in (ref, fast):
        torch.manual_seed(1)  # the BEV flip
        loss = mod.loss(batch)["loss"]
        loss.backward()
        losses.append(loss.detach())
    assert all(p.dtype == torch.float64 for p in fast.parameters())
    torch.testing.assert_close(losses[1], losses[0], rtol=1e-6, atol=0)  # the head sums its loss terms in fp32
    for (name, a), b in zip(ref.named_parameters(), fast.parameters()):
        if a.grad is None:
            assert b.grad is None, name
            continue
        _close(b.grad, a.grad, tol=1e-8) if float(a.grad.abs().max()) > 1e-9 else None


def test_build_optimizer_fuses_only_when_asked_and_the_config_leaves_it_open():
    node = compose(["experiment=smoke"]).optim.optimizer  # AdamW, _partial_
    p = [torch.nn.Parameter(torch.randn(4, 3))]
    assert build_optimizer(node, p).defaults["fused"] is None
    assert build_optimizer(node, p, fused=True).defaults["fused"] is True
    chosen = {**OmegaConf.to_container(node), "foreach": True}  # the config chose an implementation: kept
    opt = build_optimizer(chosen, p, fused=True)
    assert opt.defaults["fused"] is None and opt.defaults["foreach"] is True
    lbfgs = {"_target_": "torch.optim.LBFGS", "_partial_": True, "lr": 0.1}  # no fused implementation: plain
    assert isinstance(build_optimizer(lbfgs, p, fused=True), torch.optim.LBFGS)


def test_fused_adamw_steps_as_the_loop_does():
    """Five AdamW steps (weight decay, the trainer's betas) fused and in the per-tensor loop: within fp32 rounding."""
    torch.manual_seed(0)
    shapes = [(48, 480), (48,), (16, 16, 3, 3)]
    ref = [torch.nn.Parameter(torch.randn(s)) for s in shapes]
    fast = [torch.nn.Parameter(p.detach().clone()) for p in ref]
    start = [p.detach().clone() for p in ref]
    node = compose(["experiment=small"]).optim.optimizer
    opts = [build_optimizer(node, ref), build_optimizer(node, fast, fused=True)]
    for _ in range(5):
        for a, b in zip(ref, fast):
            a.grad = torch.randn_like(a)
            b.grad = a.grad.clone()
        for o in opts:
            o.step()
    assert all(float((a - p0).detach().abs().mean()) > 1e-3 for a, p0 in zip(ref, start))  # the weights moved
    for a, b in zip(ref, fast):
        torch.testing.assert_close(b, a, rtol=1e-6, atol=1e-7)


def test_the_trainer_switches_the_model_and_the_optimiser(tmp_path, caplog):
    from lxl.harness.runtime import DistInfo
    from lxl.harness.trainer import Trainer

    class _NoTracker:
        run_id = None

        def __getattr__(self, name):
            return lambda *a, **k: None

    def setup(*ov):
        cfg = compose(["experiment=smoke", f"paths.data_dir={tmp_path / 'data'}", *ov])
        t = Trainer(cfg, tmp_path / "run", _NoTracker(), DistInfo())
        t.setup()
        return t

    with caplog.at_level(logging.INFO, logger="lxl.harness.train"):
        fast = setup("trainer.fast_step=true")
    assert fast.opt.defaults["fused"] is True
    switched = [m for m in fast.model.modules() if hasattr(type(m), "fast_kernel")]
    assert switched and all(m.fast_kernel for m in switched)
    assert f"{len(switched)} modules on their fast kernels" in caplog.text
    plain = setup()
    assert plain.opt.defaults["fused"] is None
    assert not any(m.fast_kernel for m in plain.model.modules() if hasattr(type(m), "fast_kernel"))
