"""``lxl-bench``: latency of the view transforms (fast vs literal), LSS pooling and the whole detector, with a
per-module breakdown, FLOPs, the compute floor and peak memory.

    lxl-bench [--preset paper|small|smoke] [--device cpu|cuda] [--json OUT] [--md OUT] [--quick]

Protocol (also written into the output):

* Batch size 1, one camera, synthetic inputs of the preset's real shapes (``paper`` = ``experiment=lxl_vod``:
  1952x1216 padded image, C_I = 384, levels 152x244 / 76x122 / 38x61, D = 60, 160x160x5 voxels). Threads: torch's
  intra-op threads (all cores unless ``--threads``). Every timing is the median (with min and max) over ``runs``
  timed repetitions after ``warmup`` untimed ones; CUDA timings synchronise before reading the clock.
* View transforms: each registered plugin is built from its Hydra config with ``impl: fast`` and ``impl: literal``;
  what is timed is the *lift*: the plugin's forward with the height-compression convs replaced by an identity, so
  it includes the projection / look-up table, sampling, depth and occupancy weighting, any plugin-specific work
  (``crn_occupancy``'s voxelisation + 3-D occupancy convs, ``depth_supervised``'s depth loss) and the fold into the
  layout the first compression conv reads — everything that differs between the two implementations. Inputs are
  contiguous (B, N, C, h, w) features, depth probabilities and a voxel occupancy. "fwd" runs in
  ``torch.inference_mode``; "fwd+bwd" adds the backward of a fixed random output gradient (in the output's memory
  format) to features, depth probabilities and occupancy. The calibration's look-up table is built in the warm-up (the
  calibration is fixed); its build time is reported separately.
* LSS pooling: ``lss_splat``'s ``pool_fast`` (cached BEVPool-v2 ranks + ``embedding_bag``) vs ``pool_literal``
  (materialise the lifted frustum, then ``index_add``), forward only.
* Whole model (LXL with ``lxl_occupancy``, and LXL-R): ``Detector.predict`` on one synthetic frame (1024 radar
  points) in eval mode under ``torch.inference_mode``, in fp32 and (optionally) bf16 autocast. The module breakdown
  comes from forward pre/post hooks on the stage modules (no timing code in any forward); "decode+NMS" is the
  end-to-end time minus the hooked modules. FLOPs: ``torch.utils.flop_counter.FlopCounterMode`` over one extra
  run, attributed to modules by the same hooks. Floor = sum over modules of conv FLOPs / measured conv throughput
  + matmul FLOPs / measured matmul throughput (the best of a few shapes and memory formats, measured in the same
  run and precision); ``floor_ratio = latency / floor``. Peak memory: each model runs in a fresh subprocess and
  reports ``resource.getrusage`` max-RSS growth from just before the first inference to the end (CPU; includes
  the allocator's retained pages), or ``torch.cuda.max_memory_allocated`` on CUDA.
* Isolation: every section (each plugin, the LSS pooling, each model) runs in a fresh spawned process (a clean
  heap, its own max-RSS, a data-segment cap of 80% of the memory available at start).
* Allocator: ``--allocator caching`` (default) runs the measuring processes with glibc told never to ``mmap`` and
  to keep freed memory (``MALLOC_MMAP_MAX_=0``, ``MALLOC_TRIM_THRESHOLD_`` = 1 GiB), i.e. a caching allocator as a
  CPU deployment would use (jemalloc, tcmalloc; PyTorch's CPU tuning guide recommends one); it costs memory (freed
  blocks are kept and fragment), so the literal LSS backward can hit the cap. ``--allocator system`` measures
  glibc's defaults: every tensor of 32 MB or more is a fresh ``mmap`` whose first touch page-faults (~0.25 ms per
  MB on a 2-vCPU VM), which weighs on memory-bound ops (the lifts, in both implementations, and the height
  compression's 0.4 GB input at the paper config). The matmul / conv throughput is measured in such a process too.
* Precision check (``--ap-steps``; skipped with ``--quick`` or when bf16 is unsupported): the ``small`` preset
  trained in fp32 (400 steps) on the train split of a dedicated synthetic set (450 frames, >= 200 valid GT objects
  of every class in the protocol's primary region, so that the official AP is not capped by the low-GT-count
  quantisation), then evaluated on it with the same weights in fp32 and under bf16 autocast; the AP of every
  region with >= 200 GT per class and the detections' agreement are judged against the explicit
  ``PrecisionTolerance`` (``DEFAULT_PRECISION_TOLERANCE``), which the output records.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import multiprocessing as mp
import os
import platform
import resource
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
from torch import nn

from lxl.io import write_text_atomic

BUILT_IN = ("sampling", "depth_sampling", "depth_supervised", "crn_occupancy", "lxl_occupancy", "lss_splat")
PRESETS = {"paper": ["experiment=lxl_vod"], "small": ["experiment=small"], "smoke": ["experiment=smoke"]}
CONV_OPS = ("convolution", "_convolution", "convolution_backward", "cudnn_convolution", "mkldnn_convolution")
MM_OPS = ("mm", "addmm", "bmm", "baddbmm", "_scaled_mm", "_scaled_dot_product")
RADAR_POINTS_PER_FRAME = 1024
# glibc malloc as a caching allocator: never mmap (so a freed >= 32 MB tensor is reused instead of unmapped and
# page-faulted in again, ~0.25 ms per MB on this machine) and keep up to 1 GiB of freed memory at the heap top.
CACHING_MALLOC_ENV = {"MALLOC_MMAP_MAX_": "0", "MALLOC_TRIM_THRESHOLD_": str(2**30)}


# --- timing ----------------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Timing:
    """Median and spread of repeated runs, milliseconds."""

    median_ms: float
    min_ms: float
    max_ms: float
    runs: int

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_fn(fn: Callable[[], object], runs: int, warmup: int, device: torch.device) -> Timing:
    """``warmup`` untimed calls, then ``runs`` timed ones."""
    for _ in range(warmup):
        fn()
    _sync(device)
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        _sync(device)
        ts.append((time.perf_counter() - t0) * 1e3)
    return Timing(statistics.median(ts), min(ts), max(ts), runs)


# --- machine ---------------------------------------------------------------------------------------------------------
def cpu_model() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def cpu_flags() -> set[str]:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    return set()


def bf16_supported(device: torch.device) -> bool:
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return bool({"amx_bf16", "avx512_bf16"} & cpu_flags())


def _autocast(device: torch.device, dtype: torch.dtype | None):
    return torch.autocast(device.type, dtype=dtype, enabled=dtype is not None)


def measure_throughput(device: torch.device, dtype: torch.dtype, quick: bool) -> dict:
    """Best measured GFLOP/s of dense matmuls and 3x3 convs (contiguous and channels_last) in ``dtype``."""
    runs, warm = (2, 1) if quick else (5, 2)
    mm_sizes = (2048,) if quick else (2048, 4096 if dtype != torch.float32 else 3072)
    mm = 0.0
    with torch.inference_mode():
        for n in mm_sizes:
            a = torch.randn(n, n, device=device, dtype=dtype)
            b = torch.randn(n, n, device=device, dtype=dtype)
            t = time_fn(lambda a=a, b=b: a @ b, runs, warm, device)
            mm = max(mm, 2 * n**3 / (t.median_ms * 1e6))
        conv = 0.0
        shapes = ((256, 80, 80),) if quick else ((256, 160, 160), (384, 80, 80))
        for c, h, w in shapes:
            layer = nn.Conv2d(c, c, 3, padding=1).to(device=device, dtype=dtype).eval()
            for fmt in (torch.contiguous_format, torch.channels_last):
                x = torch.randn(1, c, h, w, device=device, dtype=dtype).contiguous(memory_format=fmt)
                lay = layer.to(memory_format=fmt)
                t = time_fn(lambda x=x, lay=lay: lay(x), runs, warm, device)
                conv = max(conv, 2 * c * c * 9 * h * w / (t.median_ms * 1e6))
    return {"matmul_gflops": round(mm, 1), "conv_gflops": round(conv, 1)}


def machine_info(device: torch.device, precisions: list[str], quick: bool) -> dict:
    flags = cpu_flags()
    info = {
        "cpu_model": cpu_model(), "cpu_count": os.cpu_count(), "threads": torch.get_num_threads(),
        "torch_version": torch.__version__, "python": platform.python_version(),
        "device": str(device) if device.type == "cpu" else torch.cuda.get_device_name(device),
        "isa": sorted(f for f in flags if f in {"avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile", "fma"}),
        "load_avg_start": [round(v, 2) for v in os.getloadavg()],
    }
    for p in precisions:
        tp = measure_throughput(device, torch.float32 if p == "fp32" else torch.bfloat16, quick)
        suffix = "" if p == "fp32" else f"_{p}"
        info[f"matmul_gflops{suffix}"] = tp["matmul_gflops"]
        info[f"conv_gflops{suffix}"] = tp["conv_gflops"]
    return info


def _gen(device: torch.device) -> torch.Generator:
    return torch.Generator(device=device).manual_seed(1)


# --- view transforms -------------------------------------------------------------------------------------------------
def _channels(cfg) -> int:
    return int(cfg.image.channels) if cfg.image.get("channels") is not None else int(cfg.image.neck_channels)


def vt_inputs(cfg, device: torch.device, seed: int = 0):
    """Random inputs of the preset's real shapes: (features, depth probabilities, occupancy, batch, grid, strides).

    The depth is a softmax of random logits, computed here once (in the model the depth net does it)."""
    from lxl.build import build_grid
    from lxl.image import ImageEncoder
    from lxl.testing import make_batch

    grid = build_grid(cfg)
    strides = tuple(ImageEncoder(**{k: v for k, v in cfg.image.items() if k != "checkpoint"}).strides)
    batch = make_batch(cfg, batch_size=1, seed=seed, num_points=RADAR_POINTS_PER_FRAME).to(device)
    h, w = batch.images.shape[-2:]
    g = torch.Generator().manual_seed(seed)
    c = _channels(cfg)
    feats = [torch.randn(1, 1, c, -(-h // s), -(-w // s), generator=g).to(device) for s in strides]
    depth = [torch.softmax(torch.randn(1, 1, grid.depth_bins, -(-h // s), -(-w // s), generator=g), dim=2).to(device)
             for s in strides]
    occ = torch.rand(1, grid.nz, grid.ny, grid.nx, generator=g).to(device)
    return feats, depth, occ, batch, grid, strides


def build_plugin(overrides: list[str], name: str, impl: str, grid, strides, device: torch.device) -> nn.Module:
    """The plugin from ``conf/view_transform/<name>.yaml`` with ``impl`` and the compression convs removed."""
    from omegaconf import OmegaConf

    from lxl.api import compose
    from lxl.view_transform import VIEW_TRANSFORMS

    cfg = compose(overrides + [f"view_transform={name}"])
    node = cfg.view_transform
    kwargs = OmegaConf.to_container(node, resolve=True)
    kwargs.pop("name")
    kwargs["impl"] = impl
    c = _channels(cfg)
    vt = VIEW_TRANSFORMS.get(name)(grid=grid, in_channels=c, out_channels=c, strides=strides, **kwargs)
    vt.compress.convs = nn.Identity()  # time the lift: what reaches the first compression conv
    return vt.to(device)


def _vt_call(vt, feats, depth, occ, batch, grid, needs):
    from lxl.view_transform import DEPTH, RADAR_OCCUPANCY, RADAR_POINTS, ViewTransformInput

    inp = ViewTransformInput(
        image_feats=tuple(feats), image_shape=tuple(batch.images.shape[-2:]), img_T_radar=batch.img_T_radar,
        depth=tuple(depth) if DEPTH in needs else None, depth_logits=None,
        radar_occupancy=occ if RADAR_OCCUPANCY in needs else None,
        radar_points=batch.points if RADAR_POINTS in needs else None,
        radar_points_mask=batch.points_mask if RADAR_POINTS in needs else None, point_features=batch.point_features)
    return vt(inp)


def bench_view_transform(overrides: list[str], name: str, device: torch.device, runs: dict, log) -> dict:
    """fast vs literal lift of one plugin, forward and forward+backward.

    Each phase gets a freshly built plugin (an empty look-up-table cache), so tables built in inference mode are
    never reused for training.
    """
    from lxl.api import compose

    feats, depth, occ, batch, grid, strides = vt_inputs(compose(overrides), device)
    out: dict = {}
    for impl in ("fast", "literal"):
        vt = build_plugin(overrides, name, impl, grid, strides, device)
        needs = vt.needs
        vt.eval()
        with torch.inference_mode():
            _sync(device)
            t0 = time.perf_counter()
            ref = _vt_call(vt, feats, depth, occ, batch, grid, needs)  # first call: builds the look-up table
            _sync(device)
            first = (time.perf_counter() - t0) * 1e3
            # a fixed random output gradient in the output's memory format (as a conv's backward would return it)
            grad = torch.empty_like(ref.bev, dtype=torch.float32).normal_(generator=_gen(device))
            del ref
            fwd = time_fn(lambda vt=vt, needs=needs: _vt_call(vt, feats, depth, occ, batch, grid, needs),
                          runs[impl], runs["warmup_vt"], device)
        vt = build_plugin(overrides, name, impl, grid, strides, device)
        leaves = [f.clone().requires_grad_(True) for f in feats] + [d.clone().requires_grad_(True) for d in depth]
        occ_leaf = occ.clone().requires_grad_(True)
        nl = len(feats)

        def step(vt=vt, needs=needs, leaves=leaves, occ_leaf=occ_leaf, grad=grad, nl=nl):
            for t in leaves + [occ_leaf]:
                t.grad = None
            res = _vt_call(vt, leaves[:nl], leaves[nl:], occ_leaf, batch, grid, needs)
            tensors = [res.bev] + list(res.aux_losses.values())
            grads = [grad if grad.dtype == res.bev.dtype else grad.to(res.bev.dtype)]
            grads += [torch.ones_like(v) for v in res.aux_losses.values()]
            torch.autograd.backward(tensors, grads)

        vt.train()
        try:
            fb = time_fn(step, runs[impl], runs["warmup_vt"], device)
        except (MemoryError, RuntimeError) as exc:  # the data-segment cap of the subprocess
            if "alloc" not in str(exc).lower() and not isinstance(exc, MemoryError):
                raise
            fb = Timing(math.nan, math.nan, math.nan, 0)
            out.setdefault("notes", []).append(f"{impl} fwd+bwd: out of memory under the cap ({exc})"[:300])
        out[impl] = {"fwd": fwd.as_dict(), "fwd_bwd": fb.as_dict(), "first_call_ms": round(first, 2)}
        log(f"  {name:17s} {impl:7s} fwd {fwd.median_ms:9.1f} ms   fwd+bwd {fb.median_ms:9.1f} ms")
        del vt
    f, lit = out["fast"], out["literal"]  # (out may also hold "notes")
    return {
        "fast_ms": f["fwd"]["median_ms"], "literal_ms": lit["fwd"]["median_ms"],
        "speedup": lit["fwd"]["median_ms"] / f["fwd"]["median_ms"],
        "fast_fwd_bwd_ms": f["fwd_bwd"]["median_ms"], "literal_fwd_bwd_ms": lit["fwd_bwd"]["median_ms"],
        "speedup_fwd_bwd": lit["fwd_bwd"]["median_ms"] / f["fwd_bwd"]["median_ms"],
        "lut_build_ms": round(f["first_call_ms"] - f["fwd"]["median_ms"], 2), "detail": out,
    }


def bench_lss_pooling(overrides: list[str], device: torch.device, runs: dict) -> dict:
    """``pool_fast`` vs ``pool_literal`` of ``lss_splat`` (forward, inference mode)."""
    from lxl.api import compose
    from lxl.view_transform import lss_splat as lss

    feats, depth, _, batch, grid, strides = vt_inputs(compose(overrides), device)
    cache = lss.GeometryCache()
    shapes = [tuple(f.shape[-2:]) for f in feats]
    with torch.inference_mode():
        t0 = time.perf_counter()
        geom = cache.get(grid, batch.img_T_radar, tuple(batch.images.shape[-2:]), shapes, strides)
        build = (time.perf_counter() - t0) * 1e3
        fast = time_fn(lambda: lss.pool_fast(feats, depth, cache.get(grid, batch.img_T_radar,
                                                                      tuple(batch.images.shape[-2:]), shapes,
                                                                      strides)),
                       runs["fast"], runs["warmup_vt"], device)
        lit = time_fn(lambda: lss.pool_literal(grid, feats, depth, batch.img_T_radar, strides), runs["literal"],
                      runs["warmup_vt"], device)
    return {"fast_ms": fast.median_ms, "literal_ms": lit.median_ms, "speedup": lit.median_ms / fast.median_ms,
            "geometry_build_ms": round(build, 2), "frustum_points_in_grid": int(geom.feat_index.numel()),
            "detail": {"fast": fast.as_dict(), "literal": lit.as_dict()}}


# --- whole model -----------------------------------------------------------------------------------------------------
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
            _sync(self.device)
            self._open[name] = (time.perf_counter(), self._snapshot())
        return hook

    def _post(self, name):
        def hook(mod, args, out):
            _sync(self.device)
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


def bench_model(args: dict) -> dict:
    """Latency, breakdown, FLOPs, floor and peak memory of one model (run in a fresh subprocess)."""
    from torch.utils.flop_counter import FlopCounterMode

    from lxl.api import build_model, compose
    from lxl.testing import make_batch

    torch.set_num_threads(args["threads"])
    torch.manual_seed(0)
    device = torch.device(args["device"])
    cfg = compose(args["overrides"])
    model = build_model(cfg).eval().to(device)
    batch = make_batch(cfg, batch_size=1, seed=0, num_points=RADAR_POINTS_PER_FRAME).to(device)
    result: dict = {"params_m": round(sum(p.numel() for p in model.parameters()) / 1e6, 2)}
    if args["channels_last"]:
        to_channels_last(model)
    rec = StageRecorder(_stage_modules(model), device)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    for prec in args["precisions"]:
        dtype = None if prec == "fp32" else torch.bfloat16
        with torch.inference_mode(), _autocast(device, dtype):
            _sync(device)
            t0 = time.perf_counter()
            model.predict(batch)  # warm-up 0: builds the calibration look-up table
            _sync(device)
            first = (time.perf_counter() - t0) * 1e3
            for _ in range(args["warmup"] - 1):
                model.predict(batch)
            per_run, per_parts = [], []
            for _ in range(args["runs"]):
                rec.reset()
                _sync(device)
                t0 = time.perf_counter()
                model.predict(batch)
                _sync(device)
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
        conv_tp, mm_tp = args["machine"][f"conv_gflops{suffix}"], args["machine"][f"matmul_gflops{suffix}"]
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
            "runs": args["runs"], "warmup": args["warmup"], "fps": round(1e3 / med, 3), "gflops": round(gflops, 2),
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
    return result


def mem_available_bytes() -> int:
    """``MemAvailable`` of ``/proc/meminfo`` (0 if unknown)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    return 0


