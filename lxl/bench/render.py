"""The benchmark's report: the protocol record and the markdown tables of a result."""

from __future__ import annotations

import math

import torch

from lxl.bench.common import CACHING_MALLOC_ENV, PRESETS, RADAR_POINTS_PER_FRAME


def protocol(args, runs: dict, precisions: list[str]) -> dict:
    """What was measured and how (written into the result and the report).

    Args:
        args: the parsed ``lxl-bench`` arguments (``preset``, ``device``, ``quick``, ``channels_last``,
            ``allocator``).
        runs: warm-up and timed run counts (``warmup``, ``warmup_vt``, ``fast``, ``literal``, ``model``).
        precisions: the precisions the model was timed in.
    """
    return {
        "preset": args.preset, "overrides": PRESETS[args.preset], "batch_size": 1, "cameras": 1,
        "threads": torch.get_num_threads(), "device": args.device, "quick": args.quick,
        "warmup_model": runs["warmup"], "warmup_lift": runs["warmup_vt"] + 1, "runs_fast": runs["fast"],
        "runs_literal": runs["literal"],
        "runs_model": runs["model"], "statistic": "median (min, max)", "precisions": precisions,
        "channels_last": args.channels_last,
        "compile": [p for p in str(getattr(args, "compile", "") or "").split(",") if p],
        "radar_points_per_frame": RADAR_POINTS_PER_FRAME,
        "allocator": args.allocator,
        "malloc_env": CACHING_MALLOC_ENV if args.allocator == "caching" else {},
        "isolation": "every section (each plugin, LSS pooling, each model) runs in a fresh spawned process",
        "view_transform_scope": "lift only: plugin forward with the height-compression convs replaced by an identity "
                                "(the whole forward for a plugin without one)",
        "model_scope": "Detector.predict end to end (incl. voxelisation, decode + NMS), eval, inference_mode",
        "floor": "sum over modules of conv FLOPs / conv GFLOP/s + matmul FLOPs / matmul GFLOP/s (same run, precision)",
        "peak_memory": "getrusage max-RSS growth in a fresh subprocess (CPU), torch.cuda.max_memory_allocated (CUDA)",
    }


def onnx_protocol(args, runs: dict) -> dict:
    """How the ``--onnx`` section measures (see :mod:`lxl.bench.onnx`).

    Args:
        args: the parsed ``lxl-bench`` arguments (``preset``, ``channels_last``).
        runs: ``warmup`` and ``runs`` of each of torch and onnxruntime.
    """
    return {
        "preset": args.preset, "overrides": PRESETS[args.preset], "batch_size": 1, "cameras": 1,
        "radar_points_per_frame": RADAR_POINTS_PER_FRAME, "device": "cpu", "precision": "fp32",
        "threads": torch.get_num_threads(), "channels_last_torch": args.channels_last, **runs,
        "statistic": "median (min, max)",
        "scope": "the exported graph's part of the detector: the radar pillarisation (torch, in both) through the "
                 "head's convolutions; neither includes the head's decoding and NMS",
        "torch": "lxl.deploy.onnx.torch_task_outputs (the model's own fast lift), torch.inference_mode, "
                 "torch.get_num_threads() intra-op threads",
        "onnxruntime": "OnnxDetector.raw (torch pillarisation, then the graph with the literal lift), "
                       "CPUExecutionProvider, intra_op_num_threads = the same number, inter_op_num_threads = 1",
        "order": "same process, all torch runs then all onnxruntime runs (never interleaved)",
        "parity": "max over the head maps of max|ort - torch| / max|torch| (torch_task_outputs as the reference); "
                  "same detections = same count and labels after NMS and, matched one to one per label (closest "
                  "boxes first; equal scores may leave NMS in either order), boxes and scores within (rtol, atol) "
                  "(1e-4, 1e-4) and (1e-4, 1e-5)",
        "isolation": "each model (export, both timings, parity) runs in a fresh spawned process",
        "weights": "random (build_model, seed 0): a parity and latency check, not an accuracy one",
    }


