"""Our numbers equal the official tools' exactly (goldens made by ``tools/make_eval_goldens.py``).

* VoD: the devkit's ``Evaluation.evaluate`` dict and every 41-sample precision / recall / AOS curve of
  ``eval_class``, for the current HEAD (default) and the vod-tudelft 1.0.3 wheel (``legacy_vod_tudelft_103``);
* TJ4DRadSet: the curves of the released rules run through the devkit's matching.

Comparisons are ``==`` on floats: bit-identical, not approximately equal.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from lxl.data.kitti import parse_label_file
from lxl.eval import evaluate, evaluate_labels
from lxl.eval.api import list_frame_ids
from lxl.eval.core import ap_r11, ap_r40, ap_tj4d, get_thresholds

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def goldens() -> dict:
    return json.loads((DATA / "goldens.json").read_text())


def _run(name: str, protocol: str, **kw):
    curves: dict = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = evaluate(DATA / name / "gt", DATA / name / "pred", protocol, with_2d=True, curves=curves, **kw)
    return res, curves


@pytest.mark.parametrize("name", ["vod_mixed", "vod_single"])
@pytest.mark.parametrize("version", ["head", "legacy"])
def test_vod_equals_the_devkit(goldens, name, version):
    gold = goldens[name][version]
    res, curves = _run(name, "vod", legacy_vod_tudelft_103=version == "legacy")
    n_curves = 0
    for region, entries in gold["curves"].items():
        for key, ref in entries.items():
            cls, metric = key.split("/")
            c = curves[(region, cls, metric)]
            assert c.precision.tolist() == ref["precision"], (region, key)
            assert c.recall.tolist() == ref["recall"], (region, key)
            if metric == "2d":
                assert c.orientation.tolist() == ref["orientation"], (region, key)
            n_curves += 1
    assert n_curves == 18
    # The devkit's own returned dict (R11): Car_3d_all, Car_bev_all, Car_aos_all, ...
    for region, vals in gold["official"].items():
        for key, want in vals.items():
            assert res[region][key[: -len("_all")]] == want, (region, key)


def test_vod_goldens_cover_the_edge_cases(goldens):
    """The fixture really contains what it claims (so that the equality above means something)."""
    gt = {f: parse_label_file(DATA / "vod_mixed" / "gt" / f"{f}.txt") for f in list_frame_ids(DATA / "vod_mixed/gt")}
    names = {n for lab in gt.values() for n in lab.names}
    assert {"Car", "Pedestrian", "Cyclist", "rider", "Van", "Person_sitting", "DontCare"} <= names
    heights = np.concatenate([lab.bbox[:, 3] - lab.bbox[:, 1] for lab in gt.values() if len(lab)])
    assert (heights == 40.0).any() and (np.abs(heights - 40) < 1e-3).sum() >= 3
    xs = np.concatenate([lab.location[:, 0] for lab in gt.values() if len(lab)])
    assert (xs == 4.0).any() and (xs == -4.0).any()
    assert any(len(lab) == 0 for lab in gt.values())
    assert goldens["vod_mixed"]["dropped_prediction"][0] not in list_frame_ids(DATA / "vod_mixed/pred")
    head, legacy = goldens["vod_mixed"]["head"]["official"], goldens["vod_mixed"]["legacy"]["official"]
    assert head != legacy  # the +0.01 offsets change the numbers on this set
    single = goldens["vod_single"]["head"]["official"]["entire_area"]["Cyclist_3d_all"]
    assert single == 100 / 11  # the single-object quirk, as the devkit prints it


def test_vod_r40_from_the_same_curves(goldens):
    res, _ = _run("vod_mixed", "vod", recall_points=40)
    prec = goldens["vod_mixed"]["head"]["curves"]["roi"]["Pedestrian/3d"]["precision"]
    assert res["roi"]["Pedestrian_3d"] == ap_r40(np.asarray(prec))


def test_tj4d_equals_the_released_rules(goldens):
    gold = goldens["tj4d_mixed"]
    res, curves = _run("tj4d_mixed", "tj4d")
    for region, entries in gold.items():
        for key, ref in entries.items():
            cls, metric = key.split("/")
            c = curves[(region, cls, metric)]
            assert c.precision.tolist() == ref["precision"], (region, key)
            assert c.recall.tolist() == ref["recall"], (region, key)
            if metric == "2d":
                assert c.orientation.tolist() == ref["orientation"], (region, key)
            assert res[region][f"{cls}_{metric}"] == ap_tj4d(np.asarray(ref["precision"]))
    # "Overall" of the released eval.py: concat((Ped, Cyc) loose, (Car, Truck) strict).mean()
    for region in gold:
        vals = [ap_tj4d(np.asarray(gold[region][f"{c}/3d"]["precision"]))
                for c in ("Pedestrian", "Cyclist", "Car", "Truck")]
        assert res[region]["mAP_3d"] == float(np.mean(vals))


def test_in_memory_equals_folders():
    name = "vod_mixed"
    ids = list_frame_ids(DATA / name / "pred")
    gt = {f: parse_label_file(DATA / name / "gt" / f"{f}.txt") for f in list_frame_ids(DATA / name / "gt")}
    pred = {f: parse_label_file(DATA / name / "pred" / f"{f}.txt", require_score=True) for f in ids}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = evaluate(DATA / name / "gt", DATA / name / "pred", "vod", distance_bins=True)
        b = evaluate_labels(gt, pred, "vod", distance_bins=True)
    assert a == b


def test_pair_chunking_does_not_change_anything(monkeypatch):
    from lxl.eval import core

    ref, ref_curves = _run("vod_mixed", "vod")
    monkeypatch.setattr(core, "_PAIR_CHUNK", 50)  # a chunk per frame or two
    assert len(core._frame_chunks(core.ObjectSet.from_labels([], {}, {}))) == 0
    res, curves = _run("vod_mixed", "vod")
    assert res == ref
    assert all(np.array_equal(curves[k].precision, ref_curves[k].precision) for k in ref_curves)


def test_get_thresholds_equals_the_devkit(goldens):
    for case in goldens["thresholds"]:
        got = get_thresholds(np.asarray(case["scores"]), case["num_gt"])
        assert got.tolist() == case["thresholds"], case["num_gt"]


def test_ap_formulas():
    prec = np.linspace(1.0, 0.0, 41)
    assert ap_r11(prec) == sum(prec[0::4].tolist()) / 11 * 100
    assert ap_r40(np.ones(41)) == 100.0
    assert ap_tj4d(np.ones(41)) == 41 / 40 * 100  # 102.49999999999999, printed 102.5000 by TJ4D
