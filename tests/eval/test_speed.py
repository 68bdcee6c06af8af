"""The VoD-sized benchmark set evaluates (the speed itself is measured by ``python -m lxl.eval.bench``)."""

from __future__ import annotations

import pytest

from lxl.eval import evaluate_labels
from lxl.eval.bench import main as bench_main
from lxl.eval.bench import make_vod_like_set


@pytest.mark.slow
def test_vod_sized_set_evaluates():
    gt, pred = make_vod_like_set(n_frames=1296, n_gt=20, n_dets=50, seed=1)
    assert sum(len(v) for v in pred.values()) > 1296 * 45
    res = evaluate_labels(gt, pred, "vod")
    assert 0.0 < res["entire_area"]["mAP_3d"] < 100.0 and 0.0 < res["roi"]["mAP_bev"] < 100.0


def test_bench_entry_point_runs(capsys):
    assert bench_main(["--frames", "20", "--repeat", "1", "--disk"]) == 0
    assert "median" in capsys.readouterr().out
