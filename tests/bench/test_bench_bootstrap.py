"""``lxl.bench.bootstrap``: the timing of ``lxl-report``'s paired bootstrap (a small table here), its markdown
section and the ``lxl-bench --bootstrap`` wiring."""

import json

import pytest

import lxl.bench.cli as bench_cli
from lxl.bench.bootstrap import BOOTSTRAP_UNITS, bench_bootstrap, synthetic_table
from lxl.bench.render import bootstrap_markdown


@pytest.fixture(scope="module")
def small():
    return {u: bench_bootstrap(rows=3, seeds=2, frames=40, resamples=100, repeats=2, unit=u) for u in BOOTSTRAP_UNITS}


def test_the_timing_covers_the_whole_table(small):
    for unit, r in small.items():
        assert r["unit"] == unit and r["runs"] == 6 and r["frames"] == 40 and r["resamples"] == 100
        assert r["differences"] == 2 * 2 * 2  # (3 rows - the reference) x 2 references x 2 regions
        assert r["regions"] == ["entire_area", "roi"] and r["repeats"] == 2
        assert 0 < r["seconds_min"] <= r["seconds_median"] <= r["seconds_max"]
        assert r["matching_seconds"] > 0 and r["resampling_seconds"] > 0
    assert small["sequence"]["clusters"] == 2 and small["frame"]["clusters"] == 40  # 20 frames a sequence


def test_the_synthetic_runs_look_trained():
    gt, seq, runs = synthetic_table(2, 1, 20)
    assert len(runs) == 2 and len(set(seq.values())) == 1
    names = {n for lab in gt.values() for n in lab.names}
    assert {"Car", "Pedestrian", "Cyclist", "rider"} <= names
    pred = runs[("row0", 0)]
    per_frame = [len(p) for p in pred.values()]
    assert min(per_frame) > 20 and all(p.score is not None and ((p.score >= 0.1) & (p.score <= 1)).all()
                                       for p in pred.values())


def test_the_markdown_section(small):
    lines = bootstrap_markdown(small)
    text = "\n".join(lines)
    assert text.startswith("Bootstrap of `lxl-report`") and "3 rows x 2 seeds = 6 runs" in text
    for unit, r in small.items():
        row = next(line for line in lines if line.startswith(f"| {unit} | "))
        assert f"| {r['clusters']} | {r['seconds_median']:.1f} |" in row


def test_lxl_bench_bootstrap_option(tmp_path, monkeypatch):
    """``--bootstrap`` runs the section (here in-process, small, without the other sections) into the JSON and the
    markdown."""
    calls = []

    def small_bench(**kw):
        calls.append(kw)
        return bench_bootstrap(rows=2, seeds=1, frames=40, resamples=50, **kw)

    machine = {"cpu_model": "test", "threads": 1, "torch_version": "x", "device": "cpu", "matmul_gflops": 1.0,
               "conv_gflops": 1.0, "load_avg_start": [0.0, 0.0, 0.0]}
    monkeypatch.setattr(bench_cli, "run_subprocess", lambda fn, kwargs, **_: fn(**kwargs))
    monkeypatch.setattr(bench_cli, "machine_info", lambda **_: dict(machine))
    monkeypatch.setattr(bench_cli, "bench_bootstrap", small_bench)
    out, md = tmp_path / "b.json", tmp_path / "b.md"
    assert bench_cli.main(["--bootstrap", "--quick", "--skip", "vt,lss,model,ap", "--precision", "fp32",
                           "--json", str(out), "--md", str(md)]) == 0
    assert calls == [{"repeats": 1, "unit": u} for u in BOOTSTRAP_UNITS]
    res = json.loads(out.read_text())
    assert set(res["bootstrap"]) == set(BOOTSTRAP_UNITS) and res["bootstrap"]["frame"]["clusters"] == 40
    assert "Bootstrap of `lxl-report`" in md.read_text() and "| sequence | 2 |" in md.read_text()
