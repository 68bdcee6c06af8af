"""``lxl-bench``: the JSON schema and sane values of a quick smoke run, the hook-based module breakdown, and (slow)
the bf16-vs-fp32 AP check of a briefly trained model: it passes as it is, fails when the bf16 path is perturbed."""

import json
import math
import subprocess
import sys

import pytest
import torch

from lxl.bench import (
    BENCH_TARGETS,
    BUILT_IN,
    DEFAULT_PRECISION_TOLERANCE,
    MODULE_ROWS,
    StageRecorder,
    module_rows,
    targets,
)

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


def test_targets_take_their_thresholds_as_parameters():
    res = {"view_transform": {"lxl_occupancy": {"speedup": 12.0}}, "lss_pooling": {"speedup": 25.0},
           "model": {"lxl": {"fp32": {"floor_ratio": 1.4}}}}
    met = {k: v["met"] for k, v in targets(res, BENCH_TARGETS).items()}
    assert all(met.values()) and len(met) == 3
    strict = {"lift_speedup_min": 15.0, "lss_pooling_speedup_min": 30.0, "floor_ratio_max": 1.2}
    out = targets(res, strict)
    assert [v["met"] for v in out.values()] == [False, False, False]
    assert out["LXL fp32 latency / floor"]["need"] == "<= 1.2"


def _bev_noise(scale: float, seed: int = 0):
    """Gaussian noise of ``scale`` x the features' std on the BEV map entering the head (the perturbed path)."""
    g = torch.Generator().manual_seed(seed)

    def perturb(x):
        return x + scale * x.detach().float().std() * torch.randn(x.shape, generator=g).to(x.dtype)

    return perturb


def test_precision_check_refuses_a_set_with_too_few_objects(tmp_path):
    """What the check used to evaluate (a few frames: < 40 valid GT per class, the official R11 AP capped to a few
    quantised values) cannot pass, whatever the two precisions detect; nor can an untrained model."""
    from lxl.bench import compare_precisions, precision_check_config, train_for_precision_check

    cfg = precision_check_config(tmp_path, "smoke", frames=8, image_size=None)
    model, evalset, _ = train_for_precision_check(cfg, steps=0)
    res = compare_precisions(model, cfg, evalset, DEFAULT_PRECISION_TOLERANCE)
    gt = res["num_valid_gt"]["entire_area"]
    assert max(gt.values()) < 40 and res["compared_regions"] == [] and math.isnan(res["max_ap_diff"])
    checks = {k: c["met"] for k, c in res["checks"].items()}
    assert not checks["min valid GT per class in entire_area"]
    assert not checks["max |AP diff| bf16 vs fp32 (points, no region)"]
    assert res["passed"] is False and res["tolerance"]["min_gt_per_class"] == 200


@pytest.fixture(scope="module")
def trained_for_precision(tmp_path_factory):
    """The ``small`` preset trained 400 fp32 steps on the precision check's synthetic set (450 train frames)."""
    from lxl.bench import precision_check_config, train_for_precision_check

    cfg = precision_check_config(tmp_path_factory.mktemp("precision"))
    model, evalset, _ = train_for_precision_check(cfg, steps=400)
    return model, cfg, evalset


@pytest.mark.slow
def test_bf16_check_passes_unperturbed_and_fails_perturbed(trained_for_precision):
    """fp32 vs bf16 autocast (``engine.predict_split(autocast_dtype=torch.bfloat16)``) of the same weights on >= 200
    valid GT objects per class: within tolerance as it is; noise injected into the bf16 path fails the check."""
    from lxl.bench import compare_precisions

    model, cfg, evalset = trained_for_precision
    tol = DEFAULT_PRECISION_TOLERANCE
    res = compare_precisions(model, cfg, evalset, tol)
    gt = res["num_valid_gt"]["entire_area"]
    assert min(gt.values()) >= 200 and "entire_area" in res["compared_regions"], res
    fp32 = res["fp32"]["entire_area"]
    assert fp32["mAP_3d"] > 10, res  # a model that detects, so the comparison is not vacuous
    assert len({round(v, 2) for v in fp32.values()}) >= 5, fp32  # APs resolve: not a few quantised values
    assert res["max_ap_diff"] <= tol.max_ap_diff, res
    assert res["passed"], res["checks"]
    bad = compare_precisions(model, cfg, evalset, tol, perturb_low=_bev_noise(0.05))  # 5% of the features' std
    assert bad["perturbed"] and not bad["passed"], bad["checks"]
    assert bad["max_ap_diff"] > tol.max_ap_diff, bad
    assert bad["fp32"] == res["fp32"]  # only the low-precision pass is perturbed
