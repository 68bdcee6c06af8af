"""``lxl-bench --onnx`` (``lxl.bench.onnx``): onnxruntime vs torch eager on the exported graph's scope at the smoke
preset for LXL and LXL-R (positive latencies, the same threads, head maps <= 1e-4 relative, the same detections),
the detections' comparison, the markdown table and the CLI's refusal of ``--device cuda``."""

import argparse
import dataclasses
import json
import math

import onnx  # noqa: F401  (the deploy extra the test command installs: a missing one fails, never skips)
import onnxruntime  # noqa: F401
import pytest
import torch

from lxl.bench.cli import main
from lxl.bench.onnx import bench_onnx, same_detections
from lxl.bench.render import onnx_markdown, onnx_protocol
from lxl.types import Detections

VARIANTS = {"lxl": ["view_transform=lxl_occupancy"], "lxl_r": ["model=lxl_r"]}
TIMINGS = ("torch_eager", "onnxruntime", "pillarisation")


@pytest.fixture(scope="module")
def smoke_onnx():
    """``bench_onnx`` of LXL and LXL-R at the smoke preset, 1 warm-up + 2 runs each."""
    return {k: bench_onnx(["experiment=smoke", *v], warmup=1, runs=2) for k, v in VARIANTS.items()}


@pytest.mark.parametrize("key", sorted(VARIANTS))
def test_latency_and_parity_at_the_smoke_preset(smoke_onnx, key):
    r = smoke_onnx[key]
    want = {"threads", "torch_threads", "ort_intra_op_threads", "warmup", "runs", "export_s", "file_mb",
            "session_init_s", "torch_first_call_ms", "ort_first_call_ms", "ratio_ort_over_torch", "max_rel_err",
            "same_detections", "count_onnxruntime", "count_torch", "max_box_rel_diff", "max_score_abs_diff",
            "reordered",
            *TIMINGS}
    assert want <= set(r), want - set(r)
    assert r["threads"] == r["torch_threads"] == r["ort_intra_op_threads"] == torch.get_num_threads()
    for k in TIMINGS:
        t = r[k]
        assert t["runs"] == 2 and 0 < t["min_ms"] <= t["median_ms"] <= t["max_ms"], (k, t)
    # both timings include the pillarisation: each takes longer than it alone
    assert r["pillarisation"]["median_ms"] < min(r["torch_eager"]["median_ms"], r["onnxruntime"]["median_ms"])
    assert math.isclose(r["ratio_ort_over_torch"], r["onnxruntime"]["median_ms"] / r["torch_eager"]["median_ms"],
                        rel_tol=1e-2)
    assert r["export_s"] > 0 and r["file_mb"] > 0 and r["session_init_s"] >= 0
    assert r["max_rel_err"] <= 1e-4
    assert r["same_detections"] is True and r["count_onnxruntime"] == r["count_torch"] > 0
    assert r["max_box_rel_diff"] <= 1e-3 and r["max_score_abs_diff"] <= 1e-4
    if key == "lxl":
        assert r["torch_lift_impl"] == "fast" and r["onnx_lift_impl"] == "literal" and r["image_shape"]
        assert r["file_mb"] > smoke_onnx["lxl_r"]["file_mb"]  # the image branch's weights
    else:
        assert r["torch_lift_impl"] is None and r["image_shape"] is None


def _dets(boxes, labels, scores):
    return Detections(boxes=torch.tensor(boxes, dtype=torch.float32), scores=torch.tensor(scores),
                      labels=torch.tensor(labels), class_names=("Car", "Pedestrian"))


