"""The machine a benchmark ran on: CPU model and ISA flags, bf16 support, the measured matmul / conv throughput
(the compute floor divides by it) and the memory available."""

from __future__ import annotations

import contextlib
import os
import platform
from pathlib import Path

import torch
from torch import nn

from lxl.bench.common import time_fn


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


def mem_available_bytes() -> int:
    """``MemAvailable`` of ``/proc/meminfo`` (0 if unknown)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    return 0


def matmul_flops(n: int) -> int:
    """FLOPs of an (n, n) @ (n, n) matmul (a multiply and an add per term)."""
    return 2 * n**3


def conv3x3_flops(c: int, h: int, w: int) -> int:
    """FLOPs of a C -> C 3x3 'same' conv on a (1, C, h, w) input."""
    return 2 * c * c * 9 * h * w


def measure_throughput(device: torch.device, dtype: torch.dtype, quick: bool) -> dict:
    """Best measured GFLOP/s of dense matmuls and 3x3 convs (contiguous and channels_last) in ``dtype``.

    Returns:
        ``{"matmul_gflops", "conv_gflops"}`` (rounded to 0.1), the best over the shapes below of
        :func:`matmul_flops` / :func:`conv3x3_flops` divided by the median time.
    """
    runs, warm = (2, 1) if quick else (5, 2)
    mm_sizes = (2048,) if quick else (2048, 4096 if dtype != torch.float32 else 3072)
    mm = 0.0
    with torch.inference_mode():
        for n in mm_sizes:
            a = torch.randn(n, n, device=device, dtype=dtype)
            b = torch.randn(n, n, device=device, dtype=dtype)
            t = time_fn(lambda a=a, b=b: a @ b, runs, warm, device)
            mm = max(mm, matmul_flops(n) / (t.median_ms * 1e6))
        conv = 0.0
        shapes = ((256, 80, 80),) if quick else ((256, 160, 160), (384, 80, 80))
        for c, h, w in shapes:
            layer = nn.Conv2d(c, c, 3, padding=1).to(device=device, dtype=dtype).eval()
            for fmt in (torch.contiguous_format, torch.channels_last):
                x = torch.randn(1, c, h, w, device=device, dtype=dtype).contiguous(memory_format=fmt)
                lay = layer.to(memory_format=fmt)
                t = time_fn(lambda x=x, lay=lay: lay(x), runs, warm, device)
                conv = max(conv, conv3x3_flops(c, h, w) / (t.median_ms * 1e6))
    return {"matmul_gflops": round(mm, 1), "conv_gflops": round(conv, 1)}


def machine_info(device: str | torch.device, precisions: list[str], quick: bool) -> dict:
    """CPU / device facts and the throughput of every precision in ``precisions`` ("fp32", "bf16"): keys
    ``matmul_gflops`` / ``conv_gflops`` for fp32, ``matmul_gflops_bf16`` / ``conv_gflops_bf16`` for bf16."""
    device = torch.device(device)
    flags = cpu_flags()
    info = {
        "cpu_model": cpu_model(), "cpu_count": os.cpu_count(), "threads": torch.get_num_threads(),
        "torch_version": torch.__version__, "python": platform.python_version(),
        "device": str(device) if device.type == "cpu" else torch.cuda.get_device_name(device),
        "isa": sorted(f for f in flags if f in {"avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile", "fma"}),
        "load_avg_start": [round(v, 2) for v in os.getloadavg()],
    }
    if device.type == "cuda":
        props = torch.cuda.get_device_properties(device)
        info.update({"cuda_version": torch.version.cuda, "gpu_memory_gib": round(props.total_memory / 2**30, 1),
                     "gpu_capability": f"{props.major}.{props.minor}",
                     "tf32": {"matmul": torch.backends.cuda.matmul.allow_tf32,
                              "cudnn": torch.backends.cudnn.allow_tf32}})
    for p in precisions:
        tp = measure_throughput(device, torch.float32 if p == "fp32" else torch.bfloat16, quick)
        suffix = "" if p == "fp32" else f"_{p}"
        info[f"matmul_gflops{suffix}"] = tp["matmul_gflops"]
        info[f"conv_gflops{suffix}"] = tp["conv_gflops"]
    return info
