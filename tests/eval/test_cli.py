"""``lxl-kitti-eval`` and the folder API: output layout, breakdown options, bad input, atomic JSON."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import pytest

from lxl.errors import DataFormatError
from lxl.eval import evaluate
from lxl.eval.cli import main
from lxl.eval.formatting import write_json_atomic

DATA = Path(__file__).parent / "data"
GOOD_GT = "Car 0 0 0.1 100 100 200 200 1.5 1.8 4.0 0.0 1.5 10.0 0.0\n"
GOOD_DT = "Car -1 -1 0.1 100 100 200 200 1.5 1.8 4.0 0.0 1.5 10.0 0.0 0.9\n"


def _set(tmp_path: Path, n: int = 3, gt_line: str = GOOD_GT, dt_line: str = GOOD_DT) -> tuple[Path, Path]:
    gt, pred = tmp_path / "gt", tmp_path / "pred"
    gt.mkdir()
    pred.mkdir()
    for i in range(n):
        (gt / f"{i:05d}.txt").write_text(gt_line)
        (pred / f"{i:05d}.txt").write_text(dt_line)
    return gt, pred


def _one_line_error(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("lxl-kitti-eval: error: ")
    return err


def test_vod_json_layout_and_table(tmp_path, capsys):
    out = tmp_path / "res" / "vod.json"
    argv = ["--gt", str(DATA / "vod_mixed/gt"), "--pred", str(DATA / "vod_mixed/pred"), "--protocol", "vod",
            "--out", str(out)]
    assert main(argv) == 0
    cap = capsys.readouterr()
    assert "R11" in cap.out and "official VoD number" in cap.out and "entire_area" in cap.out
    assert "WARNING: 1 of 70 ground-truth frames have no prediction file" in cap.err
    res = json.loads(out.read_text())
    assert list(res) == ["entire_area", "roi", "meta"]
    for region in ("entire_area", "roi"):
        assert list(res[region]) == ["Car_3d", "Car_bev", "Pedestrian_3d", "Pedestrian_bev", "Cyclist_3d",
                                     "Cyclist_bev", "mAP_3d", "mAP_bev"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        api = evaluate(DATA / "vod_mixed/gt", DATA / "vod_mixed/pred", "vod")
    assert res == json.loads(json.dumps(api))  # the JSON holds exactly the API's numbers
    assert [p.name for p in out.parent.iterdir()] == ["vod.json"]  # no temporary file left


def test_tj4d_json_layout_and_formula(tmp_path, capsys):
    out = tmp_path / "tj4d.json"
    argv = ["--gt", str(DATA / "tj4d_mixed/gt"), "--pred", str(DATA / "tj4d_mixed/pred"), "--protocol", "tj4d",
            "--out", str(out)]
    assert main(argv) == 0
    assert "sum of all 41 precision samples / 40" in capsys.readouterr().out
    res = json.loads(out.read_text())
    assert list(res) == ["within_50m", "within_70m", "all", "meta"]
    assert {"Car_3d", "Car_bev", "Truck_3d", "Pedestrian_bev", "Cyclist_3d", "mAP_3d", "mAP_bev"} <= set(res["all"])
    assert res["meta"]["ap_formula"] == "tj4d"
    assert main(argv + ["--recall-points", "40", "--quiet"]) == 0
    assert json.loads(out.read_text())["meta"]["ap_formula"] == "40"


def test_breakdowns_on_the_command_line(tmp_path, capsys):
    gt, pred = _set(tmp_path, n=4)
    tags = tmp_path / "tags"
    tags.mkdir()
    for i, light in enumerate(["dark", "standard", "shiny", "dark"]):
        (tags / f"{i:05d}.json").write_text(json.dumps({"lighting": light, "weather": "dry"}))
    out = tmp_path / "r.json"
    assert main(["--gt", str(gt), "--pred", str(pred), "--distance-bins", "--tags", str(tags), "--tag-key",
                 "lighting", "--out", str(out), "--quiet"]) == 0
    res = json.loads(out.read_text())
    assert list(res) == ["entire_area", "roi", "dist_0_25", "dist_25_50", "dist_50_70", "lighting_dark",
                         "lighting_shiny", "lighting_standard", "meta"]
    assert main(["--gt", str(gt), "--pred", str(pred), "--distance-bins", "0,10,20", "--tags", str(tags),
                 "--out", str(out), "--quiet"]) == 0
    res = json.loads(out.read_text())
    assert [r for r in res if r.startswith(("dist", "lighting", "weather"))] == [
        "dist_0_10", "dist_10_20", "lighting_dark", "lighting_shiny", "lighting_standard", "weather_dry"]
    assert res["weather_dry"] == res["entire_area"]


def test_missing_predictions_warn_and_strict_fails(tmp_path, capsys):
    gt, pred = _set(tmp_path, n=3)
    (pred / "00001.txt").unlink()
    assert main(["--gt", str(gt), "--pred", str(pred), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "1 of 3 ground-truth frames have no prediction file and are NOT evaluated" in err and "00001" in err
    msg = _one_line_error(capsys, ["--gt", str(gt), "--pred", str(pred), "--strict"])
    assert "00001" in msg and "strict" in msg


def test_split_file_sets_the_expected_frames(tmp_path, capsys):
    gt, pred = _set(tmp_path, n=3)
    (gt / "00007.txt").write_text(GOOD_GT)  # a training frame in the same label folder
    split = tmp_path / "val.txt"
    split.write_text("0\n1\n2\n")
    assert main(["--gt", str(gt), "--pred", str(pred), "--split", str(split), "--strict", "--quiet"]) == 0
    assert main(["--gt", str(gt), "--pred", str(pred), "--strict", "--quiet"]) == 2
    assert "00007" in capsys.readouterr().err


@pytest.mark.parametrize("line, field, lineno", [
    ("Car -1 -1 0.1 100 100 200 200 1.5 1.8 4.0 0.0 1.5 10.0 0.9\n", "score", 1),  # 15 columns: no score
    ("Car -1 -1 0.1 100 100 200 200 1.5 1.8 4.0 0.0 1.5 10.0\n", "columns", 2),
    ("Car -1 -1 0.1 100 abc 200 200 1.5 1.8 4.0 0.0 1.5 10.0 0.0 0.9\n", "y1", 2),
    ("Car -1 -1 0.1 100 100 200 200 1.5 -1.8 4.0 0.0 1.5 10.0 0.0 0.9\n", "w", 2),
    ("Car -1 0.5 0.1 100 100 200 200 1.5 1.8 4.0 0.0 1.5 10.0 0.0 0.9\n", "occluded", 2),
])
def test_malformed_prediction_lines_name_file_and_line(tmp_path, capsys, line, field, lineno):
    gt, pred = _set(tmp_path, n=2)
    (pred / "00001.txt").write_text(line if lineno == 1 else GOOD_DT + line)
    msg = _one_line_error(capsys, ["--gt", str(gt), "--pred", str(pred)])
    assert f"{pred / '00001.txt'}:{lineno}: {field}" in msg
    with pytest.raises(DataFormatError, match=f"00001.txt:{lineno}"):
        evaluate(gt, pred)


def test_malformed_ground_truth_line(tmp_path, capsys):
    gt, pred = _set(tmp_path, n=2)
    (gt / "00000.txt").write_text("Car 0 0 0.1 100 100 200 200 1.5 1.8 -4.0 0.0 1.5 10.0 0.0\n")
    msg = _one_line_error(capsys, ["--gt", str(gt), "--pred", str(pred)])
    assert f"{gt / '00000.txt'}:1: l: expected a non-negative size" in msg


def test_missing_folders_and_files(tmp_path, capsys):
    gt, pred = _set(tmp_path, n=2)
    msg = _one_line_error(capsys, ["--gt", str(gt), "--pred", str(tmp_path / "nope")])
    assert "nope: directory: expected an existing folder" in msg
    (tmp_path / "empty").mkdir()
    msg = _one_line_error(capsys, ["--gt", str(gt), "--pred", str(tmp_path / "empty")])
    assert "empty: prediction files: expected at least one <id>.txt" in msg
    (gt / "00001.txt").unlink()  # a prediction without ground truth
    msg = _one_line_error(capsys, ["--gt", str(gt), "--pred", str(pred)])
    assert "00001.txt: file: expected an existing KITTI label file, got missing" in msg
    shutil.copy(pred / "00000.txt", gt / "00001.txt")
    msg = _one_line_error(capsys, ["--gt", str(gt), "--pred", str(pred), "--tags", str(tmp_path / "t")])
    assert "directory" in msg
    bad = tmp_path / "tags"
    bad.mkdir()
    (bad / "00000.json").write_text("{not json")
    msg = _one_line_error(capsys, ["--gt", str(gt), "--pred", str(pred), "--tags", str(bad)])
    assert "00000.json:1: tags" in msg


def test_bad_options_exit_2(tmp_path, capsys):
    gt, pred = _set(tmp_path, n=1)
    with pytest.raises(SystemExit) as e:
        main(["--gt", str(gt), "--pred", str(pred), "--distance-bins", "0,x"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        main(["--gt", str(gt), "--pred", str(pred), "--tag-key", "lighting"])
    assert e.value.code == 2
    capsys.readouterr()
    msg = _one_line_error(capsys, ["--gt", str(gt), "--pred", str(pred), "--classes", "Truck"])
    assert "Truck" in msg


def test_json_is_written_atomically(tmp_path):
    path = tmp_path / "r.json"
    write_json_atomic(path, {"roi": {"Car_3d": float("nan"), "Car_bev": 1.5}})
    assert json.loads(path.read_text()) == {"roi": {"Car_3d": None, "Car_bev": 1.5}}
    before = path.read_text()
    with pytest.raises(TypeError):
        write_json_atomic(path, {"roi": {"Car_3d": object()}})  # fails half-way through serialising
    assert path.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_with_2d_and_legacy_options(tmp_path, capsys):
    gt, pred = _set(tmp_path, n=2)
    out = tmp_path / "r.json"
    assert main(["--gt", str(gt), "--pred", str(pred), "--with-2d", "--legacy-vod-tudelft-103", "--out",
                 str(out)]) == 0
    assert "vod-tudelft 1.0.3" in capsys.readouterr().out
    res = json.loads(out.read_text())
    assert {"Car_2d", "Car_aos", "mAP_2d", "mAP_aos"} <= set(res["entire_area"])
    assert res["meta"]["legacy_vod_tudelft_103"] is True


def test_iou_exact_adds_keys_beside_the_official_ones(tmp_path, capsys):
    out_o, out_x = tmp_path / "o.json", tmp_path / "x.json"
    base = ["--gt", str(DATA / "vod_self/gt"), "--pred", str(DATA / "vod_self/pred")]
    assert main(base + ["--out", str(out_o), "--quiet"]) == 0
    assert main(base + ["--out", str(out_x), "--iou", "exact"]) == 0
    table = capsys.readouterr().out
    assert "3d_exact" in table and "bev_exact" in table and "NOT the official numbers" in table
    off, ex = json.loads(out_o.read_text()), json.loads(out_x.read_text())
    assert off["meta"]["iou"] == "official" and ex["meta"]["iou"] == "exact"
    for region in ("entire_area", "roi"):
        assert list(ex[region]) == ["Car_3d", "Car_bev", "Car_3d_exact", "Car_bev_exact", "Pedestrian_3d",
                                    "Pedestrian_bev", "Pedestrian_3d_exact", "Pedestrian_bev_exact", "Cyclist_3d",
                                    "Cyclist_bev", "Cyclist_3d_exact", "Cyclist_bev_exact", "mAP_3d", "mAP_bev",
                                    "mAP_3d_exact", "mAP_bev_exact"]
        assert {k: v for k, v in ex[region].items() if not k.endswith("_exact")} == off[region]  # unchanged
        assert ex[region]["mAP_3d_exact"] == 100.0 and off[region]["mAP_3d"] < 30.0
    row = next(line for line in table.splitlines() if line.startswith("entire_area"))
    assert "100.00" in row  # the exact columns of the printed table
    with pytest.raises(SystemExit) as e:
        main(base + ["--iou", "float16"])
    assert e.value.code == 2


def test_split_evaluates_only_the_listed_frames(tmp_path, capsys):
    gt, pred = _set(tmp_path, n=3)
    # a training frame with a prediction file full of false positives: evaluated without --split
    (gt / "00007.txt").write_text(GOOD_GT)
    (pred / "00007.txt").write_text(GOOD_DT.replace("10.0 0.0 0.9", "30.0 0.0 0.95") * 3)
    split = tmp_path / "val.txt"
    split.write_text("0\n1\n2\n")
    out = tmp_path / "r.json"
    assert main(["--gt", str(gt), "--pred", str(pred), "--quiet", "--out", str(out)]) == 0
    everything = json.loads(out.read_text())
    assert main(["--gt", str(gt), "--pred", str(pred), "--split", str(split), "--strict", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    listed = json.loads(out.read_text())
    assert everything["meta"]["frames"] == 4 and listed["meta"]["frames"] == 3
    assert listed["meta"]["prediction_files_not_in_split"] == 1 and listed["meta"]["split_frames"] == 3
    assert "3 frames (the prediction files of the 3 split frames)" in cap.out
    assert "1 prediction files of frames not in the split were left out" in cap.out
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        only = evaluate(gt, pred, frames=["00000", "00001", "00002"])
    assert listed["entire_area"] == json.loads(json.dumps(only["entire_area"]))
    assert listed["entire_area"]["Car_3d"] != everything["entire_area"]["Car_3d"]  # the FPs of 00007 are out
    # a listed frame without a prediction file: a warning, or with --strict an error
    split.write_text("0\n1\n2\n3\n")
    (gt / "00003.txt").write_text(GOOD_GT)
    assert main(["--gt", str(gt), "--pred", str(pred), "--split", str(split), "--quiet"]) == 0
    assert "1 of 4 listed (split) frames have no prediction file" in capsys.readouterr().err
    msg = _one_line_error(capsys, ["--gt", str(gt), "--pred", str(pred), "--split", str(split), "--strict"])
    assert "00003" in msg and "strict" in msg
    split.write_text("5\n")
    msg = _one_line_error(capsys, ["--gt", str(gt), "--pred", str(pred), "--split", str(split)])
    assert "none of the 1 listed frames" in msg
    split.write_text("x\n")
    msg = _one_line_error(capsys, ["--gt", str(gt), "--pred", str(pred), "--split", str(split)])
    assert f"{split}:1: frame id" in msg


def test_dontcare_ground_truth_and_predictions_on_the_command_line(tmp_path, capsys):
    dc = "DontCare -1 -1 -10 300 300 400 400 -1 -1 -1 -1000 -1000 -1000 -10"
    gt, pred = _set(tmp_path, n=2, gt_line=dc + "\n" + GOOD_GT, dt_line=GOOD_DT + dc + " 0.5\n")
    assert main(["--gt", str(gt), "--pred", str(pred), "--quiet"]) == 0
    assert capsys.readouterr().err == ""
