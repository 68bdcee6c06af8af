"""``lxl-bench --train`` (``lxl.bench.train``): one training step per model, fp32 / bf16 x with / without the
cached neck outputs; LXL-R (no image branch) has no cache cells; the markdown has a row per model."""

import torch

from lxl.bench.render import train_markdown
from lxl.bench.train import bench_train_step
from lxl.harness.runtime import native_bf16

SMOKE = ["experiment=smoke"]


def test_train_step_cells_and_markdown():
    precisions = ["fp32", "bf16"] if native_bf16(torch.device("cpu")) else ["fp32"]
    r = bench_train_step("sampling", SMOKE, "cpu", precisions, warmup=1, runs=2)
    want = {p + c for p in precisions for c in ("", "_cache")}
    assert want <= set(r) and r["plugin"] == "sampling" and r["trainable_params_m"] > 0
    for k in want:
        assert 0 < r[k]["min_ms"] <= r[k]["median_ms"] <= r[k]["max_ms"]
    radar = bench_train_step(None, SMOKE, "cpu", ["fp32"], warmup=1, runs=2)
    assert "fp32" in radar and "fp32_cache" not in radar
    md = "\n".join(train_markdown({"protocol": {"preset": "smoke", "batch_size": 2, "threads": 1, "warmup": 1,
                                                "runs": 2}, "models": {"sampling": r, "lxl_r": radar}}))
    row = next(line for line in md.splitlines() if line.startswith("| sampling |"))
    assert f"| {r['fp32']['median_ms']:.0f} | {r['fp32_cache']['median_ms']:.0f} |" in row
    assert next(line for line in md.splitlines() if line.startswith("| lxl_r |")).count("| - |") >= 2
    if "bf16" not in precisions:  # no bf16 cells: the bf16 ratio column is empty, and the section says why
        assert row.rstrip().split("|")[-3].strip() == "-" and "bf16 not run" in md
    else:
        assert f"{r['fp32']['median_ms'] / r['bf16_cache']['median_ms']:.2f}x" in row and "bf16 not run" not in md


def test_train_step_flops_and_floor():
    """With the machine's throughput: the step's forward + backward GFLOP, its floor and the ratio to it."""
    machine = {"conv_gflops": 50.0, "matmul_gflops": 100.0}
    r = bench_train_step("sampling", SMOKE, "cpu", ["fp32"], warmup=1, runs=2, machine=machine)
    c = r["fp32_cache"]
    assert c["gflop"] > 0 and c["floor_ms"] > 0
    # the ratio is taken before median_ms (0.1 ms) and floor_ms (0.01 ms) are rounded: equal within that rounding
    ratio = c["median_ms"] / c["floor_ms"]
    slack = 0.005 + ratio * (0.05 / c["median_ms"] + 0.005 / c["floor_ms"])
    assert abs(c["floor_ratio"] - ratio) <= slack, (c, ratio, slack)
    assert r["fp32"]["gflop"] > c["gflop"]  # without the cache the frozen encoder's forward counts too
    # the floor is the FLOP count over the throughput: twice the throughput, half the floor
    fast = bench_train_step("sampling", SMOKE, "cpu", ["fp32"], warmup=1, runs=1,
                            machine={"conv_gflops": 100.0, "matmul_gflops": 200.0})
    assert fast["fp32_cache"]["gflop"] == c["gflop"]
    assert abs(fast["fp32_cache"]["floor_ms"] - c["floor_ms"] / 2) <= 0.01
    md = "\n".join(train_markdown({"protocol": {"preset": "smoke", "batch_size": 2, "threads": 1, "warmup": 1,
                                                "runs": 2}, "models": {"sampling": r}}))
    row = [line for line in md.splitlines() if line.startswith("| sampling | ")][-1]  # the floor table's row
    assert f"| {c['gflop']:.3f} | {c['floor_ms']:.1f} |" in row


def test_the_fast_step_is_timed_beside_the_plain_one():
    """``fast=True``: every mode also as trainer.fast_step takes it, with its speed-up over the plain step (the two
    medians' ratio) and its floor; the markdown's fast-step table has a row per model and mode."""
    machine = {"conv_gflops": 50.0, "matmul_gflops": 100.0}
    r = bench_train_step("sampling", SMOKE + ["model.compress_kernel=1"], "cpu", ["fp32"], warmup=1, runs=3,
                         machine=machine, fast=True)
    for k in ("fp32", "fp32_cache"):
        plain, fast = r[k], r[k + "_fast"]
        assert 0 < fast["min_ms"] <= fast["median_ms"] <= fast["max_ms"]
        ratio = plain["median_ms"] / fast["median_ms"]  # both rounded to 0.1 ms; the speed-up is taken before
        assert abs(fast["speedup"] - ratio) <= 0.0005 + ratio * (0.05 / plain["median_ms"] + 0.05 / fast["median_ms"])
        assert fast["gflop"] > 0 and fast["floor_ms"] > 0  # the 1x1 matmul counts as a matmul, the conv as a conv
        assert abs(fast["gflop"] - plain["gflop"]) <= 0.002 * plain["gflop"] + 0.001
    assert "fp32_fast" not in bench_train_step(None, SMOKE, "cpu", ["fp32"], warmup=1, runs=1)
    md = "\n".join(train_markdown({"protocol": {"preset": "smoke", "batch_size": 2, "threads": 1, "warmup": 1,
                                                "runs": 3}, "models": {"sampling": r}}))
    assert "`trainer.fast_step=true`" in md
    row = next(line for line in md.splitlines() if line.startswith("| sampling | fp32_cache |"))
    assert f"| {r['fp32_cache']['median_ms']:.0f} | {r['fp32_cache_fast']['median_ms']:.0f} | " \
           f"{r['fp32_cache_fast']['speedup']:.2f}x |" in row