def _worker(job: str, args: dict, queue) -> None:
    """Subprocess entry: cap the data segment (a runaway literal path fails with MemoryError instead of pushing
    the shared machine into the OOM killer), run one section, send its result back."""
    try:
        args["load_start"] = round(os.getloadavg()[0], 2)
        if args.get("mem_limit"):
            resource.setrlimit(resource.RLIMIT_DATA, (args["mem_limit"], args["mem_limit"]))
        torch.set_num_threads(args["threads"])
        if job == "model":
            out = bench_model(args)
        elif job == "machine":
            out = machine_info(torch.device(args["device"]), args["precisions"], args["quick"])
        elif job == "vt":
            out = bench_view_transform(args["overrides"], args["name"], torch.device(args["device"]), args["runs"],
                                       lambda msg: print(msg, file=sys.stderr, flush=True))
        else:
            out = bench_lss_pooling(args["overrides"], torch.device(args["device"]), args["runs"])
        out["max_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
        out["load_avg_1min"] = [args["load_start"], round(os.getloadavg()[0], 2)]  # at the start and end
        queue.put(("ok", out))
    except BaseException as exc:  # report, do not hang the parent
        queue.put(("error", f"{type(exc).__name__}: {exc}"))


def run_subprocess(job: str, args: dict, malloc_env: dict[str, str]) -> dict:
    """Run a section in a fresh spawned process (clean heap and max-RSS) with ``malloc_env`` in its environment."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    saved = {k: os.environ.get(k) for k in malloc_env}
    os.environ.update(malloc_env)  # glibc reads MALLOC_* when the child starts
    try:
        proc = ctx.Process(target=_worker, args=(job, args, queue))
        proc.start()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    status, payload = queue.get()
    proc.join()
    if status != "ok":
        raise RuntimeError(f"lxl-bench: {job} benchmark {args.get('name', args['overrides'])} failed: {payload}")
    return payload


# --- precision check ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class PrecisionTolerance:
    """Acceptance thresholds of the low-precision check (explicit parameters: the caller passes them, and the
    result records them).

    Attributes:
        max_ap_diff: largest allowed |AP fp32 - AP low| (points) of any class / metric of a compared region.
        min_gt_per_class: a region is compared only when every class has at least this many valid GT objects there
            (the primary region must): below ~40 the official R11 AP takes a handful of quantised values (at most
            (matched thresholds) / 11), so two precisions agree whatever they detect.
        min_fp32_primary: the fp32 headline mAP (``lxl.eval.metric_names.primary_score``) must reach this: an
            untrained model detects nothing in either precision, which is no comparison.
        min_matched_share: share of the fp32 detections (score >= ``score_min``) with a low-precision detection
            within ``match_radius_m`` (BEV centre).
        max_mean_score_diff: mean |score difference| of the matched detections.
        max_mean_centre_shift_m: mean BEV centre shift of the matched detections (metres).
    """

    max_ap_diff: float = 0.5
    min_gt_per_class: int = 200
    min_fp32_primary: float = 10.0
    min_matched_share: float = 0.95
    max_mean_score_diff: float = 0.02
    max_mean_centre_shift_m: float = 0.05
    score_min: float = 0.3
    match_radius_m: float = 0.5


# What lxl-bench checks by default (pass another PrecisionTolerance to autocast_ap_check to change it).
DEFAULT_PRECISION_TOLERANCE = PrecisionTolerance()
# The precision check's data: a synthetic VoD-layout set whose train split (75% of the frames) holds >= 200 valid
# GT objects of every class in the entire annotated area (seed 1, 600 frames: 417 cars, 200 pedestrians and 219
# cyclists in 450 frames), rendered directly at the small preset's network input size (484x304, image_scale 1).
PRECISION_CHECK_DATA = {"frames": 600, "seed": 1, "image_size": (484, 304)}


def precision_check_config(data_dir: Path, preset: str = "small", frames: int = PRECISION_CHECK_DATA["frames"],
                           seed: int = PRECISION_CHECK_DATA["seed"],
                           image_size: tuple[int, int] = PRECISION_CHECK_DATA["image_size"]):
    """The config of the check: ``preset``, trained and evaluated on the train split of a dedicated synthetic set
    (no flip augmentation); images rendered at the preset's input size."""
    from lxl.api import compose

    base = compose([f"experiment={preset}"])
    scale = float(base.dataset.get("image_scale", 1.0))
    w, h = (int(round(v * scale)) for v in base.dataset.synth.image_size)
    if image_size is None:
        image_size, scale = (w, h), 1.0
    else:
        scale = w / image_size[0]
    return compose([f"experiment={preset}", f"paths.data_dir={data_dir}", f"dataset.synth.frames={frames}",
                    f"dataset.synth.seed={seed}", f"dataset.synth.image_size=[{image_size[0]},{image_size[1]}]",
                    f"dataset.image_scale={scale}", "dataset.val_split=train", "model.bev_flip_prob=0",
                    "model.point_flip_prob=0"])


def train_for_precision_check(cfg, steps: int, device: str = "cpu", lr: float = 2e-3, log=None):
    """``steps`` fp32 AdamW steps (batch 2) on the config's train split; returns (model, eval set, seconds)."""
    from lxl.api import build_model
    from lxl.data.pipeline import build_dataset, build_loader, ensure_dataset, feature_stats

    torch.manual_seed(0)
    ensure_dataset(cfg, progress=False)
    stats = feature_stats(cfg)
    train = build_dataset(cfg, "train", True, stats)
    loader = build_loader(cfg, train, batch_size=2, shuffle=True, generator=torch.Generator().manual_seed(0))
    model = build_model(cfg).train().to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.01)
    t0, step = time.perf_counter(), 0
    while step < steps:
        for batch in loader:
            loss = model.loss(batch.to(device))["loss"]
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            step += 1
            if log and step % 100 == 0:
                log(f"  AP check: step {step}/{steps}, loss {loss.item():.3f}")
            if step >= steps:
                break
    return model, build_dataset(cfg, "train", False, stats), time.perf_counter() - t0


