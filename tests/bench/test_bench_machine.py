"""``lxl.bench.machine``: the facts of the smoke run's machine, the FLOP counts the throughput divides by (checked
against torch's flop counter, the one the model's floor uses) and the throughput arithmetic itself."""

import math

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

import lxl.bench.machine as machine
from lxl.bench.common import Timing


def test_machine_facts(smoke_bench):
    res, _, _ = smoke_bench
    m = res["machine"]
    for key in ("cpu_model", "threads", "torch_version", "matmul_gflops", "conv_gflops"):
        assert key in m, key
    assert m["threads"] >= 1 and m["torch_version"] == torch.__version__
    for key in ("matmul_gflops", "conv_gflops"):
        assert math.isfinite(m[key]) and m[key] > 0.1, (key, m[key])
    assert "max_rss_mb" not in m and "load_avg_1min" not in m  # the runner's bookkeeping is dropped
    assert len(m["load_avg_start"]) == 3 and len(m["load_avg_end"]) == 3


def _counted(fn) -> int:
    counter = FlopCounterMode(display=False)
    with counter:
        fn()
    return counter.get_total_flops()


@pytest.mark.parametrize("n", [8, 64])
def test_matmul_flops_is_what_torch_counts(n):
    a, b = torch.randn(n, n), torch.randn(n, n)
    assert machine.matmul_flops(n) == _counted(lambda: a @ b)


@pytest.mark.parametrize(("c", "h", "w"), [(4, 5, 7), (16, 8, 8)])
def test_conv3x3_flops_is_what_torch_counts(c, h, w):
    conv = torch.nn.Conv2d(c, c, 3, padding=1, bias=False)
    x = torch.randn(1, c, h, w)
    with torch.no_grad():
        assert machine.conv3x3_flops(c, h, w) == _counted(lambda: conv(x))


def test_throughput_is_the_best_shape_flops_over_its_median_time(monkeypatch):
    """With the clock replaced by known medians: GFLOP/s = FLOPs / (median ms * 1e6), the best over shapes and
    memory formats (quick: one 2048 matmul, one 256 x 80 x 80 conv in two formats)."""
    medians = iter([4.0, 3.0, 2.0])  # matmul; conv contiguous, conv channels_last
    calls = []

    def fake_time_fn(fn, runs, warmup, device):
        calls.append((runs, warmup))
        ms = next(medians)
        return Timing(ms, ms, ms, runs)

    monkeypatch.setattr(machine, "time_fn", fake_time_fn)
    tp = machine.measure_throughput(torch.device("cpu"), torch.float32, quick=True)
    assert calls == [(2, 1)] * 3
    assert tp["matmul_gflops"] == round(2 * 2048**3 / (4.0 * 1e6), 1)
    assert tp["conv_gflops"] == round(2 * 256 * 256 * 9 * 80 * 80 / (2.0 * 1e6), 1)  # the faster format wins


def test_machine_info_names_every_precision(monkeypatch):
    monkeypatch.setattr(machine, "measure_throughput", lambda device, dtype, quick: (
        {"matmul_gflops": 1.0, "conv_gflops": 2.0} if dtype == torch.float32 else
        {"matmul_gflops": 3.0, "conv_gflops": 4.0}))
    info = machine.machine_info("cpu", ["fp32", "bf16"], quick=True)
    assert (info["matmul_gflops"], info["conv_gflops"]) == (1.0, 2.0)
    assert (info["matmul_gflops_bf16"], info["conv_gflops_bf16"]) == (3.0, 4.0)
    assert info["device"] == "cpu" and info["threads"] == torch.get_num_threads()
