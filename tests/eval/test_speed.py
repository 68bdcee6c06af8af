"""The VoD-sized benchmark set evaluates (the speed itself is measured by ``python -m lxl.eval.speed``)."""

from __future__ import annotations

import pytest

from lxl.eval import evaluate_labels
from lxl.eval.speed import main as bench_main
from lxl.eval.speed import make_vod_like_set


@pytest.mark.slow
def test_vod_sized_set_evaluates():
    gt, pred = make_vod_like_set(n_frames=1296, n_gt=20, n_dets=50, seed=1)
    assert sum(len(v) for v in pred.values()) > 1296 * 45
    res = evaluate_labels(gt, pred, "vod")
    assert 0.0 < res["entire_area"]["mAP_3d"] < 100.0 and 0.0 < res["roi"]["mAP_bev"] < 100.0


def test_bench_times_the_whole_cli_process(capsys):
    """``--disk`` runs ``python -m lxl.eval.cli`` as a process ``--repeat`` times; its numbers are the API's."""
    assert bench_main(["--frames", "20", "--repeat", "2", "--disk"]) == 0
    out = capsys.readouterr().out
    assert "lxl-kitti-eval, whole process (python -m lxl.eval.cli): runs" in out and "median of 2" in out
    gt, pred = make_vod_like_set(n_frames=20)
    res = evaluate_labels(gt, pred, "vod")
    assert f"entire_area mAP_3d {res['entire_area']['mAP_3d']:.2f}, roi mAP_3d {res['roi']['mAP_3d']:.2f}" in out
    assert bench_main(["--frames", "5", "--repeat", "1"]) == 0
    assert "evaluate_labels (in memory)" in capsys.readouterr().out