def precision_name(dtype: torch.dtype | None) -> str:
    return {None: "fp32", torch.float32: "fp32", torch.bfloat16: "bf16", torch.float16: "fp16"}.get(
        dtype, str(dtype).replace("torch.", ""))


def compare_precisions(model, cfg, evalset, tolerance: PrecisionTolerance, dtype: torch.dtype = torch.bfloat16,
                       device: str = "cpu", perturb_low: Callable[[torch.Tensor], torch.Tensor] | None = None,
                       log=None) -> dict:
    """Evaluate the SAME weights in fp32 and under ``dtype`` autocast (``engine.predict_split``) with the official
    evaluation of the dataset's protocol, and judge the difference against ``tolerance``.

    Args:
        perturb_low: applied to the BEV features entering the detection head in the low-precision pass only
            (a forward pre-hook); for tests that the check fails when the low-precision path is off.

    Returns:
        ``{"fp32": {region: {metric: AP}}, "<low>": {...}, "num_valid_gt": {region: {cls: n}},
        "compared_regions": [...], "max_ap_diff": points, "detections": {...}, "checks": {name: {value, need, met}},
        "passed": bool, "tolerance": {...}, "protocol", "primary_region", "compared": "<low>"}``
    """
    import numpy as np

    from lxl.data.pipeline import build_loader
    from lxl.eval.metric_names import META, META_NUM_VALID_GT, PROTOCOL_REGIONS, primary_region, primary_score
    from lxl.harness.predict import evaluate_predictions, predict_split

    protocol = str(cfg.dataset.kind)
    regions, primary = PROTOCOL_REGIONS[protocol], primary_region(protocol)
    low = precision_name(dtype)
    out: dict = {"protocol": protocol, "primary_region": primary, "compared": low,
                 "tolerance": dataclasses.asdict(tolerance), "perturbed": perturb_low is not None}
    preds_of, scores = {}, {}
    for dt, key in ((None, "fp32"), (dtype, low)):
        hook = None
        if dt is not None and perturb_low is not None:
            hook = model.head.register_forward_pre_hook(lambda mod, args: (perturb_low(args[0]), *args[1:]))
        try:
            t0 = time.perf_counter()
            preds = predict_split(model, build_loader(cfg, evalset, 2, False), evalset.reader, device=device,
                                  progress=False, autocast_dtype=dt)
            out[f"predict_s_{key}"] = round(time.perf_counter() - t0, 1)
        finally:
            if hook is not None:
                hook.remove()
        preds_of[key] = {fid: (p.boxes.copy(), p.scores.copy()) for fid, p in preds.items()}
        metrics = evaluate_predictions(preds, evalset.reader, protocol=protocol)
        out["num_valid_gt"] = metrics[META][META_NUM_VALID_GT]
        scores[key] = primary_score(metrics, protocol)
        out[key] = {r: {k: round(float(v), 3) for k, v in metrics[r].items() if k.startswith("mAP") or
                        k.endswith("_3d") or k.endswith("_bev")} for r in regions}
        if log:
            log(f"  AP check {key}: {primary} mAP_3d {scores[key]:.2f}")
    gt = out["num_valid_gt"]
    out["frames"] = len(list(evalset.reader.frame_ids))
    out["compared_regions"] = [r for r in regions if min(gt[r].values()) >= tolerance.min_gt_per_class]
    diffs = [abs(out["fp32"][r][k] - out[low][r][k]) for r in out["compared_regions"] for k in out["fp32"][r]]
    out["max_ap_diff"] = max(diffs) if diffs else math.nan
    d = detection_agreement(preds_of["fp32"], preds_of[low], tolerance.score_min, tolerance.match_radius_m)
    out["detections"] = d
    t = tolerance
    checks = {
        f"min valid GT per class in {primary}": (min(gt[primary].values()), f">= {t.min_gt_per_class}",
                                                 min(gt[primary].values()) >= t.min_gt_per_class),
        f"fp32 {primary} mAP_3d": (scores["fp32"], f">= {t.min_fp32_primary}", scores["fp32"] >= t.min_fp32_primary),
        f"max |AP diff| {low} vs fp32 (points, {', '.join(out['compared_regions']) or 'no region'})": (
            out["max_ap_diff"], f"<= {t.max_ap_diff}", bool(diffs) and out["max_ap_diff"] <= t.max_ap_diff),
        f"fp32 detections matched by {low}": (d["matched_share"], f">= {t.min_matched_share}",
                                              d["matched_share"] >= t.min_matched_share),
        "mean |score diff| of matched detections": (d["mean_abs_score_diff"], f"<= {t.max_mean_score_diff}",
                                                    d["mean_abs_score_diff"] <= t.max_mean_score_diff),
        "mean centre shift of matched detections (m)": (d["mean_centre_shift_m"], f"<= {t.max_mean_centre_shift_m}",
                                                        d["mean_centre_shift_m"] <= t.max_mean_centre_shift_m),
    }
    out["checks"] = {k: {"value": float(np.float64(v)), "need": need, "met": bool(met)}
                     for k, (v, need, met) in checks.items()}
    out["passed"] = all(c["met"] for c in out["checks"].values())
    return out