def test_same_detections_tells_differences_apart():
    a = _dets([[1.0, 2.0, 0.0, 4.0, 2.0, 1.5, 0.1], [9.0, -3.0, 0.0, 0.8, 0.6, 1.7, 1.0]], [0, 1], [0.9, 0.5])
    assert same_detections(a, a)["same_detections"] is True
    moved = dataclasses.replace(a, boxes=a.boxes + torch.tensor([0.01, 0, 0, 0, 0, 0, 0]))
    r = same_detections(moved, a)
    assert r["same_detections"] is False and math.isclose(r["max_box_rel_diff"], 0.01, rel_tol=1e-3)
    assert same_detections(dataclasses.replace(a, labels=torch.tensor([1, 1])), a)["same_detections"] is False
    fewer = _dets([[1.0, 2.0, 0.0, 4.0, 2.0, 1.5, 0.1]], [0], [0.9])
    r = same_detections(fewer, a)
    assert r["same_detections"] is False and (r["count_onnxruntime"], r["count_torch"]) == (1, 2)
    # equal scores may leave NMS in either order: the detections are matched, not compared position by position
    c = _dets([[1.0, 2.0, 0.0, 4.0, 2.0, 1.5, 0.1], [5.0, 1.0, 0.0, 4.0, 2.0, 1.5, 0.2],
               [9.0, -3.0, 0.0, 0.8, 0.6, 1.7, 1.0]], [0, 0, 1], [1.0, 1.0, 0.5])
    swapped = _dets(c.boxes[[1, 0, 2]].tolist(), [0, 0, 1], [1.0, 1.0, 0.5])
    r = same_detections(swapped, c)
    assert r["same_detections"] is True and r["reordered"] == 2 and r["max_box_rel_diff"] == 0.0
    # ... but a pair swapped across labels is not the same
    relabelled = _dets(c.boxes[[2, 1, 0]].tolist(), [0, 0, 1], [1.0, 1.0, 0.5])
    assert same_detections(relabelled, c)["same_detections"] is False
    # huge (untrained) box sizes are compared relatively
    big = dataclasses.replace(a, boxes=a.boxes * torch.tensor([1, 1, 1, 1e6, 1, 1, 1]))
    assert same_detections(dataclasses.replace(big, boxes=big.boxes * (1 + 1e-6)), big)["same_detections"] is True


def test_markdown_has_a_row_per_model(smoke_onnx):
    args = argparse.Namespace(preset="smoke", channels_last=True)
    o = {"protocol": onnx_protocol(args, {"warmup": 1, "runs": 2}), "models": smoke_onnx}
    md = "\n".join(onnx_markdown(o))
    assert "| model | threads | torch eager ms | onnxruntime ms | ratio ort/torch | export s | file MB | " in md
    for key, r in smoke_onnx.items():
        row = next(line for line in md.splitlines() if line.startswith(f"| {key} |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[1] == str(r["threads"])
        assert cells[2].startswith(f"{r['torch_eager']['median_ms']:.1f} (")
        assert cells[3].startswith(f"{r['onnxruntime']['median_ms']:.1f} (")
        assert cells[4] == f"{r['ratio_ort_over_torch']:.2f}" and cells[6] == f"{r['file_mb']:.1f}"
        assert cells[7] == f"{r['max_rel_err']:.1e}" and cells[8].startswith("yes (")
    assert "neither includes the head's decoding and NMS" in md


def test_onnx_with_cuda_is_refused_in_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--preset", "smoke", "--onnx", "--device", "cuda"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.endswith("--onnx: CPU only (onnxruntime's CPUExecutionProvider is what is timed); run it with "
                        "--device cpu")


@pytest.mark.slow
def test_cli_writes_the_onnx_section(tmp_path):
    out, md = tmp_path / "b.json", tmp_path / "b.md"
    assert main(["--preset", "smoke", "--quick", "--skip", "vt,lss,model,ap", "--onnx", "--json", str(out),
                 "--md", str(md)]) == 0
    res = json.loads(out.read_text())
    assert set(res["onnx"]["models"]) == {"lxl", "lxl_r"}
    assert res["onnx"]["protocol"]["runs"] == 2 and res["onnx"]["protocol"]["warmup"] == 1
    for key, r in res["onnx"]["models"].items():
        assert r["max_rel_err"] <= 1e-4 and r["same_detections"] is True, key
        assert f"| {key} | {r['threads']} | " in md.read_text()
