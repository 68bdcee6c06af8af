"""The statistics of ``lxl-report``: the cells' t-interval (against scipy), the paired cluster bootstrap of row
differences (whole sequences resampled; each resample's AP the official evaluator's; known answers on constructed
runs), the JSON beside the markdown (its schema, every number of the markdown in it), the figure's whiskers, the
image-encoder provenance and the one-line errors."""

from __future__ import annotations

import json
import re
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from lxl.bench.bootstrap import synthetic_ground_truth, synthetic_run
from lxl.data.kitti import KittiLabels, format_label_line, parse_label_file
from lxl.eval import evaluate_labels, flatten
from lxl.harness.sweep_file import load_sweep
from lxl.report import stats as rstats
from lxl.report.cli import check_one_run_per_seed
from lxl.report.cli import main as _report_main
from lxl.report.runs import ReportError
from lxl.report.tables import RunRecord
from lxl.report.vis import bar_data
from lxl.track.mlflow import Tracker

ROOT = Path(__file__).resolve().parents[2]
SWEEP = ROOT / "sweeps" / "ablation.yaml"
SEEDS = (0, 1)
FRAMES, PER_SEQUENCE = 40, 10
CLASSES = ("Car", "Pedestrian", "Cyclist")


def report_main(argv, out: Path):
    return _report_main(list(argv) + ["--tracking-uri", f"sqlite:///{out}/mlflow.db"])


# --- the t-interval of a cell ---------------------------------------------------------------------------------------
def test_t_interval_is_scipys():
    vals = [12.5, 14.0, 17.25]
    lo, hi = stats.t.interval(0.95, len(vals) - 1, loc=np.mean(vals), scale=stats.sem(vals))
    c = rstats.t_interval(vals)
    assert c.n == 3 and c.mean == pytest.approx(np.mean(vals), abs=1e-12)
    assert c.half_width == pytest.approx((hi - lo) / 2, rel=1e-12)
    assert c.fmt() == f"{np.mean(vals):.2f} ± {(hi - lo) / 2:.2f}"
    one = rstats.t_interval([3.0])
    assert (one.mean, one.half_width, one.n, one.fmt()) == (3.0, None, 1, "3.00")
    assert rstats.t_interval([2.0, 2.0]).half_width == 0.0
    assert rstats.t_interval([]).fmt() == "—" and rstats.t_interval([float("nan"), 1.0]).n == 1