def autocast_ap_check(data_dir: Path, tolerance: PrecisionTolerance, steps: int = 400, preset: str = "small",
                      dtype: torch.dtype = torch.bfloat16, device: str = "cpu",
                      perturb_low: Callable[[torch.Tensor], torch.Tensor] | None = None, log=None,
                      **data) -> dict:
    """Train ``preset`` for ``steps`` fp32 steps on the precision check's synthetic set (``PRECISION_CHECK_DATA``,
    or ``data``: frames / seed / image_size), then :func:`compare_precisions` on it.

    The evaluation set is the training split itself (the model is briefly fit to it, so its AP is clearly
    non-zero) and holds >= ``tolerance.min_gt_per_class`` valid GT objects per class in the primary region, so that
    the AP resolves small differences. About 8 min on one thread of a shared 2-core VM (data 1 min, training 5.5,
    the two evaluations 2); with it, bf16 stayed within 0.26 AP points of fp32 and 5% noise on the bf16 path's BEV
    features moved the AP by 1.4 points.
    """
    cfg = precision_check_config(data_dir, preset, **data)
    model, evalset, train_s = train_for_precision_check(cfg, steps, device, log=log)
    out = compare_precisions(model, cfg, evalset, tolerance, dtype, device, perturb_low, log)
    out.update({"preset": preset, "steps": steps, "train_s": round(train_s, 1)})
    return out


