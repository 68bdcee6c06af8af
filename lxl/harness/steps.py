"""One optimiser step and a short training loop: the step the Trainer takes, and the loop the benchmark's
precision check and the overfit test train with.

    loss = model.loss(batch)["loss"]
    grad_norm = optimizer_step(model, optimizer, loss, grad_clip=10.0, scaler=scaler)

    losses = train_steps(model, loader, optimizer, steps=400, grad_clip=10.0)
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable, Iterable
from typing import Any, NamedTuple

import torch
from torch import nn


def build_optimizer(node: Any, params: list[nn.Parameter], fused: bool = False) -> torch.optim.Optimizer:
    """The optimiser of a ``conf/optim`` ``optimizer`` node (a Hydra ``_target_`` with ``_partial_: true``) over
    ``params``; with ``fused`` and an optimiser that has a fused implementation (``fused`` in its signature: AdamW,
    Adam, SGD, ...), and a node that chooses neither ``fused`` nor ``foreach`` itself, the fused one (the same
    update in one kernel per step: equal within fp32 rounding; ``trainer.fast_step``)."""
    from hydra.utils import instantiate

    factory = instantiate(node)
    target = getattr(factory, "func", factory)
    chosen = {"fused", "foreach"} & set(getattr(factory, "keywords", {}) or {})
    if fused and not chosen and "fused" in inspect.signature(target).parameters:
        return factory(params, fused=True)
    return factory(params)


def optimizer_step(model: nn.Module, optimizer: torch.optim.Optimizer, loss: torch.Tensor, grad_clip: float,
                   scaler: torch.amp.GradScaler | None = None) -> torch.Tensor:
    """Zero the gradients, back-propagate ``loss``, clip the global gradient norm to ``grad_clip``, step.

    With a ``GradScaler`` (fp16 autocast) the loss is scaled before the backward and the gradients unscaled
    before clipping, so ``grad_clip`` applies to the true gradients; the scaler then steps (skipping a step with
    inf / NaN gradients) and updates its scale.

    Args:
        model: whose ``parameters()`` are clipped (those the optimiser updates).
        optimizer: the optimiser to step.
        loss: () scalar loss with a graph to ``model``'s parameters.
        grad_clip: max L2 norm of all gradients together (``torch.nn.utils.clip_grad_norm_``); must be > 0.
        scaler: an enabled ``torch.amp.GradScaler``, or None (fp32 / bf16).

    Returns:
        () the total gradient norm before clipping (of the unscaled gradients).
    """
    if not grad_clip > 0:
        raise ValueError(f"grad_clip: expected a positive max gradient norm, got {grad_clip!r}")
    optimizer.zero_grad(set_to_none=True)
    if scaler is not None:
        scaler.scale(loss).backward()
        scaler.unscale_(optimizer)
    else:
        loss.backward()
    norm = torch.nn.utils.clip_grad_norm_(model.parameters(), float(grad_clip))
    if scaler is not None:
        scaler.step(optimizer)
        scaler.update()
    else:
        optimizer.step()
    return norm


def train_steps(model: nn.Module, batches: Iterable, optimizer: torch.optim.Optimizer, steps: int,
                grad_clip: float = 10.0, device: str | torch.device = "cpu", whole_epochs: bool = False,
                on_step: Callable[[int, float], None] | None = None) -> list[float]:
    """Train ``model`` (in its current mode) for ``steps`` steps of :func:`optimizer_step`, iterating ``batches``
    (a ``DataLoader`` of ``lxl.types.Batch``) again from the start as often as needed.

    Each step: ``model.loss(batch.to(device))["loss"]``, then :func:`optimizer_step` (fp32, no scaler).

    Args:
        steps: optimiser steps (>= 0).
        whole_epochs: keep going to the end of the epoch in which step ``steps`` falls (the loop ends only between
            epochs; ``steps`` is then the minimum).
        on_step: called after every step with (step number from 1, loss).

    Returns:
        the loss of every step, in order (``len == steps``, or the whole epochs' count).
    """
    if steps < 0:
        raise ValueError(f"steps: expected >= 0 optimiser steps, got {steps}")
    losses: list[float] = []
    while len(losses) < steps:
        before = len(losses)
        for batch in batches:
            loss = model.loss(batch.to(device))["loss"]
            optimizer_step(model, optimizer, loss, grad_clip)
            losses.append(loss.item())
            if on_step is not None:
                on_step(len(losses), losses[-1])
            if not whole_epochs and len(losses) >= steps:
                break
        if len(losses) == before:
            raise ValueError(f"batches: expected at least one batch per epoch to train {steps} steps, got none")
    return losses


class Fit(NamedTuple):
    """What :func:`fit_train_split` returns."""

    model: nn.Module  # still in train mode, on the device it trained on
    stats: object  # the train split's feature statistics (``lxl.data.pipeline.feature_stats``), to build eval sets
    losses: list[float]  # the loss of every step, in order
    train_s: float  # seconds of the training loop alone (no data generation, no model building)


def fit_train_split(cfg, steps: int, lr: float = 2e-3, weight_decay: float = 0.01, grad_clip: float = 10.0,
                    batch_size: int = 2, device: str = "cpu", whole_epochs: bool = False,
                    on_step: Callable[[int, float], None] | None = None) -> Fit:
    """Fit a fresh model of ``cfg`` to its train split: :func:`train_steps` with AdamW (fp32, shuffled batches of
    ``batch_size`` in a seeded order). The overfit test and the benchmark's precision check train with it.

    ``torch.manual_seed(0)`` first (the model's initialisation), the data generated if missing, the loader's
    shuffle seeded with 0: a given config trains to the same weights every time (on one device and thread count).

    Args:
        steps, whole_epochs, on_step: as for :func:`train_steps`.
    """
    from lxl.api import build_model
    from lxl.data.pipeline import build_dataset, build_loader, ensure_dataset, feature_stats

    torch.manual_seed(0)
    ensure_dataset(cfg, progress=False)
    stats = feature_stats(cfg)
    train = build_dataset(cfg, "train", True, stats)
    loader = build_loader(cfg, train, batch_size=batch_size, shuffle=True, generator=torch.Generator().manual_seed(0))
    model = build_model(cfg).train().to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
    t0 = time.perf_counter()
    losses = train_steps(model, loader, opt, steps, grad_clip, device, whole_epochs=whole_epochs, on_step=on_step)
    return Fit(model, stats, losses, time.perf_counter() - t0)
