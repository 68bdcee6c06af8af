"""``lxl.bench.model``: the whole models of the smoke run, the hook-based module breakdown and its rows."""

import math

import pytest
import torch

from lxl.bench.model import MODULE_ROWS, StageRecorder, module_rows

NEW_LIFTS = ("deformable_attention", "oft", "radar_depth_lss")  # the smoke bench's --model-lifts (conftest.py)
MODEL_KEYS = {"latency_ms", "fps", "gflops", "floor_ms", "floor_ratio", "modules"}


@pytest.mark.parametrize("key", ["lxl", "lxl_r", *(f"lxl+{n}" for n in NEW_LIFTS)])
def test_model_sections(smoke_bench, key):
    res, md, _ = smoke_bench
    mod = res["model"][key]
    if key.startswith("lxl+"):  # a further lift timed as the whole detector (--model-lifts)
        assert f"**LXL with view_transform={key[4:]}, fp32**" in md
    assert "peak_mem_mb" in mod and mod["peak_mem_mb"] >= 0
    fp32 = mod["fp32"]
    assert MODEL_KEYS <= set(fp32)
    assert fp32["latency_ms"] > 0 and math.isclose(fp32["fps"], 1e3 / fp32["latency_ms"], rel_tol=1e-2)
    assert fp32["gflops"] > 0 and fp32["floor_ms"] > 0
    # floor_ratio is of the unrounded floor; floor_ms is rounded to 0.01 ms, which is > 1 % of a smoke model's floor
    # on a fast CPU (LXL-R's is about 1 ms), so the tolerance carries that rounding too
    assert math.isclose(fp32["floor_ratio"], fp32["latency_ms"] / fp32["floor_ms"],
                        rel_tol=1e-2 + 0.005 / fp32["floor_ms"])
    rows = fp32["modules"]
    expected = {"voxelisation", "radar branch", "head", "decode+NMS"}
    if key != "lxl_r":
        expected |= {"occupancy net", "image backbone+neck", "depth net", "view transform", "height compression",
                     "fusion"}
    if key.startswith("lxl+"):  # the new lifts without an assistance: no radar occupancy net
        expected -= {"occupancy net"}
    assert set(rows) == expected
    assert all(r["ms"] >= 0 for r in rows.values())
    # the rows partition the end-to-end time of the median run (within its spread) and the FLOPs
    assert abs(sum(r["ms"] for r in rows.values()) - fp32["latency_ms"]) <= fp32["max_ms"] - fp32["min_ms"] + 1.0
    assert math.isclose(sum(r["gflop"] for r in rows.values()), fp32["gflops"], rel_tol=2e-2, abs_tol=2e-3)
    assert rows["head"]["gflop"] > 0 and rows["radar branch"]["gflop"] > 0
    if key != "lxl_r":
        assert rows["view transform"]["ms"] > 0
    # each row's floor is its FLOPs over the machine's measured throughput (conv or matmul): between the two
    m = res["machine"]
    fast, slow = max(m["conv_gflops"], m["matmul_gflops"]), min(m["conv_gflops"], m["matmul_gflops"])
    for name, r in rows.items():
        lo, hi = r["gflop"] * 1e3 / fast, r["gflop"] * 1e3 / slow
        # floor_ms is rounded to 0.01 ms, the FLOPs to 0.001 GFLOP: a tiny module's bounds move by more than 1e-2
        assert lo * (1 - 2e-2) - 0.02 <= r["floor_ms"] <= hi * (1 + 2e-2) + 0.02, (name, r, lo, hi)
    assert math.isclose(sum(r["floor_ms"] for r in rows.values()), fp32["floor_ms"], rel_tol=1e-2, abs_tol=0.05)


def test_module_rows_add_up_to_the_total():
    parts = {"radar": {"ms": 10.0, "conv": 100, "mm": 5}, "pillars": {"ms": 4.0, "conv": 0, "mm": 5},
             "pfn": {"ms": 2.0, "conv": 0, "mm": 5}, "scatter": {"ms": 1.0, "conv": 0, "mm": 0},
             "camera": {"ms": 50.0, "conv": 900, "mm": 0}, "depth_head": {"ms": 5.0, "conv": 50, "mm": 0},
             "view_transform": {"ms": 20.0, "conv": 300, "mm": 0}, "compress": {"ms": 15.0, "conv": 300, "mm": 0},
             "fusion": {"ms": 8.0, "conv": 80, "mm": 0}, "head": {"ms": 6.0, "conv": 60, "mm": 0}}
    rows = module_rows(parts, total_ms=80.0, total_flops=(1140, 5))
    assert set(rows) == set(MODULE_ROWS)
    assert math.isclose(sum(r["ms"] for r in rows.values()), 80.0)
    assert sum(r["conv"] for r in rows.values()) == 1140 and sum(r["mm"] for r in rows.values()) == 5
    assert rows["voxelisation"]["ms"] == 1.0 and rows["radar branch"]["ms"] == 9.0
    assert rows["image backbone+neck"]["ms"] == 25.0 and rows["view transform"]["ms"] == 5.0
    assert rows["decode+NMS"]["ms"] == 6.0


def test_stage_recorder_uses_hooks_only():
    lin = torch.nn.Sequential(torch.nn.Linear(4, 4), torch.nn.ReLU())
    rec = StageRecorder({"all": lin, "linear": lin[0]}, torch.device("cpu"))
    lin(torch.randn(2, 4))
    assert set(rec.times) == {"all", "linear"} and rec.times["all"] >= rec.times["linear"] >= 0
    rec.remove()
    rec.reset()
    lin(torch.randn(2, 4))
    assert rec.times == {}


def test_the_compiled_row_times_the_compiled_call_and_its_payoff(monkeypatch):
    """``bench_compiled`` with a stand-in for torch.compile whose first call costs 0.5 s more: the compile time, the
    speed-up over the eager row and the calls it takes to win the compile time back."""
    import time

    from lxl.bench import model as bm

    calls = []

    def fake_compile(fn):
        def compiled(batch):
            calls.append(batch)
            time.sleep(0.5 if len(calls) == 1 else 0.01)
        return compiled

    monkeypatch.setattr(torch, "compile", fake_compile)

    class M:
        def predict(self, batch):
            raise AssertionError("the eager predict is not what the row times")

    out = bm.bench_compiled(M(), "b", torch.device("cpu"), ["fp32"], warmup=1, runs=3,
                            eager={"fp32": {"latency_ms": 20.0}})
    r = out["fp32"]
    assert len(calls) == 1 + 1 + 3  # first call, warm-up, timed runs
    assert 10.0 <= r["latency_ms"] < 19.0  # the sleeps, with room for a loaded machine
    assert r["speedup_vs_eager"] == pytest.approx(20.0 / r["latency_ms"], abs=2e-3)  # of the unrounded times
    assert r["compile_s"] == pytest.approx((r["first_call_ms"] - r["latency_ms"]) / 1e3, abs=0.01)
    assert r["compile_s"] > 0.45
    assert abs(r["payoff_calls"] - (r["first_call_ms"] - r["latency_ms"]) / (20.0 - r["latency_ms"])) <= 1.01
    slow = bm.bench_compiled(M(), "b", torch.device("cpu"), ["fp32"], 0, 2, eager={"fp32": {"latency_ms": 5.0}})
    assert slow["fp32"]["payoff_calls"] is None  # slower than eager: it never pays off
