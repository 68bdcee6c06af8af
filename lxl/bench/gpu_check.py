"""``make gpu-check`` (``python -m lxl.bench.gpu_check``): everything lxl checks on a GPU, in one command of at most
8 minutes, for the day a GPU is at hand (often for a quarter of an hour, and nothing prepared there).

1. ``lxl-bench`` at the paper preset on the GPU: LXL and LXL-R in fp32 and bf16 with their module breakdown and
   floor (first: the speed goals are the numbers a short lease must not lose).
2. The tests marked ``gpu`` (``tests/gpu``: every lift's forward and backward against the CPU, fast against literal
   on CUDA, bf16 / fp16 autocast training and the AP check, the feature cache built on the GPU, DDP on NCCL through
   torchrun, exact resume with deterministic algorithms), four pytest workers sharing the GPU, JUnit XML kept.
3. ``lxl-bench --compile bf16``: the ``torch.compile`` rows (bf16, with the eager bf16 rows they are against) with
   their compile time and pay-off, in the time that is left.

Each step has its own deadline; a step that overruns is stopped with everything it started (SIGINT first, so that
pytest still writes its JUnit XML, then SIGKILL to its process group), and the steps before it keep their results.

Everything goes into one new folder (``--out``, default ``outputs/gpu_check-<UTC time>``): ``bench.json`` /
``bench.md`` (lxl-bench's own), ``gpu_tests.xml``, ``bench_compile.json`` / ``.md`` (the compile run's),
``nondeterministic_ops.json`` (the ops the resume test saw warn), a log per step and the summary ``bench_gpu.json``
/ ``bench_gpu.md``, which names the card and judges the goals (``conf/bench.yaml``: LXL >= 30 FPS and LXL-R >=
200 FPS at the paper preset). Exit status 0 when every test passed and the bench ran, 1 otherwise (an unmet speed
goal is reported, not a failure); 2 for a usage error (no CUDA device, an existing folder). ``--device cpu`` runs
the same steps on the CPU at the smoke preset: a dry run of the command itself.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from datetime import datetime, timezone
from pathlib import Path

import torch

from lxl.bench.targets import default_thresholds_path, load_thresholds, targets
from lxl.harness.runtime import git_commit
from lxl.io import write_text_atomic

#: the whole command's limit (seconds), and the shares of it of the eager bench and of the tests; the compile rows
#: get what is left
BUDGET_S = 480
BENCH_SHARE, TESTS_SHARE = 0.3, 0.45


#: what the check imports beyond torch (MLflow is not among them: its runs track nothing)
NEEDS = {"hydra": "hydra-core", "omegaconf": "omegaconf", "numpy": "numpy", "scipy": "scipy", "cv2":
         "opencv-python-headless", "tqdm": "tqdm", "einops": "einops", "matplotlib": "matplotlib", "pytest": "pytest",
         "xdist": "pytest-xdist"}


def missing_packages() -> list[str]:
    import importlib.util

    return [pkg for mod, pkg in NEEDS.items() if importlib.util.find_spec(mod) is None]


def repo_tests() -> Path:
    """``tests/gpu`` of the checkout lxl runs from (the tests are not part of the installed package)."""
    return Path(__file__).resolve().parents[2] / "tests" / "gpu"


def junit_summary(path: Path) -> dict:
    """Counts and the failed tests' names and first lines from a pytest JUnit XML file."""
    if not path.is_file():
        return {"tests": 0, "passed": 0, "failed": 0, "skipped": 0, "failures": [], "note": f"{path.name} missing"}
    root = ET.parse(path).getroot()
    out = {"tests": 0, "passed": 0, "failed": 0, "skipped": 0, "unfinished": 0, "time_s": 0.0, "failures": [],
           "skip_reasons": []}
    for case in root.iter("testcase"):
        if not case.get("name"):  # a test still running when the run was stopped (pytest-xdist writes it empty)
            out["unfinished"] += 1
            continue
        out["tests"] += 1
        out["time_s"] += float(case.get("time", 0) or 0)
        name = f"{case.get('classname', '')}::{case.get('name', '')}"
        bad = case.find("failure") if case.find("failure") is not None else case.find("error")
        skip = case.find("skipped")
        if bad is not None:
            out["failed"] += 1
            out["failures"].append({"test": name, "message": (bad.get("message") or "").splitlines()[0][:300]
                                    if bad.get("message") else ""})
        elif skip is not None:
            out["skipped"] += 1
            reason = (skip.get("message") or "").strip()
            if reason and reason not in out["skip_reasons"]:
                out["skip_reasons"].append(reason)
        else:
            out["passed"] += 1
    out["time_s"] = round(out["time_s"], 1)
    return out


