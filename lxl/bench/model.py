"""The whole detector: ``Detector.predict`` latency per precision, the per-module breakdown from forward hooks,
FLOPs (``torch.utils.flop_counter``), the compute floor from the measured machine throughput, peak memory."""

from __future__ import annotations

import math
import resource
import statistics
import time

import torch
from torch import nn

from lxl.bench.common import RADAR_POINTS_PER_FRAME, autocast, sync

CONV_OPS = ("convolution", "_convolution", "convolution_backward", "cudnn_convolution", "mkldnn_convolution")
MM_OPS = ("mm", "addmm", "bmm", "baddbmm", "_scaled_mm", "_scaled_dot_product")


class StageRecorder:
    """Forward pre/post hooks on named modules: per-call wall time and (optionally) FLOPs, summed per name."""

    def __init__(self, modules: dict[str, nn.Module | None], device: torch.device) -> None:
        self.device = device
        self.flops: object | None = None  # a FlopCounterMode while counting
        self.times: dict[str, float] = {}
        self.counts: dict[str, dict[str, int]] = {}
        self._open: dict[str, tuple[float, dict]] = {}
        self._handles = []
        for name, mod in modules.items():
            if mod is None:
                continue
            self._handles.append(mod.register_forward_pre_hook(self._pre(name)))
            self._handles.append(mod.register_forward_hook(self._post(name)))

    def _snapshot(self) -> dict:
        if self.flops is None:
            return {}
        return {str(op): int(n) for op, n in self.flops.get_flop_counts().get("Global", {}).items()}

    def _pre(self, name):
        def hook(mod, args):
            sync(self.device)
            self._open[name] = (time.perf_counter(), self._snapshot())
        return hook

    def _post(self, name):
        def hook(mod, args, out):
            sync(self.device)
            t0, f0 = self._open.pop(name)
            self.times[name] = self.times.get(name, 0.0) + (time.perf_counter() - t0) * 1e3
            f1 = self._snapshot()
            acc = self.counts.setdefault(name, {})
            for op, n in f1.items():
                acc[op] = acc.get(op, 0) + n - f0.get(op, 0)
        return hook

    def reset(self) -> None:
        self.times, self.counts = {}, {}

    def remove(self) -> None:
        for h in self._handles:
            h.remove()


def _split_flops(counts: dict[str, int]) -> tuple[int, int]:
    """(conv, matmul) FLOPs of an op -> count mapping (op names like ``aten.convolution``)."""
    conv = sum(n for op, n in counts.items() if op.split(".")[-1] in CONV_OPS)
    mm = sum(n for op, n in counts.items() if op.split(".")[-1] in MM_OPS)
    return conv, mm


def _combine(parts: dict[str, dict], plus: list[str], minus: list[str] = ()) -> dict:
    """``sum(plus) - sum(minus)`` of per-module records ``{"ms", "conv", "mm"}`` (missing names count 0)."""
    out = {"ms": 0.0, "conv": 0, "mm": 0}
    for sign, names in ((1, plus), (-1, minus)):
        for n in names:
            p = parts.get(n)
            if p is not None:
                for k in out:
                    out[k] += sign * p[k]
    return out


MODULE_ROWS = ("voxelisation", "radar branch", "occupancy net", "image backbone+neck", "depth net", "view transform",
               "height compression", "fusion", "head", "decode+NMS")


def module_rows(parts: dict[str, dict], total_ms: float, total_flops: tuple[int, int]) -> dict[str, dict]:
    """The breakdown rows from the hooked modules (see the module docstring); rows sum to the end-to-end time."""
    top = ["radar", "occupancy", "camera", "fusion", "head"]
    rows = {
        "voxelisation": _combine(parts, ["pillars"], ["pfn", "scatter"]),
        "radar branch": _combine(parts, ["radar", "pfn", "scatter"], ["pillars"]),  # PFN + scatter + SECOND + FPN
        "occupancy net": _combine(parts, ["occupancy"]),
        "image backbone+neck": _combine(parts, ["camera"], ["depth_head", "view_transform"]),
        "depth net": _combine(parts, ["depth_head"]),
        "view transform": _combine(parts, ["view_transform"], ["compress"]),
        "height compression": _combine(parts, ["compress"]),
        "fusion": _combine(parts, ["fusion"]),
        "head": _combine(parts, ["head"]),
    }
    hooked = _combine(parts, top)
    rows["decode+NMS"] = {"ms": total_ms - hooked["ms"], "conv": total_flops[0] - hooked["conv"],
                          "mm": total_flops[1] - hooked["mm"]}
    return rows


