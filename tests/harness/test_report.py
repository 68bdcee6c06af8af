"""lxl-report on fake MLflow runs: aggregation over seeds, the paper's numbers and differences, layout."""

from pathlib import Path

import pytest

from lxl.report.cli import main as report_main
from lxl.track.mlflow import Tracker

SWEEP = Path(__file__).resolve().parents[2] / "sweeps" / "ablation.yaml"


def _fake_run(tracker, vt, seed, eaa_car, roi_map, status="FINISHED", extra=None):
    tracker.start(f"{vt}-{seed}", tags={"sweep": "ablation", "git_commit": "abc123"})
    tracker.log_params({"view_transform": vt, "seed": seed, "dataset.kind": "vod", "dataset.synth.frames": 300,
                        "dataset.synth.seed": 0, "dataset.synth.image_size": "[1936, 1216]",
                        "dataset.image_scale": 0.25, "dataset.val_split": "val"})
    m = {"final/entire_area/Car_3d": eaa_car, "final/entire_area/Pedestrian_3d": 10.0,
         "final/entire_area/Cyclist_3d": 20.0, "final/entire_area/mAP_3d": (eaa_car + 30.0) / 3,
         "final/roi/Car_3d": 40.0, "final/roi/Pedestrian_3d": 30.0, "final/roi/Cyclist_3d": 50.0,
         "final/roi/mAP_3d": roi_map}
    m.update(extra or {})
    tracker.log_metrics(m)
    tracker.finish(status)


@pytest.fixture()
def store(tmp_path):
    out = tmp_path / "sweep"
    t = Tracker(f"sqlite:///{out}/mlflow.db", "ablation", f"file://{out}/mlartifacts")
    _fake_run(t, "lss_splat", 0, 10.0, 40.0, extra={"final/dist_0_25/mAP_3d": 5.0, "final/dist_0_25/mAP_bev": 6.0})
    _fake_run(t, "lss_splat", 1, 12.0, 42.0, extra={"final/dist_0_25/mAP_3d": 7.0, "final/dist_0_25/mAP_bev": 8.0})
    _fake_run(t, "sampling", 0, 20.0, 50.0)
    _fake_run(t, "crn_occupancy", 0, 99.0, 99.0, status="FAILED")  # failed runs are not reported
    return out


def test_report_table(store, tmp_path):
    report = tmp_path / "reports" / "ablation.md"
    assert report_main([str(SWEEP), "--output", str(store), "--report", str(report), "--preset", "small"]) == 0
    text = report.read_text()
    assert (tmp_path / "reports" / "ablation.png").stat().st_size > 1000
    lines = text.splitlines()
    row = next(line for line in lines if line.startswith("| Splatting | None |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    # EAA: Car mean 11 +- 1.41 over 2 seeds; paper 38.05; delta -27.05
    assert cells[2:5] == ["11.00 ± 1.41", "38.05", "-27.05"]
    # EAA mAP = mean((10+30)/3, (12+30)/3) = 13.67
    assert cells[11] == "13.67 ± 0.47" and cells[12] == "50.39" and cells[13] == "-36.72"
    s = next(line for line in lines if line.startswith("| Sampling | None |"))
    assert "| 20.00 | 42.63 | -22.63 |" in s  # one seed: no +-
    crn = next(line for line in lines if line.startswith("| Sampling | 3D Occupancy Grids (CRN) |"))
    assert crn.count("—") == 8  # no finished run: ours and delta empty, paper kept
    assert "Rows without a finished run: `depth_supervised`, `crn_occupancy`, `lxl_occupancy`, `depth_sampling`" in text
    assert "**Seeds**: 2 (0, 1)" in text and "`lss_splat` 2" in text and "synthetic VoD layout (300 frames" in text
    assert "### AP in the Region of Interest (%)" in text
    # the distance breakdown the runs logged gets its own table
    assert "### Object distance (this run's dataset)" in text
    dist = next(line for line in lines if line.startswith("| Splatting | None |") and "6.00" in line)
    assert "6.00 ± 1.41" in dist and "7.00 ± 1.41" in dist


def test_report_without_runs_is_a_clear_error(tmp_path, capsys):
    assert report_main([str(SWEEP), "--output", str(tmp_path / "none")]) == 2
    assert "no MLflow store" in capsys.readouterr().err
