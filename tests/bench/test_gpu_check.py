"""``make gpu-check`` (lxl.bench.gpu_check) where no GPU is: its usage errors are one line, the JUnit summary
counts what pytest wrote, and the summary names the card, every failure, the ops without a deterministic
implementation and each goal; the exit status follows the tests."""

import json
import time
from pathlib import Path

import pytest
import torch

from lxl.bench import gpu_check

JUNIT = """<?xml version="1.0" encoding="utf-8"?><testsuites><testsuite name="pytest" tests="4">
<testcase classname="tests.gpu.test_lifts_cuda" name="test_a[sampling]" time="1.5"/>
<testcase classname="tests.gpu.test_lifts_cuda" name="test_a[oft]" time="2.0">
  <failure message="AssertionError: {'loss': 0.3}&#10;second line">trace</failure></testcase>
<testcase classname="tests.gpu.test_train_cuda" name="test_b[fp16]" time="0.1">
  <skipped type="pytest.skip" message="fp16 autocast is a CUDA precision"/></testcase>
<testcase classname="tests.gpu.test_train_cuda" name="test_c" time="0.4"><error message="fixture broke"/></testcase>
<testcase time="0.000" />
</testsuite></testsuites>"""


def test_the_junit_summary_counts_passes_failures_errors_skips_and_the_unfinished(tmp_path):
    """The last testcase is what pytest-xdist writes for a test still running when the run is stopped."""
    (tmp_path / "j.xml").write_text(JUNIT)
    s = gpu_check.junit_summary(tmp_path / "j.xml")
    assert (s["tests"], s["passed"], s["failed"], s["skipped"], s["unfinished"]) == (4, 1, 2, 1, 1)
    assert s["failures"][0] == {"test": "tests.gpu.test_lifts_cuda::test_a[oft]", "message": "AssertionError: "
                                "{'loss': 0.3}"}
    assert s["skip_reasons"] == ["fp16 autocast is a CUDA precision"] and s["time_s"] == 4.0
    assert gpu_check.junit_summary(tmp_path / "none.xml")["tests"] == 0


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message of a machine without CUDA")
def test_without_cuda_the_check_says_so_in_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        gpu_check.main(["--out", str(tmp_path / "o")])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--device cuda: torch sees no CUDA device" in err
    assert not (tmp_path / "o").exists()


def test_it_writes_only_into_a_new_folder(tmp_path, capsys):
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "bench_gpu.json").write_text("{}")
    with pytest.raises(SystemExit) as e:
        gpu_check.main(["--out", str(tmp_path / "o"), "--device", "cpu"])
    assert e.value.code == 2 and "exists and is not empty" in capsys.readouterr().err
    assert (tmp_path / "o" / "bench_gpu.json").read_text() == "{}"


def _bench(fps_lxl, with_compiled=False):
    row = {"latency_ms": 1e3 / fps_lxl, "fps": fps_lxl, "floor_ratio": 3.0, "first_call_ms": 900.0}
    compiled = {"bf16": {"latency_ms": 20.0, "fps": 50.0, "first_call_ms": 60e3, "payoff_calls": 4000}}
    return {"protocol": {"precisions": ["fp32", "bf16"], "device": "cuda", "preset": "paper"},
            "machine": {"device": "X"}, "view_transform": {}, "lss_pooling": {"speedup": float("nan")},
            "model": {"lxl": {"fp32": row, "bf16": row, **({"compiled": compiled} if with_compiled else {})},
                      "lxl_r": {"fp32": row}},
            "targets": {}}


@pytest.mark.parametrize("failed", [0, 1])
def test_the_summary_and_the_exit_status(tmp_path, monkeypatch, failed):
    tests = {"tests": 3, "passed": 3 - failed, "failed": failed, "skipped": 0, "timed_out": False,
             "failures": [{"test": "t::x", "message": "boom"}] * failed, "skip_reasons": [],
             "nondeterministic_ops": ["grid_sampler_2d_backward_cuda"]}
    monkeypatch.setattr(gpu_check, "run_tests", lambda *a: (tests, 12.0))
    runs = []

    def fake_bench(out, name, *a):  # the eager run, then the compile run (whose compiled rows are merged in)
        runs.append(name)
        return _bench(10.0, with_compiled=name == "bench_compile"), 30.0, ""

    monkeypatch.setattr(gpu_check, "run_bench", fake_bench)
    code = gpu_check.main(["--out", str(tmp_path / "o"), "--device", "cpu", "--report", str(tmp_path / "r")])
    assert code == (1 if failed else 0) and runs == ["bench", "bench_compile"]
    md = (tmp_path / "o" / "bench_gpu.md").read_text()
    assert md.startswith("# GPU check on CPU (dry run)")
    assert f"{3 - failed} passed, {failed} failed" in md and ("FAILED `t::x`: boom" in md) == bool(failed)
    assert "`grid_sampler_2d_backward_cuda`" in md
    assert "| LXL | bf16 + torch.compile | 20.0 | 50.0 |" in md and "| LXL-R | fp32 | 100.0 | 10.0 |" in md
    # the goals judged again with the compiled rows: LXL's best is the compiled bf16 row, LXL-R's 10 FPS misses
    assert "| LXL paper preset FPS on X (best: bf16 + torch.compile) | 50.00 (need >= 30.0) | yes |" in md
    assert "| LXL-R paper preset FPS on X (best: fp32) | 10.00 (need >= 200.0) | no |" in md
    summary = json.loads((tmp_path / "o" / "bench_gpu.json").read_text())
    assert summary["tests"]["failed"] == failed and summary["bench"]["model"]["lxl"]["fp32"]["fps"] == 10.0
    assert (tmp_path / "r" / "bench_gpu.md").read_text() == md  # --report: the copy for reports/


def test_a_step_past_its_deadline_is_stopped_with_everything_it_started(tmp_path):
    pidfile = tmp_path / "pid"
    code, seconds = gpu_check.run_logged(["sh", "-c", f"sleep 300 & echo $! > {pidfile}; echo started; wait"],
                                         tmp_path / "log", timeout=2)
    assert code is None and seconds < 60
    assert (tmp_path / "log").read_text().strip() == "started"  # the output up to the stop is kept
    child = int(pidfile.read_text())
    status = Path(f"/proc/{child}/status")
    for _ in range(50):  # the orphaned sleep, killed with its group, is reaped by init
        if not status.exists() or "State:\tZ" in status.read_text():
            break
        time.sleep(0.1)
    assert not status.exists() or "State:\tZ" in status.read_text()
    assert gpu_check.run_logged(["sh", "-c", "exit 3"], tmp_path / "log2", timeout=30)[0] == 3