def to_channels_last(model: nn.Module) -> nn.Module:
    """Convert every 4-D parameter (the 2-D convs' weights) to ``torch.channels_last`` in place; convs then run
    NHWC and hand NHWC on (the fast lift already writes its output NHWC)."""
    for p in model.parameters():
        if p.dim() == 4:
            p.data = p.data.contiguous(memory_format=torch.channels_last)
    return model


def _stage_modules(model) -> dict[str, nn.Module | None]:
    cam = model.camera
    vt = cam.view_transform if cam is not None else None
    return {
        "radar": model.radar, "pillars": model.radar.pillars, "pfn": model.radar.pillars.pfn,
        "scatter": model.radar.pillars.scatter, "occupancy": model.occupancy, "camera": cam,
        "depth_head": cam.depth_head if cam is not None else None, "view_transform": vt,
        "compress": vt.compress if vt is not None else None, "fusion": model.fusion, "head": model.head,
    }


def bench_compiled(model, batch, device: torch.device, precisions: list[str], warmup: int, runs: int,
                   eager: dict) -> dict:
    """``torch.compile(model.predict)`` (inductor, default mode) timed as the eager rows are: the first call (which
    compiles; voxelisation and NMS are data-dependent and run between compiled graphs), then the median of ``runs``
    calls after ``warmup``. ``eager``: the eager rows of the same model, which the speed-up and the pay-off (how
    many calls the compile time takes to win back) are against."""
    out = {}
    for prec in precisions:
        torch._dynamo.reset()
        fn = torch.compile(model.predict)
        dtype = None if prec == "fp32" else torch.bfloat16
        with torch.inference_mode(), autocast(device, dtype):
            sync(device)
            t0 = time.perf_counter()
            fn(batch)
            sync(device)
            first = (time.perf_counter() - t0) * 1e3
            for _ in range(warmup):
                fn(batch)
            per_run = []
            for _ in range(runs):
                sync(device)
                t0 = time.perf_counter()
                fn(batch)
                sync(device)
                per_run.append((time.perf_counter() - t0) * 1e3)
        med, eager_ms = statistics.median(per_run), eager[prec]["latency_ms"]
        saved = eager_ms - med
        out[prec] = {"latency_ms": round(med, 2), "min_ms": round(min(per_run), 2), "max_ms": round(max(per_run), 2),
                     "fps": round(1e3 / med, 3), "first_call_ms": round(first, 1),
                     "compile_s": round((first - med) / 1e3, 2), "speedup_vs_eager": round(eager_ms / med, 3),
                     "payoff_calls": math.ceil((first - med) / saved) if saved > 0 else None}
    return out