def onnx_markdown(o: dict) -> list[str]:
    """The ``--onnx`` section: onnxruntime vs torch eager latency on the graph's scope, export and parity."""
    p = o["protocol"]
    lines = [f"ONNX (`lxl-bench --onnx`, `lxl.bench.onnx`): preset `{p['preset']}` ({' '.join(p['overrides'])}), "
             f"batch {p['batch_size']}, {p['radar_points_per_frame']} radar points, {p['precision']}, "
             f"{p['device']}, {p['threads']} intra-op threads in both; {p['warmup']} warm-up + {p['statistic']} of "
             f"{p['runs']} runs each. Scope: {p['scope']}. Torch eager = {p['torch']}; onnxruntime = "
             f"{p['onnxruntime']}; {p['order']}; {p['isolation']}. Parity: {p['parity']}. Weights: {p['weights']}.",
             "", "| model | threads | torch eager ms | onnxruntime ms | ratio ort/torch | export s | file MB | "
                 "max rel err | same detections | load |", "|---|---:|---:|---:|---:|---:|---:|---:|:---:|---:|"]
    for name, r in o["models"].items():
        t, x = r["torch_eager"], r["onnxruntime"]
        lines.append(f"| {name} | {r['threads']} | {t['median_ms']:.1f} ({t['min_ms']:.1f}-{t['max_ms']:.1f}) | "
                     f"{x['median_ms']:.1f} ({x['min_ms']:.1f}-{x['max_ms']:.1f}) | "
                     f"{r['ratio_ort_over_torch']:.2f} | {r['export_s']:.1f} | {r['file_mb']:.1f} | "
                     f"{r['max_rel_err']:.1e} | {'yes' if r['same_detections'] else 'NO'} "
                     f"({r['count_onnxruntime']} vs {r['count_torch']}) | "
                     + (f"{la[0]:.2f}-{la[1]:.2f}" if (la := r.get("load_avg_1min")) else "-") + " |")
    return lines + [""]