def precision_markdown(ap: dict) -> list[str]:
    """The precision check as markdown: what was compared, the AP table, the detections and each check."""
    low, gt = ap["compared"], ap["num_valid_gt"]
    lines = [f"Precision check (`{ap['preset']}` preset trained {ap['steps']} fp32 steps on the {ap['frames']} "
             f"frames of a synthetic set, evaluated on them with the official "
             f"{ {'vod': 'View-of-Delft', 'tj4d': 'TJ4DRadSet'}.get(ap['protocol'], ap['protocol'])} AP, same weights, "
             f"fp32 vs {low} autocast" + (", LOW-PRECISION PATH PERTURBED" if ap.get("perturbed") else "") + "); "
             "valid GT per class: " + "; ".join(f"{r} " + ", ".join(f"{c} {n}" for c, n in gt[r].items())
                                                for r in gt) + f". Compared regions (every class >= "
             f"{ap['tolerance']['min_gt_per_class']} GT): {', '.join(ap['compared_regions']) or 'none'}.", "",
             f"| region | metric | fp32 | {low} | diff |", "|---|---|---:|---:|---:|"]
    for r in ap["fp32"]:
        for k in ap["fp32"][r]:
            a, b = ap["fp32"][r][k], ap[low][r][k]
            lines.append(f"| {r} | {k} | {a:.2f} | {b:.2f} | {b - a:+.2f} |")
    d = ap["detections"]
    lines += ["", f"Detections with score >= {d['score_min']}: fp32 {d['count_fp32']}, {low} {d['count_low']}; "
              f"{100 * d['matched_share']:.1f}% of the fp32 ones have a {low} detection within "
              f"{ap['tolerance']['match_radius_m']} m, mean |score difference| {d['mean_abs_score_diff']:.4f}, "
              f"mean centre shift {d['mean_centre_shift_m']:.3f} m.", "",
              "| precision check | measured | need | met |", "|---|---:|---:|:---:|"]
    for name, c in ap["checks"].items():
        lines.append(f"| {name} | {c['value']:.4g} | {c['need']} | {'yes' if c['met'] else 'no'} |")
    lines += ["", f"Precision check: **{'passed' if ap['passed'] else 'FAILED'}**.", ""]
    return lines