def bench_model(overrides: list[str], device: str | torch.device, precisions: list[str], warmup: int, runs: int,
                machine: dict, channels_last: bool, compile: list[str] = ()) -> dict:
    """Latency, breakdown, FLOPs, floor and peak memory of one model (run it in a fresh subprocess: the peak memory
    is the process's max-RSS growth).

    Args:
        overrides: the model's config overrides (preset + variant).
        precisions: "fp32" (no autocast) and / or "bf16" (autocast), timed in this order.
        warmup: untimed runs before the timed ones (the first builds the calibration look-up table).
        runs: timed runs per precision.
        machine: :func:`lxl.bench.machine.machine_info` of this machine (the floor's conv / matmul GFLOP/s).
        channels_last: convert the 2-D convs' weights to ``torch.channels_last`` first.
        compile: the precisions in which to also time ``torch.compile(model.predict)`` (:func:`bench_compiled`;
            the result's ``compiled``).
    """
    from torch.utils.flop_counter import FlopCounterMode

    from lxl.api import build_model, compose
    from lxl.testing import make_batch

    torch.manual_seed(0)
    device = torch.device(device)
    cfg = compose(overrides)
    model = build_model(cfg).eval().to(device)
    batch = make_batch(cfg, batch_size=1, seed=0, num_points=RADAR_POINTS_PER_FRAME).to(device)
    result: dict = {"params_m": round(sum(p.numel() for p in model.parameters()) / 1e6, 2)}
    if channels_last:
        to_channels_last(model)
    rec = StageRecorder(_stage_modules(model), device)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    for prec in precisions:
        dtype = None if prec == "fp32" else torch.bfloat16
        with torch.inference_mode(), autocast(device, dtype):
            sync(device)
            t0 = time.perf_counter()
            model.predict(batch)  # warm-up 0: builds the calibration look-up table
            sync(device)
            first = (time.perf_counter() - t0) * 1e3
            for _ in range(warmup - 1):
                model.predict(batch)
            per_run, per_parts = [], []
            for _ in range(runs):
                rec.reset()
                sync(device)
                t0 = time.perf_counter()
                model.predict(batch)
                sync(device)
                per_run.append((time.perf_counter() - t0) * 1e3)
                per_parts.append(dict(rec.times))
            rec.reset()
            counter = FlopCounterMode(display=False)
            rec.flops = counter
            with counter:
                model.predict(batch)
            rec.flops = None
            counts = {n: dict(c) for n, c in rec.counts.items()}
            total_flops = _split_flops({str(k): v for k, v in counter.get_flop_counts().get("Global", {}).items()})
        med = statistics.median(per_run)
        idx = sorted(range(len(per_run)), key=lambda i: per_run[i])[len(per_run) // 2]  # the median run's parts
        parts = {n: {"ms": per_parts[idx].get(n, 0.0), "conv": _split_flops(counts.get(n, {}))[0],
                     "mm": _split_flops(counts.get(n, {}))[1]} for n in _stage_modules(model)}
        rows = module_rows(parts, per_run[idx], total_flops)
        suffix = "" if prec == "fp32" else f"_{prec}"
        conv_tp, mm_tp = machine[f"conv_gflops{suffix}"], machine[f"matmul_gflops{suffix}"]
        modules, floor = {}, 0.0
        for name in MODULE_ROWS:
            r = rows[name]
            if name == "occupancy net" and model.occupancy is None:
                continue
            if model.camera is None and name in ("image backbone+neck", "depth net", "view transform",
                                                 "height compression", "fusion"):
                continue
            f_ms = r["conv"] / (conv_tp * 1e6) + r["mm"] / (mm_tp * 1e6)
            floor += f_ms
            gflop = (r["conv"] + r["mm"]) / 1e9
            modules[name] = {"ms": round(r["ms"], 2), "gflop": round(gflop, 3),
                             "achieved_gflops": round(gflop / (r["ms"] / 1e3), 1) if r["ms"] > 0 and gflop else 0.0,
                             "floor_ms": round(f_ms, 2)}
        gflops = sum(total_flops) / 1e9
        result[prec] = {
            "latency_ms": round(med, 2), "min_ms": round(min(per_run), 2), "max_ms": round(max(per_run), 2),
            "runs": runs, "warmup": warmup, "fps": round(1e3 / med, 3), "gflops": round(gflops, 2),
            "achieved_gflops": round(gflops / (med / 1e3), 1), "floor_ms": round(floor, 2),
            "floor_ratio": round(med / floor, 3) if floor > 0 else math.nan,
            "first_call_ms": round(first, 2), "modules": modules,
        }
    if device.type == "cuda":
        result["peak_mem_mb"] = round(torch.cuda.max_memory_allocated(device) / 2**20, 1)
        result["peak_mem_method"] = "torch.cuda.max_memory_allocated"
    else:
        result["peak_mem_mb"] = round((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024, 1)
        result["peak_mem_method"] = "getrusage max-RSS growth during inference (fresh subprocess)"
    rec.remove()
    if compile:
        result["compiled"] = bench_compiled(model, batch, device, list(compile), warmup, runs, result)
    return result
