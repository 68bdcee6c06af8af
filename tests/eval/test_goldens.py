"""Our numbers equal the official tools' exactly (goldens made by ``tools/make_eval_goldens.py``).

* VoD: the devkit's ``Evaluation.evaluate`` dict and every 41-sample precision / recall / AOS curve of
  ``eval_class``, for the current HEAD (default) and the vod-tudelft 1.0.3 wheel (``legacy_vod_tudelft_103``);
* TJ4DRadSet: the curves of the released rules run through the devkit's matching.

Comparisons are ``==`` on floats: bit-identical, not approximately equal.
"""

from __future__ import annotations

import dataclasses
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


@pytest.mark.parametrize("name", ["vod_mixed", "vod_single", "vod_dontcare", "vod_self"])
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


def _strip_dontcare(src: Path, dst: Path) -> None:
    """Copy a label folder without its DontCare lines."""
    dst.mkdir(parents=True)
    for f in src.iterdir():
        lines = [ln for ln in f.read_text().splitlines(keepends=True) if not ln.startswith("DontCare ")]
        (dst / f.name).write_text("".join(lines))


def test_dontcare_golden_set_exercises_both_files(tmp_path):
    """vod_dontcare holds standard-form DontCare lines that change the devkit's numbers where they should
    (the 2-D metric) and nowhere else (3-D / BEV: another class), in GT and in prediction files."""
    root = DATA / "vod_dontcare"
    gt_lines = [ln for f in sorted((root / "gt").iterdir()) for ln in f.read_text().splitlines()]
    dc_gt = [ln for ln in gt_lines if ln.startswith("DontCare")]
    dc_pred = [ln for f in sorted((root / "pred").iterdir()) for ln in f.read_text().splitlines()
               if ln.startswith("DontCare")]
    standard = "DontCare -1 -1 -10 {} {} {} {} -1 -1 -1 -1000 -1000 -1000 -10"
    for ln in dc_gt + dc_pred:
        p = ln.split()
        assert " ".join(p[:15]) == standard.format(*p[4:8]) and len(p) in (15, 16), ln
    assert len(dc_gt) >= 40 and len(dc_pred) >= 15
    assert any(len(ln.split()) == 16 for ln in dc_gt) and any(len(ln.split()) == 15 for ln in dc_gt)
    assert any(f.read_text().startswith("DontCare") for f in (root / "gt").iterdir())  # a DontCare first line
    assert any(f.read_text().startswith("DontCare") for f in (root / "pred").iterdir())

    def run(gt_dir, pred_dir):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return evaluate(gt_dir, pred_dir, "vod", with_2d=True)

    full = run(root / "gt", root / "pred")
    _strip_dontcare(root / "gt", tmp_path / "gt")
    _strip_dontcare(root / "pred", tmp_path / "pred")
    no_gt_dc = run(tmp_path / "gt", root / "pred")
    no_pred_dc = run(root / "gt", tmp_path / "pred")
    for other in (no_gt_dc, no_pred_dc):
        for region in ("entire_area", "roi"):
            for key, v in full[region].items():
                if key.endswith(("_3d", "_bev")):
                    assert other[region][key] == v, (region, key)  # 3-D / BEV: DontCare is just another class
    # GT regions forgive 2-D false positives (AP up); DontCare predictions change the 2-D matching
    assert all(full[r]["mAP_2d"] > no_gt_dc[r]["mAP_2d"] for r in ("entire_area", "roi"))
    assert any(full[r][k] != no_pred_dc[r][k] for r in ("entire_area", "roi") for k in full[r] if k.endswith("_2d"))


def test_ground_truth_against_itself_is_100_with_the_exact_iou(goldens):
    """vod_self: every ground-truth object copied into the predictions. The official (float32) IoU misses
    many copies (the devkit's numbers, checked bit for bit above); the exact IoU gives 100 for every class."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = evaluate(DATA / "vod_self" / "gt", DATA / "vod_self" / "pred", "vod", iou="exact")
    official = goldens["vod_self"]["head"]["official"]
    for region in ("entire_area", "roi"):
        assert all(n >= 40 for n in res["meta"]["num_valid_gt"][region].values())  # no low-count quirk
        for cls in ("Car", "Pedestrian", "Cyclist"):
            for metric in ("3d", "bev"):
                assert res[region][f"{cls}_{metric}_exact"] == 100.0, (region, cls, metric)
                assert res[region][f"{cls}_{metric}"] == official[region][f"{cls}_{metric}_all"]
        assert res[region]["mAP_3d_exact"] == 100.0 and res[region]["mAP_bev_exact"] == 100.0
    # the quirk, as the devkit prints it: Car (IoU > 0.5 needed) almost never matches its own copy
    assert official["entire_area"]["Car_3d_all"] < 1.0
    assert 20.0 < official["entire_area"]["Pedestrian_3d_all"] < 50.0
    assert res["meta"]["iou"] == "exact"
    # the legacy wheel's +0.01 on rotation_y happens to hide the quirk on this set
    assert goldens["vod_self"]["legacy"]["official"]["entire_area"]["Car_3d_all"] == 100.0


def test_near_pairs_are_exactly_the_circle_test_pairs():
    """The z-window candidate search finds exactly the pairs the all-pairs circle test keeps."""
    from lxl.eval import core
    from lxl.eval.speed import make_vod_like_set

    gt, pred = make_vod_like_set(n_frames=40, n_gt=15, n_dets=30, seed=4)
    fid = sorted(gt)[3]  # a huge box and a DontCare-sized one in one frame
    lab = pred[fid]
    dims = lab.dims_hwl.copy()
    dims[0] = [3.0, 80.0, 120.0]
    dims[1] = [-1.0, -1.0, -1.0]
    pred[fid] = dataclasses.replace(lab, dims_hwl=dims)
    objs = core.ObjectSet.from_labels(sorted(pred), gt, pred)

    def brute(o, frames):
        pdt, pgt = core.frame_pairs(o, frames)
        gc, gr, gs = core._reach(o.gt_cam)
        dc, dr, ds = core._reach(o.dt_cam)
        dx, dz = gc[pgt, 0] - dc[pdt, 0], gc[pgt, 1] - dc[pdt, 1]
        lim = gr[pgt] + dr[pdt] + 1e-3 + 1e-5 * (gs[pgt] + ds[pdt])
        keep = ~(dx * dx + dz * dz > lim * lim)
        return set(zip(pdt[keep].tolist(), pgt[keep].tolist()))

    for frames in (range(0, 40), range(5, 9), range(3, 4)):
        dt, gt_i = core.near_pairs(objs, frames, objs.gt_cam, objs.dt_cam)
        got = list(zip(dt.tolist(), gt_i.tolist()))
        assert len(got) == len(set(got)) and set(got) == brute(objs, frames)
    assert len(brute(objs, range(0, 40))) > 500
    # a non-finite box (in-memory labels are not checked): every pair of its frame is tested, as before
    loc = pred[fid].location.copy()
    loc[2, 0] = np.nan
    pred[fid] = dataclasses.replace(pred[fid], location=loc)
    objs = core.ObjectSet.from_labels(sorted(pred), gt, pred)
    dt, gt_i = core.near_pairs(objs, range(0, 40), objs.gt_cam, objs.dt_cam)
    assert set(zip(dt.tolist(), gt_i.tolist())) == brute(objs, range(0, 40))
