"""``lxl.bench.common``: the timing primitive and the fresh-process runner."""

import os

import pytest
import torch

from lxl.bench.common import run_subprocess, time_fn


def test_time_fn_warms_up_then_times_each_run():
    calls = []
    t = time_fn(lambda: calls.append(1), runs=5, warmup=2, device=torch.device("cpu"))
    assert len(calls) == 7 and t.runs == 5
    assert 0 <= t.min_ms <= t.median_ms <= t.max_ms


def _child(value: int) -> dict:
    return {"value": value, "pid": os.getpid(), "threads": torch.get_num_threads(),
            "mmap_max": os.environ.get("MALLOC_MMAP_MAX_")}


def _fails(value: int) -> dict:
    raise MemoryError(f"no room for {value}")


def test_run_subprocess_runs_in_a_fresh_process_with_its_settings():
    before = os.environ.get("MALLOC_MMAP_MAX_")
    out = run_subprocess(_child, {"value": 3}, label="test", threads=1, mem_limit=None,
                         malloc_env={"MALLOC_MMAP_MAX_": "0"})
    assert out["value"] == 3 and out["pid"] != os.getpid() and out["threads"] == 1 and out["mmap_max"] == "0"
    assert out["max_rss_mb"] > 0 and len(out["load_avg_1min"]) == 2
    assert os.environ.get("MALLOC_MMAP_MAX_") == before  # the parent's environment is restored


def test_run_subprocess_reports_the_failure_with_its_label():
    with pytest.raises(RuntimeError, match=r"lxl-bench: vt benchmark demo failed: MemoryError: no room for 4"):
        run_subprocess(_fails, {"value": 4}, label="vt benchmark demo", threads=1, mem_limit=None, malloc_env={})
