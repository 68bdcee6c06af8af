"""``lxl-bench``: parse the arguments, run each section in a fresh process, judge the result against the
thresholds file and write the report (the protocol is in :mod:`lxl.bench`'s docstring).

The only module of the package that calls the others' entry points; none of them imports it.
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import json
import math
import os
from pathlib import Path

import torch

import lxl.bench
from lxl.bench.bootstrap import BOOTSTRAP_UNITS, bench_bootstrap
from lxl.bench.common import CACHING_MALLOC_ENV, PRESETS, log_stderr, run_subprocess
from lxl.bench.lift import bench_lss_pooling, bench_view_transform, plugin_names
from lxl.bench.machine import bf16_supported, machine_info, mem_available_bytes
from lxl.bench.model import bench_model
from lxl.bench.onnx import bench_onnx
from lxl.bench.precision import PRECISION_CHECK_STEPS, autocast_ap_check
from lxl.bench.render import markdown, onnx_protocol, protocol
from lxl.bench.targets import default_thresholds_path, load_thresholds, targets
from lxl.bench.train import bench_train_step
from lxl.io import write_text_atomic


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lxl-bench", description=lxl.bench.__doc__.split("\n")[0])
    ap.add_argument("--preset", choices=sorted(PRESETS), default="paper")
    ap.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    ap.add_argument("--md", type=Path, default=None, help="write the markdown tables here")
    ap.add_argument("--quick", action="store_true", help="fewer repeats (smoke check)")
    ap.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    ap.add_argument("--precision", default="auto", help="comma list of fp32,bf16; auto = fp32 + bf16 if supported")
    ap.add_argument("--plugins", default=None,
                    help="comma list of view transforms to time (default: every registered one, built-in and "
                         "third-party)")
    ap.add_argument("--model-lifts", default="",
                    help="comma list of further view transforms to time as the whole detector too (beside LXL and "
                         "LXL-R), e.g. deformable_attention,oft,radar_depth_lss")
    ap.add_argument("--channels-last", action=argparse.BooleanOptionalAction, default=True,
                    help="run the whole model in channels_last memory format")
    ap.add_argument("--compile", default="",
                    help="comma list of precisions (fp32,bf16) in which to also time LXL and LXL-R under "
                         "torch.compile (inductor), with the compile time and after how many calls it pays off")
    ap.add_argument("--skip", default="", help="comma list of sections to skip: vt,lss,model,ap")
    ap.add_argument("--ap-steps", type=int, default=PRECISION_CHECK_STEPS,
                    help="training steps of the bf16-vs-fp32 AP check")
    ap.add_argument("--bootstrap", action="store_true",
                    help="also time lxl-report's paired bootstrap of an 8-row x 3-seed table (300 frames, 1000 "
                         "resamples, 2 regions; lxl.bench.bootstrap), resampling sequences and frames")
    ap.add_argument("--fast-step", action="store_true",
                    help="with --train: also time each step as trainer.fast_step=true takes it (fused AdamW, the "
                         "fast kernels), alternating with the plain step, and report the speed-up")
    ap.add_argument("--train", action="store_true",
                    help="also time one training step per plugin (and LXL-R) at the small preset, fp32 and bf16, "
                         "with and without the feature cache (lxl.bench.train)")
    ap.add_argument("--onnx", action="store_true",
                    help="also time onnxruntime against torch eager on the exported graph's scope (pillarisation "
                         "through the head convs) for LXL and LXL-R at --preset, fp32, CPU only, with the export "
                         "time, file size and parity (lxl.bench.onnx)")
    ap.add_argument("--allocator", choices=("system", "caching"), default="caching",
                    help="caching (default): the measuring subprocesses run with glibc settings that keep freed "
                         "memory (no page faults on every large tensor, as jemalloc / tcmalloc would do); "
                         "system: glibc's defaults as they are")
    ap.add_argument("--thresholds", type=Path, default=None,
                    help="acceptance thresholds (targets and the precision check's tolerance) to judge against "
                         "(default: conf/bench.yaml)")
    args = ap.parse_args(argv)
    try:
        thresholds = load_thresholds(args.thresholds or default_thresholds_path())
    except (OSError, ValueError) as exc:
        ap.error(f"--thresholds: {exc}")
    device = torch.device(args.device)
    if args.onnx and device.type != "cpu":
        ap.error("--onnx: CPU only (onnxruntime's CPUExecutionProvider is what is timed); run it with --device cpu")
    if args.onnx and not all(importlib.util.find_spec(m) for m in ("onnx", "onnxruntime")):
        ap.error("--onnx: needs onnx and onnxruntime (pip install 'lxl[deploy]')")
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
    compile_precs = [p for p in filter(None, args.compile.split(",")) if p in precisions]

    log = log_stderr
    log(f"lxl-bench: preset {args.preset}, {torch.get_num_threads()} threads, load {os.getloadavg()}")
    overrides = PRESETS[args.preset]
    malloc_env = CACHING_MALLOC_ENV if args.allocator == "caching" else {}
    fresh = functools.partial(run_subprocess, threads=torch.get_num_threads(),
                              mem_limit=int(0.8 * mem_available_bytes()) or None, malloc_env=malloc_env)
    # the throughput the floor divides by is measured like every section: a fresh process, the same allocator
    res: dict = {"machine": fresh(machine_info, {"device": args.device, "precisions": precisions,
                                                 "quick": args.quick}, label=f"machine benchmark {overrides}")}
    for k in ("max_rss_mb", "load_avg_1min"):
        res["machine"].pop(k, None)
    res["protocol"] = protocol(args, runs, precisions)
    log(f"machine: {res['machine']}")
    res["view_transform"] = {}
    if "vt" not in skip:
        names = plugin_names() if args.plugins is None else list(filter(None, args.plugins.split(",")))
        for name in names:
            res["view_transform"][name] = fresh(
                bench_view_transform, {"overrides": overrides, "name": name, "device": args.device, "runs": runs},
                label=f"vt benchmark {name}")
    res["lss_pooling"] = {"fast_ms": math.nan, "literal_ms": math.nan, "speedup": math.nan}
    if "lss" not in skip:
        res["lss_pooling"] = fresh(bench_lss_pooling, {"overrides": overrides, "device": args.device, "runs": runs},
                                   label=f"lss benchmark {overrides}")
        log(f"  lss pooling: {res['lss_pooling']['speedup']:.1f}x")
    res["model"] = {}
    if "model" not in skip:
        lifts = [(f"lxl+{n}", [f"view_transform={n}"]) for n in filter(None, args.model_lifts.split(","))]
        for key, extra in (("lxl", ["view_transform=lxl_occupancy"]), ("lxl_r", ["model=lxl_r"]), *lifts):
            margs = {"overrides": overrides + extra, "device": args.device, "precisions": precisions,
                     "warmup": runs["warmup"], "runs": runs["model"], "machine": res["machine"],
                     "channels_last": args.channels_last, "compile": compile_precs if key in ("lxl", "lxl_r") else []}
            res["model"][key] = fresh(bench_model, margs, label=f"model benchmark {overrides + extra}")
            log(f"  model {key}: " + ", ".join(f"{p} {res['model'][key][p]['latency_ms']:.0f} ms "
                                                f"(floor ratio {res['model'][key][p]['floor_ratio']:.2f})"
                                                for p in precisions))
    if "ap" not in skip and not args.quick and len(precisions) > 1:
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            res["precision_check"] = autocast_ap_check(Path(tmp), thresholds.precision, steps=args.ap_steps,
                                                       device=args.device, log=log)
    if args.train:
        tr = {"warmup": 1, "runs": 2} if args.quick else {"warmup": 2, "runs": 5}
        names = plugin_names() if args.plugins is None else list(filter(None, args.plugins.split(",")))
        res["train"] = {"protocol": {"preset": "small", "batch_size": 2, "threads": torch.get_num_threads(),
                                     "fast_step": args.fast_step, **tr},
                        "models": {}}
        for name in [*names, None]:
            r = fresh(bench_train_step, {"plugin": name, "overrides": PRESETS["small"], "device": args.device,
                                         "precisions": precisions, "machine": res["machine"],
                                         "fast": args.fast_step, **tr}, label=f"training-step benchmark {name}")
            res["train"]["models"][name or "lxl_r"] = r
            log(f"  train step {name or 'lxl_r'}: " + ", ".join(f"{k} {r[k]['median_ms']:.0f} ms" for k in
                                                              ("fp32", "fp32_cache", "bf16", "bf16_cache") if k in r))
    if args.onnx:
        ox = {"warmup": runs["warmup"], "runs": runs["model"]}
        res["onnx"] = {"protocol": onnx_protocol(args, ox), "models": {}}
        for key, extra in (("lxl", ["view_transform=lxl_occupancy"]), ("lxl_r", ["model=lxl_r"])):
            r = fresh(bench_onnx, {"overrides": overrides + extra, **ox, "channels_last": args.channels_last},
                      label=f"onnx benchmark {overrides + extra}")
            res["onnx"]["models"][key] = r
            log(f"  onnx {key}: torch eager {r['torch_eager']['median_ms']:.0f} ms, onnxruntime "
                f"{r['onnxruntime']['median_ms']:.0f} ms ({r['ratio_ort_over_torch']:.2f}x), export "
                f"{r['export_s']:.0f} s, max rel err {r['max_rel_err']:.1e}, same detections {r['same_detections']}")
    if args.bootstrap:
        res["bootstrap"] = {unit: fresh(bench_bootstrap, {"repeats": 1 if args.quick else 3, "unit": unit},
                                        label=f"bootstrap benchmark ({unit})") for unit in BOOTSTRAP_UNITS}
        log("  bootstrap: " + ", ".join(f"{u} {r['seconds_median']:.1f} s" for u, r in res["bootstrap"].items()))
    vt = res["view_transform"]
    if "crn_occupancy" in vt and "lxl_occupancy" in vt:
        res["ratios"] = {f"crn_occupancy_over_lxl_occupancy_{k}": vt["crn_occupancy"][k] / vt["lxl_occupancy"][k]
                         for k in ("fast_ms", "literal_ms", "fast_fwd_bwd_ms")}
    res["machine"]["load_avg_end"] = [round(v, 2) for v in os.getloadavg()]
    res["thresholds"] = thresholds.as_dict()
    res["targets"] = targets(res, thresholds.targets)
    text = markdown(res)
    print(text)
    if args.json is not None:
        write_text_atomic(args.json, json.dumps(res, indent=2, default=float))
    if args.md is not None:
        write_text_atomic(args.md, text)
    return 0
