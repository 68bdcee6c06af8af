"""``lxl.harness.steps``: one optimiser step (the Trainer's, with and without a GradScaler) and the short training
loop of the overfit test and the benchmark's precision check."""

import copy

import pytest
import torch
from torch import nn

from lxl.harness.steps import optimizer_step, train_steps


def _model(seed: int = 0) -> nn.Module:
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(4, 8), nn.ReLU(), nn.Linear(8, 1))


def _loss(model: nn.Module, scale: float = 1.0) -> torch.Tensor:
    g = torch.Generator().manual_seed(1)
    x, y = torch.randn(16, 4, generator=g), torch.randn(16, 1, generator=g)
    return scale * ((model(x) - y) ** 2).mean()


def _hand_step(model, opt, loss, clip):
    opt.zero_grad()
    loss.backward()
    norm = torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
    opt.step()
    return norm


@pytest.mark.parametrize("clip", [10.0, 0.01])  # 10: no clipping here; 0.01: clips
def test_optimizer_step_matches_a_hand_written_step(clip):
    a = _model()
    b = copy.deepcopy(a)
    opt_a, opt_b = (torch.optim.AdamW(m.parameters(), lr=1e-2, weight_decay=0.01) for m in (a, b))
    for _ in range(3):
        na = optimizer_step(a, opt_a, _loss(a), clip)
        nb = _hand_step(b, opt_b, _loss(b), clip)
        assert torch.equal(na, nb)
    for pa, pb in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(pa, pb)


def test_optimizer_step_clips_the_global_norm_and_clears_stale_gradients():
    model = _model()
    for p in model.parameters():
        p.grad = torch.full_like(p, 1e6)  # stale gradients: zero_grad must drop them, not add to them
    before = [p.detach().clone() for p in model.parameters()]
    opt = torch.optim.SGD(model.parameters(), lr=1.0)
    loss = _loss(model, scale=1e4)  # a gradient norm far above the clip
    norm = optimizer_step(model, opt, loss, grad_clip=0.5)
    ref = _model()
    _loss(ref, scale=1e4).backward()
    true_norm = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(p.grad) for p in ref.parameters()]))
    assert torch.allclose(norm, true_norm, rtol=1e-6) and norm > 100  # the pre-clip norm, of this loss only
    # plain SGD with lr 1: the update is minus the clipped gradient, so its global norm is the clip
    delta = torch.cat([(p.detach() - b).flatten() for p, b in zip(model.parameters(), before, strict=True)])
    assert torch.linalg.vector_norm(delta).item() == pytest.approx(0.5, rel=1e-4)
    # and it points along the true gradient
    grad = torch.cat([p.grad.flatten() for p in ref.parameters()])
    assert torch.allclose(delta, -0.5 * grad / grad.norm(), rtol=1e-4, atol=1e-7)


def test_optimizer_step_with_a_grad_scaler_clips_the_unscaled_gradients():
    """Scaled by 2**10 then unscaled (exact in fp32): the same step, clipping included, as without a scaler."""
    a = _model()
    b = copy.deepcopy(a)
    opt_a, opt_b = (torch.optim.SGD(m.parameters(), lr=0.1) for m in (a, b))
    scaler = torch.amp.GradScaler("cpu", init_scale=2.0**10)
    na = optimizer_step(a, opt_a, _loss(a), grad_clip=0.05, scaler=scaler)
    nb = _hand_step(b, opt_b, _loss(b), 0.05)
    assert torch.allclose(na, nb, rtol=1e-6) and nb > 0.05  # the unscaled norm, and it clipped
    for pa, pb in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.allclose(pa, pb, rtol=1e-6, atol=1e-8)
    assert scaler.get_scale() == 2.0**10  # finite gradients: stepped, scale unchanged (growth after 2000 steps)


def test_optimizer_step_with_a_grad_scaler_skips_a_non_finite_step():
    model = _model()
    before = [p.detach().clone() for p in model.parameters()]
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    scaler = torch.amp.GradScaler("cpu", init_scale=2.0**10)
    optimizer_step(model, opt, _loss(model) * float("inf"), grad_clip=1.0, scaler=scaler)
    assert all(torch.equal(p, b) for p, b in zip(model.parameters(), before, strict=True))
    assert scaler.get_scale() == 2.0**9  # backed off


@pytest.mark.parametrize("clip", [0.0, -1.0])
def test_optimizer_step_refuses_a_non_positive_clip(clip):
    model = _model()
    with pytest.raises(ValueError, match="grad_clip"):
        optimizer_step(model, torch.optim.SGD(model.parameters(), lr=0.1), _loss(model), clip)


class _Batch:
    def __init__(self, x, y):
        self.x, self.y = x, y

    def to(self, device):
        return _Batch(self.x.to(device), self.y.to(device))


class _Regressor(nn.Module):
    """A model with ``loss(batch) -> {"loss": ...}``, like ``Detector``."""

    def __init__(self):
        super().__init__()
        self.net = _model()

    def loss(self, batch):
        return {"loss": ((self.net(batch.x) - batch.y) ** 2).mean()}


def _batches(n: int = 3):
    g = torch.Generator().manual_seed(2)
    return [_Batch(torch.randn(4, 4, generator=g), torch.randn(4, 1, generator=g)) for _ in range(n)]


@pytest.mark.parametrize(("steps", "whole_epochs", "expected"), [(5, False, 5), (5, True, 6), (6, True, 6),
                                                                  (0, False, 0), (0, True, 0)])
def test_train_steps_matches_the_hand_written_loop(steps, whole_epochs, expected):
    """The loop of the overfit test (whole epochs) and of the precision check (stop at ``steps``)."""
    batches = _batches()
    a = _Regressor()
    b = copy.deepcopy(a)
    opt_a, opt_b = (torch.optim.AdamW(m.parameters(), lr=2e-3, weight_decay=0.01) for m in (a, b))
    seen = []
    losses = train_steps(a, batches, opt_a, steps, grad_clip=10.0, whole_epochs=whole_epochs,
                         on_step=lambda i, v: seen.append((i, v)))
    ref, step = [], 0
    while step < steps:
        for batch in batches:
            loss = b.loss(batch)["loss"]
            opt_b.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(b.parameters(), 10.0)
            opt_b.step()
            ref.append(loss.item())
            step += 1
            if not whole_epochs and step >= steps:
                break
    assert len(losses) == expected and losses == ref
    assert seen == list(enumerate(ref, start=1))
    for pa, pb in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(pa, pb)


def test_train_steps_refuses_an_empty_loader_and_negative_steps():
    model = _Regressor()
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    with pytest.raises(ValueError, match="batches"):
        train_steps(model, [], opt, steps=3)
    with pytest.raises(ValueError, match="steps"):
        train_steps(model, _batches(), opt, steps=-1)