def detection_agreement(a: dict, b: dict, score_min: float = 0.3, radius: float = 0.5) -> dict:
    """How close two runs' detections are: counts above ``score_min``, and for each of ``a``'s detections the
    nearest of ``b``'s (BEV centre within ``radius`` m): the matched share, mean |score diff| and centre shift."""
    import numpy as np

    n_a = n_b = matched = 0
    dscore, dpos = [], []
    for fid, (boxes_a, scores_a) in a.items():
        boxes_b, scores_b = b.get(fid, (np.zeros((0, 7)), np.zeros(0)))
        ka, kb = scores_a >= score_min, scores_b >= score_min
        n_a, n_b = n_a + int(ka.sum()), n_b + int(kb.sum())
        if not ka.any() or not kb.any():
            continue
        d = np.linalg.norm(boxes_a[ka, None, :2] - boxes_b[None, kb, :2], axis=-1)  # (n_a, n_b) BEV distances
        j = d.argmin(1)
        ok = d[np.arange(len(j)), j] < radius
        matched += int(ok.sum())
        dscore += list(np.abs(scores_a[ka][ok] - scores_b[kb][j[ok]]))
        dpos += list(d[np.arange(len(j)), j][ok])
    return {"score_min": score_min, "count_fp32": n_a, "count_low": n_b, "matched_share": matched / max(n_a, 1),
            "mean_abs_score_diff": float(np.mean(dscore)) if dscore else 0.0,
            "mean_centre_shift_m": float(np.mean(dpos)) if dpos else 0.0}


# --- report ----------------------------------------------------------------------------------------------------------
def protocol(args, runs: dict, precisions: list[str]) -> dict:
    return {
        "preset": args.preset, "overrides": PRESETS[args.preset], "batch_size": 1, "cameras": 1,
        "threads": torch.get_num_threads(), "device": args.device, "quick": args.quick,
        "warmup_model": runs["warmup"], "warmup_lift": runs["warmup_vt"] + 1, "runs_fast": runs["fast"],
        "runs_literal": runs["literal"],
        "runs_model": runs["model"], "statistic": "median (min, max)", "precisions": precisions,
        "channels_last": args.channels_last, "radar_points_per_frame": RADAR_POINTS_PER_FRAME,
        "allocator": args.allocator,
        "malloc_env": CACHING_MALLOC_ENV if args.allocator == "caching" else {},
        "isolation": "every section (each plugin, LSS pooling, each model) runs in a fresh spawned process",
        "view_transform_scope": "lift only: plugin forward with the height-compression convs replaced by an identity",
        "model_scope": "Detector.predict end to end (incl. voxelisation, decode + NMS), eval, inference_mode",
        "floor": "sum over modules of conv FLOPs / conv GFLOP/s + matmul FLOPs / matmul GFLOP/s (same run, precision)",
        "peak_memory": "getrusage max-RSS growth in a fresh subprocess (CPU), torch.cuda.max_memory_allocated (CUDA)",
    }