def markdown(res: dict) -> str:
    """The result as markdown tables."""
    m, p = res["machine"], res["protocol"]
    lines = [f"Machine: {m['cpu_model']}, {m['threads']} threads, torch {m['torch_version']}, device {m['device']}; "
             f"measured matmul {m['matmul_gflops']} GFLOP/s, conv {m['conv_gflops']} GFLOP/s (fp32)"
             + (f", matmul {m['matmul_gflops_bf16']} / conv {m['conv_gflops_bf16']} GFLOP/s (bf16)"
                if "matmul_gflops_bf16" in m else "") + f"; load average {m['load_avg_start']} at start, "
             f"{m.get('load_avg_end')} at end.", "",
             f"Protocol: preset `{p['preset']}` ({' '.join(p['overrides'])}), batch {p['batch_size']}, "
             f"{p['threads']} threads, warm-up lift {p['warmup_lift']} / model {p['warmup_model']}, runs fast "
             f"{p['runs_fast']} / literal "
             f"{p['runs_literal']} / model {p['runs_model']}, {p['statistic']}, channels_last={p['channels_last']}, "
             f"allocator {p['allocator']}"
             + (f" ({', '.join(f'{k}={v}' for k, v in p['malloc_env'].items())})" if p["malloc_env"] else "")
             + f", {p['isolation']}. "
             f"View transform = {p['view_transform_scope']}. Model = {p['model_scope']}. Floor = {p['floor']}. "
             f"Peak memory = {p['peak_memory']}.", ""]
    def load(r):
        la = r.get("load_avg_1min")
        return f"{la[0]:.2f}-{la[1]:.2f}" if la else "-"

    if res["view_transform"]:  # a skipped section (--skip vt) leaves no empty table
        lines += ["| view transform (lift) | fast fwd ms | literal fwd ms | speed-up | fast fwd+bwd ms | "
                  "literal fwd+bwd ms | speed-up | LUT build ms | load |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    def ms(v, spec=".1f", suffix=""):
        return "—" if v is None or math.isnan(v) else f"{v:{spec}}{suffix}"

    notes = []
    for name, r in res["view_transform"].items():
        lines.append(f"| {name} | {ms(r['fast_ms'])} | {ms(r['literal_ms'])} | {ms(r['speedup'], '.1f', 'x')} | "
                     f"{ms(r['fast_fwd_bwd_ms'])} | {ms(r['literal_fwd_bwd_ms'])} | "
                     f"{ms(r['speedup_fwd_bwd'], '.1f', 'x')} | {ms(r['lut_build_ms'], '.0f')} | {load(r)} |")
        notes += [f"{name}: {n}." for n in (r.get("detail") or {}).get("notes", [])]
    if notes:
        lines += [""] + [f"- {n}" for n in notes]
    if "ratios" in res:
        r = {k.replace("crn_occupancy_over_lxl_occupancy_", ""): v for k, v in res["ratios"].items()}
        lines += ["", f"crn_occupancy / lxl_occupancy lift time: fast {r['fast_ms']:.2f}x, literal "
                  f"{r['literal_ms']:.2f}x, fast fwd+bwd {r['fast_fwd_bwd_ms']:.2f}x."]
    lp = res["lss_pooling"]
    if not math.isnan(lp["speedup"]):  # NaN: the section was skipped (--skip lss)
        lines += ["", f"LSS pooling (lss_splat, forward): ranks + embedding_bag {lp['fast_ms']:.1f} ms vs "
                  f"materialise-then-scatter {lp['literal_ms']:.1f} ms: **{lp['speedup']:.1f}x** (load {load(lp)}).",
                  ""]
    titles = {"lxl": "LXL (lxl_occupancy)", "lxl_r": "LXL-R (radar only)"}
    titles.update({k: f"LXL with view_transform={k.partition('+')[2]}" for k in res["model"] if k not in titles})
    for key, title in titles.items():
        mod = res["model"].get(key)
        if not mod:
            continue
        for prec in p["precisions"]:
            r = mod.get(prec)
            if r is None:
                continue
            lines += [f"**{title}, {prec}**: {r['latency_ms']:.0f} ms ({r['min_ms']:.0f}-{r['max_ms']:.0f}), "
                      f"{r['fps']:.2f} FPS, {r['gflops']:.1f} GFLOP, {r['achieved_gflops']:.0f} GFLOP/s achieved, "
                      f"floor {r['floor_ms']:.0f} ms, latency / floor = **{r['floor_ratio']:.2f}**, "
                      f"peak memory {mod['peak_mem_mb']:.0f} MB (all precisions), load {load(mod)}", "",
                      "| module | ms | share | GFLOP | GFLOP/s | floor ms |", "|---|---:|---:|---:|---:|---:|"]
            for name, row in r["modules"].items():
                share = 100 * row["ms"] / r["latency_ms"] if r["latency_ms"] else 0
                lines.append(f"| {name} | {row['ms']:.1f} | {share:.1f}% | {row['gflop']:.2f} | "
                             f"{row['achieved_gflops']:.0f} | {row['floor_ms']:.1f} |")
            lines.append("")
        for prec, r in (mod.get("compiled") or {}).items():
            payoff = "never (no faster than eager)" if r["payoff_calls"] is None else f"after {r['payoff_calls']} calls"
            lines += [f"**{title}, {prec}, torch.compile**: {r['latency_ms']:.1f} ms ({r['min_ms']:.1f}-"
                      f"{r['max_ms']:.1f}), {r['fps']:.2f} FPS, {r['speedup_vs_eager']:.2f}x eager; first call "
                      f"{r['first_call_ms'] / 1e3:.1f} s (compile {r['compile_s']:.1f} s), pays off {payoff}", ""]
    ap = res.get("precision_check")
    if ap:
        lines += precision_markdown(ap)
    if res.get("train"):
        lines += train_markdown(res["train"])
    if res.get("bootstrap"):
        lines += bootstrap_markdown(res["bootstrap"])
    if res.get("onnx"):
        lines += onnx_markdown(res["onnx"])
    t = res["targets"]
    if t:
        lines += ["| target | measured | met |", "|---|---:|:---:|"]
    for name, r in t.items():
        lines.append(f"| {name} | {r['value']:.2f} (need {r['need']}) | {'yes' if r['met'] else 'no'} |")
    return "\n".join(lines) + "\n"


def precision_markdown(ap: dict) -> list[str]:
    """The precision check as markdown: what was compared, the AP table, the detections and each check."""
    low, gt = ap["compared"], ap["num_valid_gt"]
    lines = [f"Precision check (`{ap['preset']}` preset trained {ap['steps']} fp32 steps on the {ap['frames']} "
             f"frames of a synthetic set, evaluated on them with the official "
             f"{ {'vod': 'View-of-Delft', 'tj4d': 'TJ4DRadSet'}.get(ap['protocol'], ap['protocol'])} AP, same weights, "
             f"fp32 vs {low} autocast" + (", LOW-PRECISION PATH PERTURBED" if ap.get("perturbed") else "") + "); "
             "valid GT per class: " + "; ".join(f"{r} " + ", ".join(f"{c} {n}" for c, n in gt[r].items())
                                                for r in gt) + f". Compared regions (every class >= "
             f"{ap['tolerance']['min_gt_per_class']} GT): {', '.join(ap['compared_regions']) or 'none'}.", "",
             f"| region | metric | fp32 | {low} | diff |", "|---|---|---:|---:|---:|"]
    for r in ap["fp32"]:
        for k in ap["fp32"][r]:
            a, b = ap["fp32"][r][k], ap[low][r][k]
            lines.append(f"| {r} | {k} | {a:.2f} | {b:.2f} | {b - a:+.2f} |")
    d = ap["detections"]
    lines += ["", f"Detections with score >= {d['score_min']}: fp32 {d['count_fp32']}, {low} {d['count_low']}; "
              f"{100 * d['matched_share']:.1f}% of the fp32 ones have a {low} detection within "
              f"{ap['tolerance']['match_radius_m']} m, mean |score difference| {d['mean_abs_score_diff']:.4f}, "
              f"mean centre shift {d['mean_centre_shift_m']:.3f} m.", "",
              "| precision check | measured | need | met |", "|---|---:|---:|:---:|"]
    for name, c in ap["checks"].items():
        lines.append(f"| {name} | {c['value']:.4g} | {c['need']} | {'yes' if c['met'] else 'no'} |")
    lines += ["", f"Precision check: **{'passed' if ap['passed'] else 'FAILED'}**.", ""]
    return lines


def bootstrap_markdown(b: dict) -> list[str]:
    """The bootstrap section: ``lxl-report``'s paired bootstrap of a whole table, per resampled unit."""
    r0 = next(iter(b.values()))
    lines = [f"Bootstrap of `lxl-report` (`lxl.bench.bootstrap`: {r0['rows']} rows x {r0['seeds']} seeds = "
             f"{r0['runs']} runs of synthetic trained-like predictions, {r0['detections_per_run']} detections and "
             f"{r0['gt_lines']} ground-truth lines per run over {r0['frames']} frames, {r0['resamples']} resamples, "
             f"regions {', '.join(r0['regions'])}, {r0['differences']} differences; reading every run's prediction "
             f"files and the ground truth and matching them per frame, then the resampling, in a fresh process; "
             f"median (min-max) of {r0['repeats']} runs):", "",
             "| unit | clusters | seconds | min-max | read + match s | resampling s | load |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for unit, r in b.items():
        la = r.get("load_avg_1min")
        lines.append(f"| {unit} | {r['clusters']} | {r['seconds_median']:.1f} | {r['seconds_min']:.1f}-"
                     f"{r['seconds_max']:.1f} | {r['matching_seconds']:.1f} | {r['resampling_seconds']:.1f} | "
                     + (f"{la[0]:.2f}-{la[1]:.2f}" if la else "-") + " |")
    return lines + [""]


def train_markdown(res: dict) -> list[str]:
    """The ``--train`` section of ``reports/bench.md``."""
    p = res["protocol"]
    lines = [f"Training step (`lxl-bench --train`, `lxl.bench.train`): preset `{p['preset']}`, "
             f"batch {p['batch_size']}, "
             f"{p['threads']} threads, {p['warmup']} warm-up + median of {p['runs']} steps per cell (min-max in the "
             "JSON), a fresh process per model; backbone + neck frozen (BatchNorm too), one AdamW step with gradient "
             "clipping per step; *cache* = the batch carries the cached neck outputs, so the frozen encoder does not "
             "run; data loading not timed.", "",
             "| model | fp32 ms | fp32 + cache ms | bf16 ms | bf16 + cache ms | cache speed-up fp32 | bf16 + cache vs "
             "fp32 | load |", "|---|---:|---:|---:|---:|---:|---:|---:|"]

    def cell(r, k):
        return f"{r[k]['median_ms']:.0f}" if k in r else "-"

    for name, r in res["models"].items():
        up = (f"{r['fp32']['median_ms'] / r['fp32_cache']['median_ms']:.2f}x" if "fp32_cache" in r else "-")
        best = r.get("bf16_cache")  # the column's one meaning: bf16 with the cache against plain fp32
        vs = f"{r['fp32']['median_ms'] / best['median_ms']:.2f}x" if best else "-"
        la = r.get("load_avg_1min")
        lines.append(f"| {name} | {cell(r, 'fp32')} | {cell(r, 'fp32_cache')} | {cell(r, 'bf16')} | "
                     f"{cell(r, 'bf16_cache')} | {up} | {vs} | " + (f"{la[0]:.2f}-{la[1]:.2f}" if la else "-") + " |")
    floors = [(n, r[k]) for n, r in res["models"].items() for k in ("fp32_cache", "fp32") if k in r
              and "floor_ms" in r[k]]
    seen, rows = set(), []
    for n, rec in floors:  # the step the runs take: with the cache where the model has image features
        if n not in seen:
            seen.add(n)
            rows.append((n, rec))
    if rows:
        lines += ["", "The step against its FLOP floor (fp32; with the cache where the model has image features, as "
                  "the small preset trains): forward + backward GFLOP of one step (`torch.utils.flop_counter`, convs "
                  "and matmuls), the floor = conv FLOP / measured conv throughput + matmul FLOP / measured matmul "
                  "throughput (the machine section).", "",
                  "| model | GFLOP / step | floor ms | step ms | step / floor |", "|---|---:|---:|---:|---:|"]
        for n, rec in rows:
            lines.append(f"| {n} | {rec['gflop']:.3f} | {rec['floor_ms']:.1f} | {rec['median_ms']:.0f} | "
                         f"{rec['floor_ratio']:.1f} |")
    fast = [(n, k.removesuffix("_fast"), r[k.removesuffix("_fast")], r[k]) for n, r in res["models"].items()
            for k in r if k.endswith("_fast")]  # in the order lxl.bench.train measured the modes
    if fast:
        lines += ["", "`trainer.fast_step=true` (fused AdamW, the PFN's batch norm on rows, a 1x1 height compression "
                  "as one matmul: the same step within fp32 rounding), timed alternating with the plain step in one "
                  "process; speed-up = plain median / fast median.", "",
                  "| model | mode | plain ms | fast ms | speed-up | fast step / floor |",
                  "|---|---|---:|---:|---:|---:|"]
        for n, k, plain, quick in fast:
            ratio = f"{quick['floor_ratio']:.1f}" if quick.get("floor_ratio") is not None else "-"
            lines.append(f"| {n} | {k} | {plain['median_ms']:.0f} | {quick['median_ms']:.0f} | "
                         f"{quick['speedup']:.2f}x | {ratio} |")
    if not any("bf16" in r for r in res["models"].values()):
        lines += ["", "bf16 not run: the device has no native bf16 (lxl.bench.machine.bf16_supported), where "
                  "PyTorch's reference bf16 kernels are far slower than fp32 and `trainer.precision: auto` trains "
                  "in fp32."]
    return lines + [""]
