"""What every part of ``lxl-bench`` shares: the timing primitive, the presets and protocol constants, the
autocast helper and the fresh-process runner. Imports no other module of :mod:`lxl.bench`."""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import resource
import statistics
import sys
import time
from collections.abc import Callable

import torch

PRESETS = {"paper": ["experiment=lxl_vod"], "small": ["experiment=small"], "smoke": ["experiment=smoke"]}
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


def sync(device: torch.device) -> None:
    """Wait for the device's queued work (CUDA); nothing on the CPU."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_fn(fn: Callable[[], object], runs: int, warmup: int, device: torch.device) -> Timing:
    """``warmup`` untimed calls, then ``runs`` timed ones."""
    for _ in range(warmup):
        fn()
    sync(device)
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        sync(device)
        ts.append((time.perf_counter() - t0) * 1e3)
    return Timing(statistics.median(ts), min(ts), max(ts), runs)


def autocast(device: torch.device, dtype: torch.dtype | None):
    """``torch.autocast`` to ``dtype`` on ``device``'s type; disabled for None (fp32)."""
    return torch.autocast(device.type, dtype=dtype, enabled=dtype is not None)


def seeded_generator(device: torch.device) -> torch.Generator:
    """A generator on ``device`` seeded with 1 (the benchmark's fixed random output gradients)."""
    return torch.Generator(device=device).manual_seed(1)


def log_stderr(msg: str) -> None:
    """The benchmark's progress log: one line to stderr (stdout carries the report)."""
    print(msg, file=sys.stderr, flush=True)


# --- fresh processes -------------------------------------------------------------------------------------------------
def _worker(fn: Callable[..., dict], kwargs: dict, threads: int, mem_limit: int | None, queue) -> None:
    """Subprocess entry: cap the data segment (a runaway literal path fails with MemoryError instead of pushing
    the shared machine into the OOM killer), run one section, send its result back."""
    try:
        load_start = round(os.getloadavg()[0], 2)
        if mem_limit:
            resource.setrlimit(resource.RLIMIT_DATA, (mem_limit, mem_limit))
        torch.set_num_threads(threads)
        out = fn(**kwargs)
        out["max_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
        out["load_avg_1min"] = [load_start, round(os.getloadavg()[0], 2)]  # at the start and end
        queue.put(("ok", out))
    except BaseException as exc:  # report, do not hang the parent
        queue.put(("error", f"{type(exc).__name__}: {exc}"))


def run_subprocess(fn: Callable[..., dict], kwargs: dict, *, label: str, threads: int, mem_limit: int | None,
                   malloc_env: dict[str, str]) -> dict:
    """``fn(**kwargs)`` in a fresh spawned process (clean heap and max-RSS) with ``malloc_env`` in its environment,
    ``threads`` torch threads and its data segment capped at ``mem_limit`` bytes (None: no cap).

    ``fn`` must be a module-level function (spawn pickles it by name) returning a dict; the result gains
    ``max_rss_mb`` and ``load_avg_1min`` (the 1-minute load average at the start and the end). ``label`` names the
    section in the error raised when it fails.
    """
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    saved = {k: os.environ.get(k) for k in malloc_env}
    os.environ.update(malloc_env)  # glibc reads MALLOC_* when the child starts
    try:
        proc = ctx.Process(target=_worker, args=(fn, kwargs, threads, mem_limit, queue))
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
        raise RuntimeError(f"lxl-bench: {label} failed: {payload}")
    return payload
