"""``lxl.eval.bootstrap``: the AP of a multiset of frames from the precomputed per-frame matching equals, bit for
bit, the official evaluator run on the resampled frames (each copy of a frame a new frame id)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from lxl.bench.bootstrap import synthetic_ground_truth, synthetic_run
from lxl.data.kitti import KittiLabels, parse_label_file
from lxl.eval import evaluate_labels
from lxl.eval.api import list_frame_ids
from lxl.eval.bootstrap import ap_from_precision, match_tables, threshold_positions
from lxl.eval.core import AP_FUNCTIONS, get_thresholds
from lxl.eval.protocols import distance_regions

DATA = Path(__file__).parent / "data"


def _folder(name: str):
    gt = {f: parse_label_file(DATA / name / "gt" / f"{f}.txt") for f in list_frame_ids(DATA / name / "gt")}
    pred = {f: parse_label_file(DATA / name / "pred" / f"{f}.txt", require_score=True)
            for f in list_frame_ids(DATA / name / "pred")}
    return gt, pred


def _synthetic(protocol: str):
    gt, _ = synthetic_ground_truth(40, 7, protocol)
    return gt, synthetic_run(gt, 8, protocol, jitter=0.15)


def _official(gt, pred, frame_ids, draw, protocol, **kw):
    """The evaluator on the resample ``draw`` (indices into ``frame_ids``), every copy a new frame id."""
    g = {f"{i:06d}": gt[frame_ids[j]] for i, j in enumerate(draw)}
    p = {f"{i:06d}": pred[frame_ids[j]] for i, j in enumerate(draw)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return evaluate_labels(g, p, protocol, **kw)


def _draws(n_frames: int, seed: int, k: int = 6) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    draws = [np.arange(n_frames)]  # the evaluated set itself
    draws += [rng.integers(0, n_frames, n_frames) for _ in range(k)]  # bootstrap resamples: repeats, gaps
    draws.append(np.repeat(rng.integers(0, n_frames, 3), 4))  # few frames, each four times
    return draws


def _assert_equal(ours: dict, official: dict, b: int, regions) -> int:
    n = 0
    for region in regions:
        for key, values in ours[region].items():
            want, got = official[region][key], values[b]
            assert got == want or (want != want and got != got), (region, key, b, got, want)
            n += 1
    return n


CASES = [("vod_mixed", "vod"), ("vod_dontcare", "vod"), ("vod_self", "vod"), ("tj4d_mixed", "tj4d"),
         ("synthetic", "vod"), ("synthetic", "tj4d")]


@pytest.mark.parametrize(("name", "protocol"), CASES)
def test_resampled_ap_equals_the_official_evaluator(name, protocol):
    gt, pred = _synthetic(protocol) if name == "synthetic" else _folder(name)
    tables = match_tables(gt, pred, protocol, metrics=("3d", "bev"))
    assert set(tables.regions) == ({"entire_area", "roi"} if protocol == "vod" else
                                   {"within_50m", "within_70m", "all"})
    ids = tables.frame_ids
    draws = _draws(len(ids), seed=len(ids))
    counts = np.stack([np.bincount(d, minlength=len(ids)) for d in draws])
    assert (counts > 1).any() and (counts == 0).any()
    ours = tables.ap(counts)
    checked = 0
    for b, draw in enumerate(draws):
        checked += _assert_equal(ours, _official(gt, pred, ids, draw, protocol), b, tables.regions)
    assert checked == len(draws) * len(tables.regions) * (len(tables.classes) + 1) * 2
    # the sets are not trivial: some AP strictly between 0 and 100 that changes between resamples
    m = ours[tables.regions[0]]["mAP_3d"]
    assert 0 < m[0] < 100 and len(set(m.tolist())) > 2


def test_distance_bins_exact_iou_and_r40():
    """Other regions, the exact IoU and another AP formula go through the same tables."""
    gt, pred = _synthetic("vod")
    regions = ["entire_area", *distance_regions((0.0, 25.0, 50.0))]
    tables = match_tables(gt, pred, "vod", regions=regions, metrics=("3d_exact", "3d"), recall_points=40)
    ids = tables.frame_ids
    draws = _draws(len(ids), seed=3, k=3)
    ours = tables.ap(np.stack([np.bincount(d, minlength=len(ids)) for d in draws]))
    for b, draw in enumerate(draws):
        off = _official(gt, pred, ids, draw, "vod", iou="exact", recall_points=40, distance_bins=[0, 25, 50])
        _assert_equal(ours, off, b, tables.regions)


def test_clusters_are_the_sum_of_their_frames():
    gt, pred = _synthetic("tj4d")
    tables = match_tables(gt, pred, "tj4d")
    ids = tables.frame_ids
    groups = [str(i // 7) for i in range(len(ids))]  # 6 clusters, the last one shorter
    grouped = tables.grouped(groups)
    assert grouped.unit_names == tuple(str(i) for i in range(6))
    rng = np.random.default_rng(1)
    cluster_counts = rng.integers(0, 4, (5, 6))
    frame_counts = cluster_counts[:, [int(g) for g in groups]]
    a, b = grouped.ap(cluster_counts), tables.ap(frame_counts)
    for region in tables.regions:
        for key in a[region]:
            np.testing.assert_array_equal(a[region][key], b[region][key])


def test_no_true_positive_and_no_ground_truth():
    gt, pred = _folder("vod_single")
    empty = {f: KittiLabels.empty(with_score=True) for f in pred}
    tables = match_tables(gt, empty, "vod")
    ids = tables.frame_ids
    counts = np.array([[1] * len(ids), [2] + [0] * (len(ids) - 1)])
    ours = tables.ap(counts)
    for b, draw in enumerate([np.arange(len(ids)), np.array([0, 0])]):
        _assert_equal(ours, _official(gt, empty, ids, draw, "vod"), b, tables.regions)


def test_threshold_positions_are_the_devkits():
    """Positions of ``get_thresholds`` (the literal devkit loop) on distinct scores, for many set sizes."""
    rng = np.random.default_rng(0)
    sizes = [(g, n) for g in (1, 2, 3, 7, 39, 40, 41, 42, 80, 81, 123, 400) for n in {0, 1, 2, g // 2, g - 1, g}
             if 0 <= n <= g]
    sizes += [(int(g), int(rng.integers(0, g + 1))) for g in rng.integers(1, 2000, 40)]
    num_gt = np.array([g for g, _ in sizes])
    n_scores = np.array([n for _, n in sizes])
    pos = threshold_positions(num_gt, n_scores)
    for (g, n), row in zip(sizes, pos):
        scores = np.arange(n, 0, -1, dtype=np.float64)  # descending, distinct: value n - i at position i
        want = n - get_thresholds(scores, g)
        assert row[row >= 0].tolist() == want.astype(int).tolist(), (g, n)


def test_ap_formulas_are_the_devkits():
    rng = np.random.default_rng(0)
    prec = np.maximum.accumulate(rng.random((20, 41))[:, ::-1], axis=1)[:, ::-1]
    prec[3, 30:] = 0.0
    for name, fn in AP_FUNCTIONS.items():
        assert ap_from_precision(prec, name).tolist() == [fn(p) for p in prec], name


def test_unsupported_metric_and_region_are_clear_errors():
    gt, pred = _folder("vod_single")
    with pytest.raises(ValueError, match=r"metrics: expected some of \['3d', 'bev'"):
        match_tables(gt, pred, "vod", metrics=("2d",))
    with pytest.raises(ValueError, match="region 'within_70m': expected one of"):
        match_tables(gt, pred, "vod", regions=["within_70m"])