def run_logged(cmd: list[str], log: Path, timeout: float, env: dict | None = None) -> tuple[int | None, float]:
    """Run ``cmd`` in its own process group with its output streamed to ``log``; at ``timeout`` SIGINT its leader
    (pytest then stops its workers and writes its report), and 20 s later SIGKILL the whole group (workers, training
    runs and bench sections it started). Returns (exit status, or None when it was stopped; seconds)."""
    t0 = time.perf_counter()
    with open(log, "w") as f:
        p = subprocess.Popen(cmd, env=env, stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            code = p.wait(timeout=max(1.0, timeout))
        except subprocess.TimeoutExpired:
            code = None
            p.send_signal(signal.SIGINT)  # the leader alone: pytest-xdist's controller stops its workers and reports
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                pass
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)  # whatever it left running
        p.wait()
    return code, time.perf_counter() - t0


def run_tests(out: Path, device: str, timeout: float, workers: int) -> tuple[dict, float]:
    env = dict(os.environ, LXL_GPU_CHECK_OUT=str(out), LXL_GPU_TEST_DEVICE=device)
    cmd = [sys.executable, "-m", "pytest", str(repo_tests()), "-m", "gpu", "-q", "-p", "no:cacheprovider",
           f"--junitxml={out / 'gpu_tests.xml'}", "-rfEs"]
    if workers > 1:
        cmd += ["-n", str(workers), "--dist", "loadgroup"]
    code, seconds = run_logged(cmd, out / "gpu_tests.log", timeout, env)
    summary = junit_summary(out / "gpu_tests.xml")
    summary["timed_out"] = code is None
    ops = out / "nondeterministic_ops.json"
    summary["nondeterministic_ops"] = json.loads(ops.read_text())["ops"] if ops.is_file() else None
    return summary, seconds


def run_bench(out: Path, name: str, device: str, preset: str, timeout: float, *extra: str
              ) -> tuple[dict | None, float, str]:
    """``python -m lxl.bench`` at ``preset`` (models only) into ``<name>.json`` / ``.md``; (result, seconds, note)."""
    cmd = [sys.executable, "-m", "lxl.bench", "--preset", preset, "--device", device, "--skip", "vt,lss,ap",
           *extra, "--json", str(out / f"{name}.json"), "--md", str(out / f"{name}.md")]
    code, seconds = run_logged(cmd, out / f"{name}.log", timeout)
    lines = (out / f"{name}.log").read_text(errors="replace").strip().splitlines()
    note = ("" if code == 0 else f"did not finish within {timeout:.0f} s" if code is None
            else f"exited {code}: {lines[-1] if lines else ''}")
    res = json.loads((out / f"{name}.json").read_text()) if (out / f"{name}.json").is_file() else None
    return res, seconds, note


def merge_compiled(bench: dict | None, compiled: dict | None) -> dict | None:
    """The eager bench with the compile run's ``compiled`` rows added to its models, its goals judged again."""
    if bench is None or compiled is None:
        return bench
    for key, mod in compiled["model"].items():
        if key in bench["model"] and mod.get("compiled"):
            bench["model"][key]["compiled"] = mod["compiled"]
    bench["targets"] = targets(bench, load_thresholds(default_thresholds_path()).targets)
    return bench


