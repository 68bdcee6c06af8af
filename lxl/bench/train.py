"""Training-step time per plugin at the small preset, fp32 and bf16 autocast, with and without the feature cache
(``lxl-bench --train``).

Protocol: the preset's model with its image backbone + neck frozen from a checkpoint (BatchNorm statistics frozen,
as the small preset trains; the weights are random, which changes no timing), one optimiser step per call
(``model.loss`` under autocast, then :func:`lxl.harness.steps.optimizer_step`: backward, gradient clipping, AdamW),
on a fixed batch of ``batch_size`` frames from :func:`lxl.testing.make_batch` (collated like real frames, 1024 radar
points each). *Without cache*: the frozen encoder runs on the images every step (as a run without
``trainer.feature_cache``); *with cache*: the batch carries the neck outputs the cache would read (fp16-rounded,
as stored), so the step starts at the trainable projection. Data loading is not timed in either (the cache also
saves decoding the images only where the loader would otherwise need them; it reads them anyway for the image
shape and visualisations). Warm-up steps, then the median of timed steps, in a fresh process per plugin.
"""

from __future__ import annotations

import copy
import statistics
import tempfile
import time
from pathlib import Path

import torch

from lxl.bench.common import RADAR_POINTS_PER_FRAME, autocast, sync
from lxl.model import set_fast_kernels

MODES = ("fp32", "bf16", "fp32_cache", "bf16_cache")  # + "<mode>_fast" with fast=True


def step_flops(model, batch, dtype) -> tuple[int, int]:
    """(conv, matmul) FLOPs of one training step's forward and backward (``torch.utils.flop_counter``; the
    optimiser's elementwise update is not counted, as no elementwise op is)."""
    from torch.utils.flop_counter import FlopCounterMode

    from lxl.bench.model import _split_flops

    with FlopCounterMode(display=False) as counter:
        with autocast(batch.points.device, dtype):
            loss = model.loss(batch)["loss"]
        loss.backward()
    model.zero_grad(set_to_none=True)
    return _split_flops({str(k): v for k, v in counter.get_flop_counts().get("Global", {}).items()})


def bench_train_step(plugin: str | None, overrides: list[str], device: str, precisions: list[str], warmup: int,
                     runs: int, batch_size: int = 2, machine: dict | None = None, fast: bool = False) -> dict:
    """ms per optimiser step of one model (``plugin`` None = LXL-R, radar only) in every mode of ``precisions``
    x {no cache, cache}; with ``machine`` (:func:`lxl.bench.machine.machine_info`) each mode's forward + backward
    GFLOP, its FLOP floor at the measured conv / matmul throughput and the step's ratio to it. With ``fast``, every
    mode also as ``trainer.fast_step=true`` takes it (a copy of the model on its fast kernels, the optimiser fused),
    the two steps alternating (``<mode>_fast``: its times, the speed-up over the plain step and its floor ratio).
    Run it in a fresh process."""
    from lxl.api import build_model, compose
    from lxl.harness.feature_cache import neck_outputs
    from lxl.harness.pretrain import state_dict_of
    from lxl.harness.steps import optimizer_step
    from lxl.testing import make_batch

    dev = torch.device(device)
    with tempfile.TemporaryDirectory() as tmp:
        base = compose([*overrides, "image.checkpoint=null", "image.norm_eval=false"])
        torch.manual_seed(0)
        ckpt = Path(tmp) / "encoder.pth"
        torch.save({"meta": {"lxl_bench": "random weights, timing only"},
                    "state_dict": state_dict_of(build_model(base).camera.encoder)}, ckpt)
        model_ov = ["model=lxl_r"] if plugin is None else [f"view_transform={plugin}"]
        cfg = compose([*overrides, *model_ov, f"image.checkpoint={ckpt}", "image.freeze=true",
                       "image.norm_eval=true"])
        torch.manual_seed(0)
        model = build_model(cfg).to(dev).train()
    batch = make_batch(cfg, batch_size=batch_size, seed=0, num_points=RADAR_POINTS_PER_FRAME).to(dev)
    cached = None
    if model.camera is not None:
        feats = neck_outputs(model.camera.encoder, batch, cfg.dataset.image_mean, cfg.dataset.image_std)
        cached = type(batch)(**{**batch.__dict__,
                                "neck_feats": tuple(f.half().float().unsqueeze(1) for f in feats)})  # one camera
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-4)
    variants = [("", model, opt)]
    if fast:  # the same weights and optimiser settings, trainer.fast_step's kernels and fused AdamW
        model_fast = copy.deepcopy(model)
        set_fast_kernels(model_fast)
        opt_fast = torch.optim.AdamW([p for p in model_fast.parameters() if p.requires_grad], lr=1e-4, fused=True)
        variants.append(("_fast", model_fast, opt_fast))
    out: dict = {"plugin": plugin or "lxl_r (radar only)", "batch_size": batch_size, "warmup": warmup, "runs": runs,
                 "trainable_params_m": round(sum(p.numel() for p in params) / 1e6, 3)}
    for prec in precisions:
        dtype = None if prec == "fp32" else torch.bfloat16
        for use_cache in (False, True):
            if use_cache and cached is None:
                continue
            b = cached if use_cache else batch

            def step(net, optimiser, b=b, dtype=dtype):
                with autocast(dev, dtype):
                    loss = net.loss(b)["loss"]
                optimizer_step(net, optimiser, loss, grad_clip=10.0)

            for _ in range(warmup):
                for _, net, optimiser in variants:
                    step(net, optimiser)
            ts: dict[str, list[float]] = {tag: [] for tag, _, _ in variants}
            for _ in range(runs):  # the variants alternate: both see the same state of the machine
                for tag, net, optimiser in variants:
                    sync(dev)
                    t0 = time.perf_counter()
                    step(net, optimiser)
                    sync(dev)
                    ts[tag].append((time.perf_counter() - t0) * 1e3)
            key = prec + ("_cache" if use_cache else "")
            for tag, net, _ in variants:
                times = ts[tag]
                rec = {"median_ms": round(statistics.median(times), 1), "min_ms": round(min(times), 1),
                       "max_ms": round(max(times), 1)}
                if machine is not None:
                    suffix = "" if prec == "fp32" else f"_{prec}"
                    conv, mm = step_flops(net, b, dtype)
                    floor = (conv / (machine[f"conv_gflops{suffix}"] * 1e6)
                             + mm / (machine[f"matmul_gflops{suffix}"] * 1e6))
                    rec.update({"gflop": round((conv + mm) / 1e9, 3), "floor_ms": round(floor, 2),
                                "floor_ratio": round(statistics.median(times) / floor, 2) if floor > 0 else None})
                if tag:
                    rec["speedup"] = round(statistics.median(ts[""]) / statistics.median(times), 3)
                out[key + tag] = rec
    return out