def markdown(res: dict) -> str:
    """The result as markdown tables."""
    m, p = res["machine"], res["protocol"]
    lines = [f"Machine: {m['cpu_model']}, {m['threads']} threads, torch {m['torch_version']}, device {m['device']}; "
             f"measured matmul {m['matmul_gflops']} GFLOP/s, conv {m['conv_gflops']} GFLOP/s (fp32)"
             + (f", matmul {m['matmul_gflops_bf16']} / conv {m['conv_gflops_bf16']} GFLOP/s (bf16)"
                if "matmul_gflops_bf16" in m else "") + f"; load average {m['load_avg_start']} at start, "
             f"{m.get('load_avg_end')} at end.", "",
             f"Protocol: preset `{p['preset']}` ({' '.join(p['overrides'])}), batch {p['batch_size']}, "
             f"{p['threads']} threads, warm-up lift {p['warmup_lift']} / model {p['warmup_model']}, runs fast "
             f"{p['runs_fast']} / literal "
             f"{p['runs_literal']} / model {p['runs_model']}, {p['statistic']}, channels_last={p['channels_last']}, "
             f"allocator {p['allocator']}"
             + (f" ({', '.join(f'{k}={v}' for k, v in p['malloc_env'].items())})" if p["malloc_env"] else "")
             + f", {p['isolation']}. "
             f"View transform = {p['view_transform_scope']}. Model = {p['model_scope']}. Floor = {p['floor']}. "
             f"Peak memory = {p['peak_memory']}.", ""]
    def load(r):
        la = r.get("load_avg_1min")
        return f"{la[0]:.2f}-{la[1]:.2f}" if la else "-"

    lines += ["| view transform (lift) | fast fwd ms | literal fwd ms | speed-up | fast fwd+bwd ms | "
              "literal fwd+bwd ms | speed-up | LUT build ms | load |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, r in res["view_transform"].items():
        lines.append(f"| {name} | {r['fast_ms']:.1f} | {r['literal_ms']:.1f} | {r['speedup']:.1f}x | "
                     f"{r['fast_fwd_bwd_ms']:.1f} | {r['literal_fwd_bwd_ms']:.1f} | {r['speedup_fwd_bwd']:.1f}x | "
                     f"{r['lut_build_ms']:.0f} | {load(r)} |")
    if "ratios" in res:
        r = {k.replace("crn_occupancy_over_lxl_occupancy_", ""): v for k, v in res["ratios"].items()}
        lines += ["", f"crn_occupancy / lxl_occupancy lift time: fast {r['fast_ms']:.2f}x, literal "
                  f"{r['literal_ms']:.2f}x, fast fwd+bwd {r['fast_fwd_bwd_ms']:.2f}x."]
    lp = res["lss_pooling"]
    lines += ["", f"LSS pooling (lss_splat, forward): ranks + embedding_bag {lp['fast_ms']:.1f} ms vs "
              f"materialise-then-scatter {lp['literal_ms']:.1f} ms: **{lp['speedup']:.1f}x** (load {load(lp)}).", ""]
    for key, title in (("lxl", "LXL (lxl_occupancy)"), ("lxl_r", "LXL-R (radar only)")):
        mod = res["model"].get(key)
        if not mod:
            continue
        for prec in p["precisions"]:
            r = mod.get(prec)
            if r is None:
                continue
            lines += [f"**{title}, {prec}**: {r['latency_ms']:.0f} ms ({r['min_ms']:.0f}-{r['max_ms']:.0f}), "
                      f"{r['fps']:.2f} FPS, {r['gflops']:.1f} GFLOP, {r['achieved_gflops']:.0f} GFLOP/s achieved, "
                      f"floor {r['floor_ms']:.0f} ms, latency / floor = **{r['floor_ratio']:.2f}**, "
                      f"peak memory {mod['peak_mem_mb']:.0f} MB (all precisions), load {load(mod)}", "",
                      "| module | ms | share | GFLOP | GFLOP/s | floor ms |", "|---|---:|---:|---:|---:|---:|"]
            for name, row in r["modules"].items():
                share = 100 * row["ms"] / r["latency_ms"] if r["latency_ms"] else 0
                lines.append(f"| {name} | {row['ms']:.1f} | {share:.1f}% | {row['gflop']:.2f} | "
                             f"{row['achieved_gflops']:.0f} | {row['floor_ms']:.1f} |")
            lines.append("")
    ap = res.get("precision_check")
    if ap:
        lines += precision_markdown(ap)
    t = res["targets"]
    lines += ["| target | measured | met |", "|---|---:|:---:|"]
    for name, r in t.items():
        lines.append(f"| {name} | {r['value']:.2f} (need {r['need']}) | {'yes' if r['met'] else 'no'} |")
    return "\n".join(lines) + "\n"


# The benchmark's targets (pass others to targets()).
BENCH_TARGETS = {"lift_speedup_min": 10.0, "lss_pooling_speedup_min": 20.0, "floor_ratio_max": 1.5}


def targets(res: dict, need: dict = BENCH_TARGETS) -> dict:
    """Each target's measured value, threshold (``need``, e.g. :data:`BENCH_TARGETS`) and whether it is met; the
    precision check's own thresholds are in its result (``PrecisionTolerance``)."""
    vt, out = res["view_transform"], {}
    if "lxl_occupancy" in vt:
        v = vt["lxl_occupancy"]["speedup"]
        out["lxl_occupancy lift speed-up vs literal"] = {"value": v, "need": f">= {need['lift_speedup_min']}",
                                                          "met": v >= need["lift_speedup_min"]}
    v = res["lss_pooling"]["speedup"]
    out["lss pooling speed-up vs materialise-then-scatter"] = {
        "value": v, "need": f">= {need['lss_pooling_speedup_min']}", "met": v >= need["lss_pooling_speedup_min"]}
    if "lxl" in res["model"] and "fp32" in res["model"]["lxl"]:
        r = res["model"]["lxl"]["fp32"]["floor_ratio"]
        out["LXL fp32 latency / floor"] = {"value": r, "need": f"<= {need['floor_ratio_max']}",
                                           "met": r <= need["floor_ratio_max"]}
    ap = res.get("precision_check")
    if ap:
        out[f"max |AP diff| {ap['compared']} vs fp32 (points), all precision checks met"] = {
            "value": ap["max_ap_diff"], "need": f"<= {ap['tolerance']['max_ap_diff']}", "met": ap["passed"]}
    if "crn_occupancy" in vt and "lxl_occupancy" in vt:
        r = vt["crn_occupancy"]["fast_ms"] / vt["lxl_occupancy"]["fast_ms"]
        out["crn_occupancy / lxl_occupancy lift time (report)"] = {"value": r, "need": "report", "met": True}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lxl-bench", description=__doc__.split("\n")[0])
    ap.add_argument("--preset", choices=sorted(PRESETS), default="paper")
    ap.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    ap.add_argument("--md", type=Path, default=None, help="write the markdown tables here")
    ap.add_argument("--quick", action="store_true", help="fewer repeats (smoke check)")
    ap.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    ap.add_argument("--precision", default="auto", help="comma list of fp32,bf16; auto = fp32 + bf16 if supported")
    ap.add_argument("--plugins", default=",".join(BUILT_IN), help="comma list of view transforms to time")
    ap.add_argument("--channels-last", action=argparse.BooleanOptionalAction, default=True,
                    help="run the whole model in channels_last memory format")
    ap.add_argument("--skip", default="", help="comma list of sections to skip: vt,lss,model,ap")
    ap.add_argument("--ap-steps", type=int, default=400, help="training steps of the bf16-vs-fp32 AP check")
    ap.add_argument("--allocator", choices=("system", "caching"), default="caching",
                    help="caching (default): the measuring subprocesses run with glibc settings that keep freed "
                         "memory (no page faults on every large tensor, as jemalloc / tcmalloc would do); "
                         "system: glibc's defaults as they are")
    args = ap.parse_args(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        ap.error("--device cuda: no CUDA device")
    if args.threads:
        torch.set_num_threads(args.threads)
    precisions = ["fp32", "bf16"] if args.precision == "auto" else args.precision.split(",")
    if "bf16" in precisions and not bf16_supported(device):
        precisions.remove("bf16")
    # warm-up: model runs 1 (look-up table build) + (warmup - 1); the lift phases run 1 call before timing
    # (the first, look-up-table-building call of the fast forward is timed apart as first_call_ms) + warmup_vt
    runs = ({"warmup": 1, "warmup_vt": 1, "fast": 2, "literal": 1, "model": 2} if args.quick
            else {"warmup": 2, "warmup_vt": 1, "fast": 7, "literal": 3, "model": 5})
    skip = set(filter(None, args.skip.split(",")))

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    log(f"lxl-bench: preset {args.preset}, {torch.get_num_threads()} threads, load {os.getloadavg()}")
    overrides = PRESETS[args.preset]
    malloc_env = CACHING_MALLOC_ENV if args.allocator == "caching" else {}
    common = {"device": args.device, "threads": torch.get_num_threads(), "runs": runs, "overrides": overrides,
              "mem_limit": int(0.8 * mem_available_bytes()) or None}
    # the throughput the floor divides by is measured like every section: a fresh process, the same allocator
    res: dict = {"machine": run_subprocess("machine", {**common, "precisions": precisions, "quick": args.quick},
                                           malloc_env)}
    for k in ("max_rss_mb", "load_avg_1min"):
        res["machine"].pop(k, None)
    res["protocol"] = protocol(args, runs, precisions)
    log(f"machine: {res['machine']}")
    res["view_transform"] = {}
    if "vt" not in skip:
        for name in filter(None, args.plugins.split(",")):
            res["view_transform"][name] = run_subprocess("vt", {**common, "name": name}, malloc_env)
    res["lss_pooling"] = {"fast_ms": math.nan, "literal_ms": math.nan, "speedup": math.nan}
    if "lss" not in skip:
        res["lss_pooling"] = run_subprocess("lss", common, malloc_env)
        log(f"  lss pooling: {res['lss_pooling']['speedup']:.1f}x")
    res["model"] = {}
    if "model" not in skip:
        for key, extra in (("lxl", ["view_transform=lxl_occupancy"]), ("lxl_r", ["model=lxl_r"])):
            margs = {**common, "overrides": overrides + extra, "precisions": precisions, "warmup": runs["warmup"],
                     "runs": runs["model"], "machine": res["machine"], "channels_last": args.channels_last}
            res["model"][key] = run_subprocess("model", margs, malloc_env)
            log(f"  model {key}: " + ", ".join(f"{p} {res['model'][key][p]['latency_ms']:.0f} ms "
                                                f"(floor ratio {res['model'][key][p]['floor_ratio']:.2f})"
                                                for p in precisions))
    if "ap" not in skip and not args.quick and len(precisions) > 1:
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            res["precision_check"] = autocast_ap_check(Path(tmp), DEFAULT_PRECISION_TOLERANCE, steps=args.ap_steps,
                                                       device=args.device, log=log)
    vt = res["view_transform"]
    if "crn_occupancy" in vt and "lxl_occupancy" in vt:
        res["ratios"] = {f"crn_occupancy_over_lxl_occupancy_{k}": vt["crn_occupancy"][k] / vt["lxl_occupancy"][k]
                         for k in ("fast_ms", "literal_ms", "fast_fwd_bwd_ms")}
    res["machine"]["load_avg_end"] = [round(v, 2) for v in os.getloadavg()]
    res["targets"] = targets(res, BENCH_TARGETS)
    text = markdown(res)
    print(text)
    if args.json is not None:
        write_text_atomic(args.json, json.dumps(res, indent=2, default=float))
    if args.md is not None:
        write_text_atomic(args.md, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