def summary_markdown(s: dict) -> str:
    t, b = s["tests"], s.get("bench")
    lines = [f"# GPU check on {s['card']}", "",
             f"Generated by `make gpu-check` (`python -m lxl.bench.gpu_check`) on {s['date']}, lxl git "
             f"`{s['git']}`, torch {torch.__version__} (CUDA {torch.version.cuda}); {s['elapsed_s']:.0f} s in all "
             f"(bench {s['bench_s']:.0f} s, tests {s['tests_s']:.0f} s, compile rows {s['compile_s']:.0f} s"
             + (f": {s['compile_note']}" if s.get("compile_note") else "") + ").", "",
             f"## Tests marked gpu: {t['passed']} passed, {t['failed']} failed, {t['skipped']} skipped"
             + (f" (timed out; {t.get('unfinished', 0)} unfinished)" if t.get("timed_out") else ""), ""]
    for f in t["failures"]:
        lines.append(f"- FAILED `{f['test']}`: {f['message']}")
    if t.get("skip_reasons"):
        lines.append(f"- skipped because: {'; '.join(t['skip_reasons'])}")
    ops = t.get("nondeterministic_ops")
    if ops is not None:
        lines.append("- ops without a deterministic implementation on this device (trainer.deterministic=true): "
                     + (", ".join(f"`{o}`" for o in ops) if ops else "none: the resumed run is bit-exact"))
    lines += ["", f"## lxl-bench, {b['protocol']['preset'] if b else 'paper'} preset", ""]
    if b is None:
        lines.append(f"not run or no result: {s.get('bench_note') or 'see bench.log'}")
    else:
        lines += ["| model | precision | ms | FPS | floor ratio | first call s |", "|---|---|---:|---:|---:|---:|"]
        for key, title in (("lxl", "LXL"), ("lxl_r", "LXL-R")):
            mod = b["model"].get(key, {})
            for prec in b["protocol"]["precisions"]:
                if prec in mod:
                    r = mod[prec]
                    lines.append(f"| {title} | {prec} | {r['latency_ms']:.1f} | {r['fps']:.1f} | "
                                 f"{r['floor_ratio']:.2f} | {r['first_call_ms'] / 1e3:.1f} |")
            for prec, r in (mod.get("compiled") or {}).items():
                lines.append(f"| {title} | {prec} + torch.compile | {r['latency_ms']:.1f} | {r['fps']:.1f} | — | "
                             f"{r['first_call_ms'] / 1e3:.1f} (pays off after {r['payoff_calls']} calls) |")
        lines += ["", "| goal | measured | met |", "|---|---:|:---:|"]
        for name, r in b["targets"].items():
            lines.append(f"| {name} | {r['value']:.2f} (need {r['need']}) | {'yes' if r['met'] else 'no'} |")
        lines += ["", "The full bench report (module breakdown, floors, protocol) is `bench.md` beside this file."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m lxl.bench.gpu_check", description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=None,
                    help="a new folder for everything written (default outputs/gpu_check-<UTC time>)")
    ap.add_argument("--device", choices=("cuda", "cpu"), default="cuda",
                    help="cpu: a dry run of this command on the CPU at the smoke preset")
    ap.add_argument("--budget", type=float, default=BUDGET_S, help="seconds for the whole command")
    ap.add_argument("--workers", type=int, default=4, help="pytest workers sharing the GPU")
    ap.add_argument("--compile", default="bf16", help="precisions of the torch.compile rows (comma list; '' none)")
    ap.add_argument("--report", type=Path, default=None,
                    help="also write bench_gpu.json / .md into this folder (make gpu-check GPU_REPORT=1: reports/)")
    args = ap.parse_args(argv)
    if args.device == "cuda" and not torch.cuda.is_available():
        ap.error("--device cuda: torch sees no CUDA device (torch.cuda.is_available() is False); nothing to check")
    missing = missing_packages()
    if missing:
        ap.error(f"this Python ({sys.executable}) lacks {', '.join(missing)}: pip install them beside its CUDA torch")
    if not repo_tests().is_dir():
        ap.error(f"{repo_tests()}: the gpu tests are not there (run from a checkout of lxl)")
    stamp = datetime.now(timezone.utc)
    out = args.out or Path("outputs") / f"gpu_check-{stamp:%Y%m%dT%H%M%SZ}"
    if out.exists() and any(out.iterdir()):
        ap.error(f"--out {out}: exists and is not empty (a check writes into a new folder)")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    card = torch.cuda.get_device_name(0) if args.device == "cuda" else f"CPU (dry run): {os.cpu_count()} cores"
    print(f"gpu-check: {card}; lxl-bench, the gpu tests, the compile rows, into {out} (budget {args.budget:.0f} s)",
          flush=True)
    preset = "paper" if args.device == "cuda" else "smoke"
    bench, bench_s, note = run_bench(out, "bench", args.device, preset, args.budget * BENCH_SHARE,
                                     "--precision", "fp32,bf16")
    print(f"gpu-check: lxl-bench in {bench_s:.0f} s {note}", flush=True)
    tests_budget = args.budget * (BENCH_SHARE + TESTS_SHARE) - (time.perf_counter() - t0)
    tests, tests_s = run_tests(out, args.device, tests_budget, args.workers)
    print(f"gpu-check: tests {tests['passed']} passed, {tests['failed']} failed, {tests['skipped']} skipped "
          f"in {tests_s:.0f} s", flush=True)
    compiled, compile_s, compile_note = None, 0.0, "not asked for (--compile '')"
    left = args.budget - (time.perf_counter() - t0) - 10
    if args.compile and left < 60:
        compile_note = f"skipped: {left:.0f} s left"
    elif args.compile:
        compiled, compile_s, compile_note = run_bench(out, "bench_compile", args.device, preset, left,
                                                      "--precision", args.compile, "--compile", args.compile)
    bench = merge_compiled(bench, compiled)
    summary = {"card": card, "device": args.device, "date": f"{stamp:%Y-%m-%d %H:%M} UTC", "git": git_commit()[:7],
               "tests": tests, "tests_s": round(tests_s, 1), "bench": bench, "bench_s": round(bench_s, 1),
               "bench_note": note, "compile_s": round(compile_s, 1), "compile_note": compile_note,
               "elapsed_s": round(time.perf_counter() - t0, 1), "budget_s": args.budget}
    write_text_atomic(out / "bench_gpu.json", json.dumps(summary, indent=2, default=float))
    write_text_atomic(out / "bench_gpu.md", summary_markdown(summary))
    if args.report is not None:
        args.report.mkdir(parents=True, exist_ok=True)
        for name in ("bench_gpu.json", "bench_gpu.md"):
            write_text_atomic(args.report / name, (out / name).read_text())
    print(summary_markdown(summary))
    print(f"gpu-check: {out / 'bench_gpu.md'} ({summary['elapsed_s']:.0f} s)")
    return 0 if tests["failed"] == 0 and tests["passed"] > 0 and not tests["timed_out"] and bench else 1


if __name__ == "__main__":
    raise SystemExit(main())
