"""``lxl-bench``: the JSON schema and sane values of a quick smoke run, the hook-based module breakdown, and (slow)
the bf16-vs-fp32 AP check of a briefly trained model."""

import json
import math
import subprocess
import sys

import pytest
import torch

from lxl.bench import BUILT_IN, MODULE_ROWS, StageRecorder, module_rows

MODEL_KEYS = {"latency_ms", "fps", "gflops", "floor_ms", "floor_ratio", "modules"}


@pytest.fixture(scope="module")
def smoke_bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    md = out.with_suffix(".md")
    p = subprocess.run([sys.executable, "-m", "lxl.bench", "--preset", "smoke", "--quick", "--json", str(out),
                        "--md", str(md)], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-4000:]
    return json.loads(out.read_text()), md.read_text(), p.stdout


def test_machine_and_protocol(smoke_bench):
    res, _, _ = smoke_bench
    m = res["machine"]
    for key in ("cpu_model", "threads", "torch_version", "matmul_gflops", "conv_gflops"):
        assert key in m, key
    assert m["threads"] >= 1 and m["torch_version"] == torch.__version__
    assert 0.1 < m["matmul_gflops"] < 1e6 and 0.1 < m["conv_gflops"] < 1e6
    p = res["protocol"]
    for key in ("batch_size", "threads", "warmup_model", "warmup_lift", "runs_fast", "runs_literal", "runs_model",
                "statistic", "precisions", "view_transform_scope", "model_scope", "floor", "peak_memory"):
        assert key in p, key
    assert p["batch_size"] == 1 and p["quick"] is True


def test_every_plugin_has_fast_literal_and_speedup(smoke_bench):
    res, _, _ = smoke_bench
    vt = res["view_transform"]
    assert set(BUILT_IN) <= set(vt)
    for name, r in vt.items():
        assert r["fast_ms"] > 0 and r["literal_ms"] > 0, name
        assert math.isclose(r["speedup"], r["literal_ms"] / r["fast_ms"], rel_tol=1e-6), name
        assert r["fast_fwd_bwd_ms"] > 0 and r["literal_fwd_bwd_ms"] > 0, name
    lp = res["lss_pooling"]
    assert lp["fast_ms"] > 0 and lp["literal_ms"] > 0
    assert math.isclose(lp["speedup"], lp["literal_ms"] / lp["fast_ms"], rel_tol=1e-6)


@pytest.mark.parametrize("key", ["lxl", "lxl_r"])
def test_model_sections(smoke_bench, key):
    res, _, _ = smoke_bench
    mod = res["model"][key]
    assert "peak_mem_mb" in mod and mod["peak_mem_mb"] >= 0
    fp32 = mod["fp32"]
    assert MODEL_KEYS <= set(fp32)
    assert fp32["latency_ms"] > 0 and math.isclose(fp32["fps"], 1e3 / fp32["latency_ms"], rel_tol=1e-2)
    assert fp32["gflops"] > 0 and fp32["floor_ms"] > 0
    assert math.isclose(fp32["floor_ratio"], fp32["latency_ms"] / fp32["floor_ms"], rel_tol=1e-2)
    rows = fp32["modules"]
    expected = {"voxelisation", "radar branch", "head", "decode+NMS"}
    if key == "lxl":
        expected |= {"occupancy net", "image backbone+neck", "depth net", "view transform", "height compression",
                     "fusion"}
    assert set(rows) == expected
    assert all(r["ms"] >= 0 for r in rows.values())
    # the rows partition the end-to-end time of the median run (within its spread) and the FLOPs
    assert abs(sum(r["ms"] for r in rows.values()) - fp32["latency_ms"]) <= fp32["max_ms"] - fp32["min_ms"] + 1.0
    assert math.isclose(sum(r["gflop"] for r in rows.values()), fp32["gflops"], rel_tol=2e-2, abs_tol=2e-3)
    assert rows["head"]["gflop"] > 0 and rows["radar branch"]["gflop"] > 0


def test_targets_and_markdown(smoke_bench):
    res, md, stdout = smoke_bench
    assert any("lss pooling" in k for k in res["targets"])
    assert any("latency / floor" in k for k in res["targets"])
    assert "| view transform (lift) |" in md and "LXL (lxl_occupancy), fp32" in md and md in stdout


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


@pytest.mark.slow
def test_bf16_autocast_keeps_the_ap_of_a_trained_model(tmp_path):
    """The ``small`` preset trained 150 steps on 8 synthetic frames (fp32), evaluated on them in fp32 and under bf16
    autocast (``engine.predict_split(autocast_dtype=torch.bfloat16)``): the AP may not drop by more than 0.5."""
    from lxl.bench import autocast_ap_check

    res = autocast_ap_check(tmp_path, steps=150)
    assert res["fp32"]["entire_area"]["mAP_3d"] > 10, res  # a trained model, so the comparison is not vacuous
    assert res["max_drop"] <= 0.5, res
    assert res["detections"]["matched_share"] >= 0.9, res