# --- constructed runs on a small dataset in the VoD layout ------------------------------------------------------
def _write(folder: Path, labels: dict[str, KittiLabels]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for fid, lab in labels.items():
        lines = [format_label_line(lab.names[i], lab.truncated[i], lab.occluded[i], lab.alpha[i], lab.bbox[i],
                                   lab.dims_hwl[i], lab.location[i], lab.rotation_y[i],
                                   None if lab.score is None else lab.score[i]) for i in range(len(lab))]
        (folder / f"{fid}.txt").write_text("".join(line + "\n" for line in lines))


def _perfect(gt: dict[str, KittiLabels]) -> dict[str, KittiLabels]:
    """Every object of an evaluated class found, 2 cm off (the devkit's float32 IoU of a box with an identical
    copy can be 0), at score 0.9."""
    out = {}
    for fid, lab in gt.items():
        keep = lab.select(np.asarray([n in CLASSES for n in lab.names], bool))
        loc = keep.location + np.array([0.02, 0.0, 0.0])
        out[fid] = KittiLabels(keep.names, keep.truncated, keep.occluded, keep.alpha, keep.bbox, keep.dims_hwl,
                               loc, keep.rotation_y, np.full(len(keep), 0.9), keep.lines)
    return out


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A dataset (40 val frames in 4 sequences, with ``sequence`` tags) and 6 runs of three rows: ``sampling``
    (a detector missing objects), ``depth_sampling`` (the same predictions: identical to the reference) and
    ``lxl_occupancy`` (perfect: strictly better), seeds 0 and 1, logged as lxl-train logs them."""
    tmp = tmp_path_factory.mktemp("world")
    data = tmp / "vod"
    gt_mem, seq = synthetic_ground_truth(FRAMES, 11, "vod", frames_per_sequence=PER_SEQUENCE)
    _write(data / "lidar" / "training" / "label_2", gt_mem)
    tags = data / "lidar" / "training" / "tags"
    tags.mkdir(parents=True)
    for fid, s in seq.items():
        (tags / f"{fid}.json").write_text(json.dumps({"sequence": f"seq{s}", "lighting": "standard"}))
    (data / "lidar" / "ImageSets").mkdir(parents=True)
    (data / "lidar" / "ImageSets" / "val.txt").write_text("".join(f"{f}\n" for f in gt_mem))
    gt = {f: parse_label_file(data / "lidar" / "training" / "label_2" / f"{f}.txt") for f in gt_mem}
    out = tmp / "sweep"
    tracker = Tracker(f"sqlite:///{out}/mlflow.db", "ablation", f"file://{out}/mlartifacts")
    preds, finals = {}, {}
    for s in SEEDS:
        noisy = synthetic_run(gt, 20 + s, "vod", recall=0.6)
        for row, pred in (("sampling", noisy), ("depth_sampling", noisy), ("lxl_occupancy", _perfect(gt))):
            run_dir = out / "runs" / f"{row}-s{s}"  # under the sweep's output folder, as lxl-sweep writes
            _write(run_dir / "predictions", pred)
            parsed = {f: parse_label_file(run_dir / "predictions" / f"{f}.txt", require_score=True) for f in gt}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                result = evaluate_labels(gt, parsed, "vod")
            preds[(row, s)], finals[(row, s)] = parsed, flatten(result)
            tags_ = {"sweep": "ablation", "git_commit": "abc123", "preset": "small", "dataset": "vod",
                     "synthetic": True, "kind": "train", "valid_box_filter": True, "run_dir": str(run_dir)}
            if row == "lxl_occupancy":
                tags_["image_encoder"] = "lxl-pretrain yolox_s on the train split (frozen)"
            tracker.start(f"{row}-{s}", tags=tags_)
            tracker.log_params({"view_transform": row, "seed": s, "dataset.kind": "vod", "dataset.root": str(data),
                                "dataset.val_split": "val", "dataset.synth.frames": FRAMES, "dataset.synth.seed": 11,
                                "dataset.synth.image_size": "[1936, 1216]", "dataset.image_scale": 0.25,
                                "image.checkpoint": "None", "model.modalities": "['radar', 'camera']"})
            tracker.log_metrics({f"final/{k}": v for k, v in finals[(row, s)].items()})
            tracker.finish("FINISHED")
    return {"out": out, "data": data, "gt": gt, "seq": seq, "preds": preds, "finals": finals, "tmp": tmp}


@pytest.fixture(scope="module")
def reported(world):
    report = world["tmp"] / "reports" / "ablation.md"
    code = report_main([str(SWEEP), "--output", str(world["out"]), "--report", str(report), "--preset", "small",
                        "--resamples", "400", "--bootstrap-seed", "3"], world["out"])
    assert code == 0
    return report.read_text(), json.loads(report.with_suffix(".json").read_text()), report


def _diff(doc: dict, row: str, ref: str, metric: str) -> dict:
    return next(d for d in doc["differences"] if (d["row"], d["reference"], d["metric"]) == (row, ref, metric))


def test_identical_rows_differ_by_exactly_zero(reported):
    _, doc, _ = reported
    for metric in ("entire_area/mAP_3d", "roi/mAP_3d"):
        d = _diff(doc, "depth_sampling", "sampling", metric)
        assert d["delta"] == 0.0 and d["ci95"] == [0.0, 0.0] and d["p_improvement"] == 0.0
        assert not d["ci_excludes_zero"] and d["seeds"] == list(SEEDS)


def test_a_strictly_better_row_has_an_interval_above_zero(reported, world):
    text, doc, _ = reported
    for metric in ("entire_area/mAP_3d", "roi/mAP_3d"):
        d = _diff(doc, "lxl_occupancy", "sampling", metric)
        logged = np.mean([world["finals"][("lxl_occupancy", s)][metric] - world["finals"][("sampling", s)][metric]
                          for s in SEEDS])
        assert d["delta"] == pytest.approx(logged, abs=1e-9) and d["delta"] > 0
        assert d["ci95"][0] > 0 and d["ci_excludes_zero"] and d["p_improvement"] == 1.0
        # and the reverse pair: the reference row against the better one
        r = _diff(doc, "sampling", "depth_sampling", metric)
        assert r["delta"] == 0.0
    assert re.search(r"\| Sampling / 3D Occupancy Grids \(Ours\) \| Sampling / None \| mAP_3d AP in the Entire "
                     r"Annotated Area \(%\) \| \*\*\+\d+\.\d\d\*\* \| \*\*\[\+", text)
    # the rows without runs are neither rows nor references of a difference
    assert {d["row"] for d in doc["differences"]} == {"sampling", "depth_sampling", "lxl_occupancy"}


def test_the_method_unit_and_settings_are_stated(reported):
    text, doc, _ = reported
    b = doc["bootstrap"]
    assert b["computed"] and b["unit"] == "sequence" and b["clusters"] == FRAMES // PER_SEQUENCE
    assert b["resamples"] == 400 and b["seed"] == 3 and b["frames"] == FRAMES and b["seconds"] >= 0
    assert "two-stage" in b["method"] and "seeds" in b["method"] and "percentile" in b["method"]
    assert "scipy.stats.bootstrap" in b["method_validation"]
    assert f"Resampled unit: {FRAMES // PER_SEQUENCE} sequences ({FRAMES} frames); 400 resamples, seed 3" in text
    assert f"Took {b['seconds']:.1f} s" in text


def test_the_bootstrap_resamples_whole_sequences_exactly(world, monkeypatch):
    """The statistic sees sequence counts; expanded to their frames, a resample's difference is the official
    evaluator's on those frames (each copy a new frame id)."""
    seen = []
    real = rstats._counts

    def spy(idx, n_units):
        out = real(idx, n_units)
        seen.append(out)
        return out

    monkeypatch.setattr(rstats, "_counts", spy)
    runs = {k: v for k, v in world["preds"].items() if k[0] in ("sampling", "lxl_occupancy")}
    res = rstats.bootstrap_table(world["gt"], runs, [("lxl_occupancy", "sampling")], ["entire_area/mAP_3d"], "vod",
                                 sequences={f: f"seq{s}" for f, s in world["seq"].items()}, resamples=50, seed=1)
    counts = seen[-1]  # the two-stage resamples (drawn after the validation-only ones)
    assert counts is res.resample_counts
    assert counts.shape == (50, FRAMES // PER_SEQUENCE) and (counts.sum(axis=1) == counts.shape[1]).all()
    draws = res.seed_draws[len(SEEDS)]
    assert draws.shape == (50, len(SEEDS)) and len({tuple(d) for d in draws}) > 1
    frame_ids = sorted(world["gt"])
    names = list(dict.fromkeys(f"seq{world['seq'][f]}" for f in frame_ids))
    for b in range(3):
        draw = [f for q, name in enumerate(names) for _ in range(counts[b, q]) for f in frame_ids
                if f"seq{world['seq'][f]}" == name]
        deltas = []
        for s in SEEDS:  # the official difference of each seed on the resampled sequences
            aps = {}
            for row in ("lxl_occupancy", "sampling"):
                g = {f"{i:06d}": world["gt"][f] for i, f in enumerate(draw)}
                p = {f"{i:06d}": world["preds"][(row, s)][f] for i, f in enumerate(draw)}
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    aps[row] = evaluate_labels(g, p, "vod")["entire_area"]["mAP_3d"]
            deltas.append(aps["lxl_occupancy"] - aps["sampling"])
        # two-stage: the mean over the resample's drawn seeds (with repeats) on its sequences
        assert res.distribution[0, b] == pytest.approx(np.mean([deltas[j] for j in draws[b]]), abs=1e-12)


def test_frames_are_resampled_without_sequence_tags(world):
    runs = {k: v for k, v in world["preds"].items() if k[0] in ("sampling", "depth_sampling")}
    res = rstats.bootstrap_table(world["gt"], runs, [("depth_sampling", "sampling")], ["roi/mAP_3d"], "vod",
                                 sequences=None, resamples=20, seed=0)
    assert res.unit == "frame" and res.clusters == FRAMES
    assert res.notes[0] == "the frames have no `sequence` tag: frames resampled"
    one = rstats.bootstrap_table(world["gt"], runs, [("depth_sampling", "sampling")], ["roi/mAP_3d"], "vod",
                                 sequences={f: "only" for f in world["gt"]}, resamples=20, seed=0)
    assert one.unit == "frame" and one.clusters == FRAMES and "all of one sequence" in one.notes[0]
    some = rstats.bootstrap_table(world["gt"], runs, [("depth_sampling", "sampling")], ["roi/mAP_3d"], "vod",
                                  sequences={f: "a" for f in sorted(world["gt"])[:5]}, resamples=20, seed=0)
    assert some.unit == "frame" and some.notes[0] == (f"{FRAMES - 5} of {FRAMES} frames have no `sequence` tag: "
                                                      "frames resampled")
    assert "fewer than 3 seeds" in some.notes[1]  # two seeds: the seed stage is coarse, and the report says so


def test_json_schema_and_every_markdown_number_is_in_it(reported):
    text, doc, _ = reported
    assert {"rows", "differences", "bootstrap", "dataset", "preset", "git_commit", "image_encoder", "seeds"} <= set(doc)
    keys = [r["key"] for r in doc["rows"]]
    assert keys == [str(r.key) for r in load_sweep(SWEEP).table.rows]
    occ = next(r for r in doc["rows"] if r["key"] == "lxl_occupancy")
    assert occ["labels"] == ["Sampling", "3D Occupancy Grids (Ours)"] and occ["seeds"] == list(SEEDS)
    cell = occ["metrics"]["entire_area/mAP_3d"]
    assert set(cell) == {"mean", "ci95", "n"} and cell["n"] == 2 and cell["mean"] == 100.0
    for d in doc["differences"]:
        assert {"row", "reference", "metric", "delta", "ci95", "p_improvement"} <= set(d) and len(d["ci95"]) == 2
    numbers: list[float] = []

    def collect(o):
        if isinstance(o, dict):
            for v in o.values():
                collect(v)
        elif isinstance(o, list):
            for v in o:
                collect(v)
        elif isinstance(o, (int, float)) and not isinstance(o, bool):
            numbers.append(float(o))

    collect(doc)
    table_lines = [ln for ln in text.splitlines() if ln.startswith("| ") and not ln.startswith("|---")]
    headers = {ln for i, ln in enumerate(text.splitlines()) if ln.startswith("| ")
               and i + 1 < len(text.splitlines()) and text.splitlines()[i + 1].startswith("|---")}
    checked = 0
    for line in table_lines:
        if line in headers:
            continue
        for cell in line.strip("|").split("|"):
            for tok in re.findall(r"[+-]?\d+\.\d+|(?<![\w.])\d+(?![\w.])", cell):
                decimals = len(tok.split(".")[1]) if "." in tok else 0
                assert any(round(x, decimals) == round(float(tok), decimals) for x in numbers), (tok, line)
                checked += 1
    assert checked > 50


def test_image_encoder_provenance(reported):
    text, doc, _ = reported
    assert "- **Image encoder**: " in text
    assert "`lxl_occupancy`: lxl-pretrain yolox_s on the train split (frozen)" in text
    # each description once, with the rows that share it
    assert "`sampling`, `depth_sampling`: trained from scratch (`image.checkpoint` null; no `image_encoder` tag " \
        "recorded)" in text
    line = next(ln for ln in text.splitlines() if ln.startswith("- **Image encoder**"))
    assert line.count("trained from scratch") == 1
    assert doc["image_encoder"]["lxl_occupancy"] == "lxl-pretrain yolox_s on the train split (frozen)"
    assert next(r for r in doc["rows"] if r["key"] == "sampling")["image_encoder"].startswith("trained from scratch")


def test_figure_whiskers(reported, world):
    _, doc, report = reported
    assert report.with_suffix(".png").stat().st_size > 5000
    from lxl.report.stats import Interval

    cells = {r["key"]: {k: Interval(v["mean"], v["ci95"], v["n"]) for k, v in r["metrics"].items()}
             for r in doc["rows"]}
    cells["lss_splat"] = {"entire_area/mAP_3d": Interval(12.0, None, 1)}  # a single seed: no whisker
    bars = bar_data(load_sweep(SWEEP), cells)
    assert set(bars) == {"entire_area", "roi"}
    by_row = {row: (mean, half, n) for row, mean, half, n in bars["entire_area"]}
    assert by_row["lss_splat"] == (12.0, None, 1)
    assert by_row["sampling"][1] == cells["sampling"]["entire_area/mAP_3d"].half_width and by_row["sampling"][2] == 2
    assert np.isnan(by_row["crn_occupancy"][0]) and by_row["crn_occupancy"][2] == 0


def test_changed_prediction_files_are_a_one_line_error(world, tmp_path, capsys):
    folder = world["out"] / "runs" / "sampling-s1" / "predictions"
    saved = {f: f.read_text() for f in folder.iterdir()}
    try:
        for f in saved:  # the detections of every frame moved by 3 m: no longer what was evaluated
            lab = parse_label_file(f, require_score=True)
            _write(folder, {f.stem: KittiLabels(lab.names, lab.truncated, lab.occluded, lab.alpha, lab.bbox,
                                                lab.dims_hwl, lab.location + 3.0, lab.rotation_y, lab.score,
                                                lab.lines)})
        code = report_main([str(SWEEP), "--output", str(world["out"]), "--report", str(tmp_path / "x.md"),
                            "--preset", "small", "--resamples", "10"], world["out"])
    finally:
        for f, text in saved.items():
            f.write_text(text)
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert "(sampling seed 1): " in err and "gives entire_area/mAP_3d = " in err and "but the run logged" in err


def test_moved_dataset_is_found_with_dataset_root(world, tmp_path, capsys):
    moved = tmp_path / "moved"
    shutil.copytree(world["data"], moved)
    report = tmp_path / "r.md"
    argv = [str(SWEEP), "--output", str(world["out"]), "--report", str(report), "--preset", "small",
            "--resamples", "10"]
    shutil.move(str(world["data"]), str(tmp_path / "gone"))
    try:
        assert report_main(argv, world["out"]) == 0
        text = report.read_text()
        assert "Not computed: the runs' predictions or ground truth cannot be read: dataset.root `world0/vod`: no " \
            "such folder (pass --dataset-root)" in text and str(tmp_path.parent) not in text
        assert report_main(argv + ["--dataset-root", str(moved), "--overwrite"], world["out"]) == 0
        assert json.loads(report.with_suffix(".json").read_text())["bootstrap"]["computed"]
    finally:
        shutil.move(str(tmp_path / "gone"), str(world["data"]))


def test_an_existing_json_is_not_replaced_without_overwrite(tmp_path, capsys):
    (tmp_path / "ablation.json").write_text("{}")
    assert _report_main([str(SWEEP), "--output", str(tmp_path / "none"), "--report",
                         str(tmp_path / "ablation.md")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "ablation.json: exists outside the sweep's output folder; pass --overwrite" in err
    assert (tmp_path / "ablation.json").read_text() == "{}" and not (tmp_path / "ablation.md").exists()


def test_a_reference_that_is_not_a_row_is_a_one_line_error(tmp_path, capsys):
    text = SWEEP.read_text().replace("references: [depth_sampling, sampling]", "references: [depth_sampling, nope]")
    assert "nope" in text
    sweep = tmp_path / "ablation.yaml"
    sweep.write_text(text)
    assert _report_main([str(sweep), "--output", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "table.references: 'nope' is not a row of the table (rows: lss_splat, " in err


def test_a_sweep_without_references_has_no_difference_table(world, tmp_path):
    text = SWEEP.read_text().replace("  references: [depth_sampling, sampling]", "")
    sweep = tmp_path / "ablation.yaml"
    sweep.write_text(text)
    report = tmp_path / "r.md"
    assert report_main([str(sweep), "--output", str(world["out"]), "--report", str(report), "--preset", "small"],
                       world["out"]) == 0
    assert "Paired differences" not in report.read_text()
    doc = json.loads(report.with_suffix(".json").read_text())
    assert doc["differences"] == [] and doc["bootstrap"] == {"computed": False, "reason": None}


def test_two_runs_of_one_row_and_seed_are_refused():
    recs = [RunRecord("a" * 32, "sampling", 0, {}), RunRecord("b" * 32, "sampling", 0, {}),
            RunRecord("c" * 32, "sampling", 1, {})]
    with pytest.raises(ReportError, match=r"store: row 'sampling' seed 0 has 2 finished runs \(aaaaaaaa, bbbbbbbb\)"):
        check_one_run_per_seed(recs, "store")
    check_one_run_per_seed(recs[1:], "store")


def test_convergence_ratio_and_order_against_the_logged_aps(world, tmp_path):
    """A sweep file with a convergence field: the ratio of two rows' seed means of the headline AP, with an
    interval that holds it; a row whose 'long run' is itself has ratio 1 exactly; Kendall's tau of the orders."""
    text = SWEEP.read_text() + """convergence:
  goal: 0.85
  rows:
    noisy: [sampling, lxl_occupancy]
    same: [depth_sampling, sampling]
    perfect: [lxl_occupancy, lxl_occupancy]
  intermediate_label: 2B
  intermediate:
    noisy: depth_sampling
    same: no_such_row
"""
    sweep = tmp_path / "ablation.yaml"
    sweep.write_text(text)
    report = tmp_path / "c.md"
    assert report_main([str(sweep), "--output", str(world["out"]), "--report", str(report), "--preset", "small",
                        "--resamples", "200"], world["out"]) == 0
    conv = json.loads(report.with_suffix(".json").read_text())["convergence"]
    by = {r["row"]: r for r in conv["rows"]}
    m = "entire_area/mAP_3d"
    logged = np.mean([world["finals"][("sampling", s)][m] for s in SEEDS]) / 100.0
    assert by["noisy"]["ratio"] == pytest.approx(logged, rel=1e-9) and not by["noisy"]["meets_goal"]
    assert by["noisy"]["ci95"][0] <= by["noisy"]["ratio"] <= by["noisy"]["ci95"][1] < 1
    assert by["same"]["ratio"] == 1.0 and by["same"]["ci95"] == [1.0, 1.0] and by["same"]["meets_goal"]
    assert by["perfect"]["ratio"] == 1.0
    # the intermediate budget's run over the same 4B run; a row whose intermediate run is missing has none
    mid = by["noisy"]["intermediate"]
    ds = np.mean([world["finals"][("depth_sampling", s)][m] for s in SEEDS]) / 100.0
    assert mid["run"] == "depth_sampling" and mid["ratio"] == pytest.approx(ds, rel=1e-9)
    assert mid["ci95"][0] <= mid["ratio"] <= mid["ci95"][1] and mid["meets_goal"] == (ds >= 0.85)
    assert "intermediate" not in by["same"] and "intermediate" not in by["perfect"]
    assert f"| noisy | {ds:.2f} |" in report.read_text().split("At the intermediate budget 2B")[1]
    tau = conv["order_B_vs_4B"]
    assert tau["rows"] == ["sampling", "depth_sampling", "lxl_occupancy"]
    assert tau["against"] == ["lxl_occupancy", "sampling", "lxl_occupancy"]
    assert "### Convergence: AP at B over AP at 4B" in report.read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("noisy: [sampling, lxl_occupancy]", "noisy: [sampling, nope]"))
    assert _report_main([str(bad), "--output", str(world["out"])]) == 2
