"""The main pipeline at the smoke preset: sweep file -> Hydra multirun (joblib) -> MLflow -> report; re-running
skips what finished."""

import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from lxl.harness.sweep import main as sweep_main
from lxl.harness.sweep_file import load_sweep
from lxl.track.mlflow import runs_of_experiment

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable


@pytest.mark.parametrize("name", ["ablation", "vod_main", "tj4d_main"])
def test_sweep_files_are_complete(name):
    spec = load_sweep(ROOT / "sweeps" / f"{name}.yaml")
    assert {"paper", "small", "smoke"} <= set(spec.presets)
    rows = [r.key for r in spec.table.rows]
    axis_values = list(spec.axes[spec.table.row_key])
    assert rows == axis_values  # one table row per value of the row axis
    for r in spec.table.rows:
        if r.paper:
            for region in spec.table.regions:
                assert len(r.paper[region]) == len(spec.table.metrics)


def test_dry_run_prints_the_multirun(capsys):
    assert sweep_main([str(ROOT / "sweeps" / "ablation.yaml"), "--preset", "small", "--seeds", "2",
                       "--launcher", "joblib", "--output", "/tmp/x", "--dry-run"]) == 0
    cmd = capsys.readouterr().out
    assert "-m lxl.harness.train -m experiment=small" in cmd
    assert "view_transform=lss_splat,sampling,depth_supervised,crn_occupancy,lxl_occupancy,depth_sampling" in cmd
    assert "seed=0,1 " in cmd and "hydra/launcher=joblib" in cmd and "tracking.sweep=ablation" in cmd
    assert "paths.output_dir=/tmp/x/runs " in cmd and "paths.root" not in cmd  # jobs in runs/, the shared store


def test_bad_sweep_file(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nmlflow_experiment: x\npresets: {p: {experiment: smoke}}\nseeds: [0]\ntable: {}\n")
    assert sweep_main([str(bad)]) == 2
    assert "field 'axes': expected it in the sweep file" in capsys.readouterr().err


@pytest.mark.slow
def test_smoke_pipeline_end_to_end(tmp_path, smoke_data, lxl_env):
    out = tmp_path / "ablation"
    root = tmp_path / "outputs"  # paths.root: the store every command shares (default ./outputs/mlflow.db)
    cmd = [PY, "-m", "lxl.harness.sweep", str(ROOT / "sweeps" / "ablation.yaml"), "--preset", "smoke", "--seeds", "1",
           "--launcher", "joblib", "--jobs", "2", "--output", str(out), f"paths.data_dir={smoke_data}",
           f"paths.root={root}"]
    p = subprocess.run(cmd, env=lxl_env, capture_output=True, text=True, timeout=1200)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "runs by status: {'FINISHED': 6};" in p.stdout  # the six children, not the parent
    assert (root / "mlflow.db").is_file() and (out / "runs").is_dir()  # the shared store; the jobs under --output
    assert not (out / "mlflow.db").exists()
    uri = f"sqlite:///{root}/mlflow.db"
    runs = runs_of_experiment(uri, "ablation")
    children = [r for r in runs if "sweep_parent" not in r.data.tags]
    parents = [r for r in runs if "sweep_parent" in r.data.tags]
    assert len(parents) == 1 and parents[0].info.status == "FINISHED"
    assert sorted(r.data.params["view_transform"] for r in children) == sorted(
        ["lss_splat", "sampling", "depth_supervised", "crn_occupancy", "lxl_occupancy", "depth_sampling"])
    assert all(r.info.status == "FINISHED" for r in children)
    assert all(r.data.tags["mlflow.parentRunId"] == parents[0].info.run_id for r in children)
    assert "entire_area mAP_3d: " in p.stdout  # the VoD headline number of each run
    # the report command it prints works as printed: the runs' preset, the report in the sweep's output folder
    hint = next(line for line in p.stdout.splitlines() if line.startswith("lxl-sweep: report: lxl-report "))
    args = shlex.split(hint.removeprefix("lxl-sweep: report: "))
    assert args[1:4] == [str(ROOT / "sweeps" / "ablation.yaml"), "--preset", "smoke"]
    assert "--output" in args and args[-2] == "--report" and args[args.index("--tracking-uri") + 1] == uri
    p = subprocess.run([PY, "-m", "lxl.report.cli", *args[1:]], env=lxl_env, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    report = out / "ablation.md"
    text = report.read_text()
    assert "Rows without a finished run" not in text and "runs per row: `lss_splat` 1" in text
    assert "- **Preset**: `smoke` (experiment `smoke`" in text and str(tmp_path) not in text
    assert (out / "ablation.png").exists()
    # re-running the sweep skips every finished run
    p = subprocess.run(cmd, env=lxl_env, capture_output=True, text=True, timeout=1200)
    assert p.returncode == 0
    assert len([r for r in runs_of_experiment(uri, "ablation") if "sweep_parent" not in r.data.tags]) == 6
    assert (p.stdout + p.stderr).count("skipping: run") == 6


@pytest.mark.parametrize("launcher", ["joblib", "submitit_slurm"])
def test_launchers_compose(launcher, tmp_path, lxl_env):
    p = subprocess.run([PY, "-m", "lxl.harness.train", "experiment=smoke", f"paths.output_dir={tmp_path}",
                        f"hydra/launcher={launcher}", "--cfg", "hydra"], env=lxl_env, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    target = {"joblib": "hydra_plugins.hydra_joblib_launcher",
              "submitit_slurm": "hydra_plugins.hydra_submitit_launcher"}
    assert target[launcher] in p.stdout and f"hydra/launcher: {launcher}" in p.stdout


@pytest.mark.slow
def test_tj4d_main_end_to_end_at_the_smoke_preset(tmp_path, lxl_env):
    """The TJ4DRadSet table (LXL-R vs LXL) from the sweep file to the report: every job trains, validates with the
    TJ4D protocol (no entire_area region) and the report shows the within-70 m numbers."""
    out, root = tmp_path / "tj4d_main", tmp_path / "outputs"
    cmd = [PY, "-m", "lxl.harness.sweep", str(ROOT / "sweeps" / "tj4d_main.yaml"), "--preset", "smoke", "--seeds", "1",
           "--launcher", "joblib", "--jobs", "2", "--output", str(out), f"paths.data_dir={tmp_path}/data",
           f"paths.root={root}", "dataset.synth.image_size=[320,240]"]
    p = subprocess.run(cmd, env=lxl_env, capture_output=True, text=True, timeout=1200)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "runs by status: {'FINISHED': 2};" in p.stdout and "within_70m mAP_3d: " in p.stdout
    runs = [r for r in runs_of_experiment(f"sqlite:///{root}/mlflow.db", "tj4d_main")
            if "sweep_parent" not in r.data.tags]
    assert sorted(r.data.params["model.name"] for r in runs) == ["lxl", "lxl_r"]
    assert all("final/within_70m/Truck_3d" in r.data.metrics and "final/entire_area/mAP_3d" not in r.data.metrics
               for r in runs)
    hint = next(line for line in p.stdout.splitlines() if line.startswith("lxl-sweep: report: lxl-report "))
    args = shlex.split(hint.removeprefix("lxl-sweep: report: "))
    p = subprocess.run([PY, "-m", "lxl.report.cli", *args[1:]], env=lxl_env, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    text = (out / "tj4d_main.md").read_text()
    assert "within 70 m" in text and "LXL-R" in text and "preset `smoke`" in text.replace("**Preset**: ", "preset ")
    assert str(tmp_path) not in text
