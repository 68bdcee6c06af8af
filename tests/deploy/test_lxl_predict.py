"""lxl-predict: the files lxl-eval writes, every frame of a folder without split files or labels, resuming, refusing
folders it did not make, bad frames named and skipped, an ONNX file predicting as its checkpoint, the pictures."""

import json
import os
import shutil

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from lxl.api import build_model, compose
from lxl.data.kitti import parse_label_file
from lxl.data.pipeline import build_dataset, build_loader, feature_stats
from lxl.deploy.load import STATS_KEY, load_deployed
from lxl.deploy.predict import MARKER, PRED_DIR, predict_folder
from lxl.deploy.predict_cli import main as predict_main
from lxl.errors import ConfigError
from lxl.harness.config import resolved_container
from lxl.harness.predict import evaluate_predictions, predict_split


@pytest.fixture(scope="module")
def trained(tmp_path_factory, smoke_data, lxl_env):
    """A checkpoint in lxl-train's format (model, config, statistics) of a smoke LXL with non-trivial BatchNorm
    statistics and a low score threshold, so that every frame has detections; and its config."""
    os.environ["LXL_CACHE_DIR"] = lxl_env["LXL_CACHE_DIR"]
    cfg = compose(["experiment=smoke", "view_transform=sampling", "image.checkpoint=null", "image.norm_eval=false",
                   f"paths.data_dir={smoke_data}", "head.score_threshold=0.05"])
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    for m in model.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 2.0)
    stats = feature_stats(cfg)
    path = tmp_path_factory.mktemp("ckpt") / "best.pt"
    torch.save({"model": model.state_dict(), "config": OmegaConf.to_yaml(OmegaConf.create(resolved_container(cfg))),
                STATS_KEY: json.dumps(stats)}, path)
    return path, cfg, model, stats


def _files(folder):
    return {p.name: p.read_text() for p in sorted((folder).glob("*.txt"))}


def test_lxl_predict_writes_the_files_lxl_eval_writes(trained, tmp_path):
    path, cfg, model, stats = trained
    dep = load_deployed(path)
    s = predict_folder(dep, cfg.dataset.root, tmp_path / "out", split="val", progress=False, log=lambda m: None)
    ds = build_dataset(cfg, "val", False, stats)
    preds = predict_split(model, build_loader(cfg, ds, 2, False), ds.reader, progress=False)
    evaluate_predictions(preds, ds.reader, out_dir=tmp_path / "eval", valid_box_range=tuple(cfg.grid.pcr))
    ours, theirs = _files(tmp_path / "out" / PRED_DIR), _files(tmp_path / "eval")
    assert sorted(s.predicted) == sorted(ds.reader.frame_ids) and not s.bad and not s.skipped
    assert set(ours) == set(theirs) and len(ours) == len(ds.reader)
    assert sum(len(t.splitlines()) for t in ours.values()) > 0  # there is something to compare
    for name in ours:  # batch 1 vs batch 2 may differ in the last float digit: compare parsed values
        a, b = ours[name].splitlines(), theirs[name].splitlines()
        assert len(a) == len(b)
        for x, y in zip(a, b):
            assert x.split()[0] == y.split()[0]
            np.testing.assert_allclose([float(v) for v in x.split()[1:]], [float(v) for v in y.split()[1:]],
                                       atol=2e-3)


def _recording(cfg, tmp_path):
    """A copy of the smoke dataset as a recording: no split files, no labels."""
    root = tmp_path / "rec"
    shutil.copytree(cfg.dataset.root, root)
    shutil.rmtree(root / "lidar" / "ImageSets")
    shutil.rmtree(root / "lidar" / "training" / "label_2")
    return root


def test_every_frame_of_a_folder_without_split_files_or_labels(trained, tmp_path, capsys):
    path, cfg, _, _ = trained
    rec = _recording(cfg, tmp_path)
    n = len(list((rec / "radar_5frames" / "training" / "velodyne").glob("*.bin")))
    assert n == 12
    rc = predict_main([f"checkpoint={path}", f"input={rec}", f"output={tmp_path / 'out'}", "progress=false"])
    out = capsys.readouterr().out
    assert rc == 0 and "12 frames predicted" in out and "frames/s" in out
    assert len(list((tmp_path / "out" / PRED_DIR).glob("*.txt"))) == 12
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["predicted"] == 12 and summary["bad"] == {} and summary["frames_per_second"] > 0


def test_a_second_run_resumes_and_other_folders_are_refused(trained, tmp_path):
    path, cfg, _, _ = trained
    out = tmp_path / "out"
    dep = load_deployed(path)
    first = predict_folder(dep, cfg.dataset.root, out, max_frames=4, progress=False, log=lambda m: None)
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / PRED_DIR).iterdir()}
    second = predict_folder(dep, cfg.dataset.root, out, progress=False, log=lambda m: None)
    assert len(first.predicted) == 4 and second.skipped == first.predicted and len(second.predicted) == 8
    assert all((out / PRED_DIR / k).stat().st_mtime_ns == v for k, v in stamps.items())  # not rewritten
    # a folder lxl-predict did not make is never written into
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep")
    with pytest.raises(ConfigError, match="output: expected a new folder, or one an earlier lxl-predict made"):
        predict_folder(dep, cfg.dataset.root, foreign, progress=False)
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
    # nor one made for another input
    marker = json.loads((out / MARKER).read_text())
    with pytest.raises(ConfigError, match="same input"):
        predict_folder(dep, _recording(cfg, tmp_path), out, progress=False)
    assert json.loads((out / MARKER).read_text()) == marker


def test_pictures_and_a_changed_checkpoint_or_setting_is_not_resumed(trained, tmp_path):
    import cv2

    path, cfg, model, stats = trained
    out = tmp_path / "out"
    s = predict_folder(load_deployed(path), cfg.dataset.root, out, split="val", vis=True, progress=False,
                       log=lambda m: None)
    pics = sorted((out / "vis").glob("*.png"))
    assert [p.stem for p in pics] == s.predicted
    img = cv2.imread(str(pics[0]))
    assert img.shape[1] > 968 and img.shape[0] > 300  # image view (968 wide) beside the BEV, legend below
    # resuming without pictures would leave the folder half-drawn: refused, as a changed checkpoint is
    with pytest.raises(ConfigError, match="same vis"):
        predict_folder(load_deployed(path), cfg.dataset.root, out, split="val", progress=False)
    copy = tmp_path / "copy.pt"
    shutil.copy(path, copy)
    predict_folder(load_deployed(copy), cfg.dataset.root, tmp_path / "c", split="val", max_frames=1,
                   progress=False, log=lambda m: None)
    os.utime(copy, ns=(1, 1))  # the checkpoint changed since
    with pytest.raises(ConfigError, match="same checkpoint_mtime_ns"):
        predict_folder(load_deployed(copy), cfg.dataset.root, tmp_path / "c", split="val", progress=False)
    # the prediction files follow the umask (written through a temporary file, then renamed)
    mode = (out / PRED_DIR / f"{s.predicted[0]}.txt").stat().st_mode & 0o777
    um = os.umask(0)
    os.umask(um)
    assert mode == 0o666 & ~um


def test_an_onnx_file_of_another_image_size_is_refused_before_anything_is_written(trained, tmp_path):
    from lxl.deploy.cli import main as export_main

    path, cfg, _, _ = trained
    assert export_main([str(path), "--out", str(tmp_path / "m.onnx")]) == 0
    dep = load_deployed(tmp_path / "m.onnx", threads=1)
    h, w = dep.runner.image_shape
    dep.runner.image_shape = (h + 32, w)  # as if traced on frames of another camera
    with pytest.raises(ConfigError, match=f"padded image size {h}x{w}"):
        predict_folder(dep, cfg.dataset.root, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_bad_frames_are_named_skipped_and_listed(trained, tmp_path, capsys):
    path, cfg, _, _ = trained
    rec = _recording(cfg, tmp_path)
    ids = sorted(p.stem for p in (rec / "radar_5frames" / "training" / "velodyne").glob("*.bin"))
    (rec / "radar_5frames" / "training" / "velodyne" / f"{ids[1]}.bin").write_bytes(b"\x00" * 6)  # not N x 7 float32
    (rec / "lidar" / "training" / "image_2" / f"{ids[4]}.jpg").unlink()
    rc = predict_main([f"checkpoint={path}", f"input={rec}", f"output={tmp_path / 'out'}", "progress=false"])
    cap = capsys.readouterr()
    assert rc == 1
    assert "10 frames predicted" in cap.out and "2 bad" in cap.out
    listed = [x.strip() for x in cap.err.splitlines() if x.startswith("  ")]
    assert [x.split(":")[0] for x in listed] == [ids[1], ids[4]]
    assert ".bin" in listed[0] and "image" in listed[1]
    written = sorted(p.stem for p in (tmp_path / "out" / PRED_DIR).glob("*.txt"))
    assert written == [i for i in ids if i not in (ids[1], ids[4])]


def test_an_onnx_file_predicts_as_its_checkpoint_with_nothing_else(trained, tmp_path):
    from lxl.deploy.cli import main as export_main

    path, cfg, _, _ = trained
    onnx_file = tmp_path / "m.onnx"
    assert export_main([str(path), "--out", str(onnx_file)]) == 0
    a = predict_folder(load_deployed(path), cfg.dataset.root, tmp_path / "pt", split="val", progress=False,
                       log=lambda m: None)
    dep = load_deployed(onnx_file, threads=1)
    assert dep.backend == "onnxruntime"
    b = predict_folder(dep, cfg.dataset.root, tmp_path / "onnx", split="val", progress=False, log=lambda m: None)
    assert a.predicted == b.predicted
    n = 0
    for fid in a.predicted:
        x = parse_label_file(tmp_path / "pt" / PRED_DIR / f"{fid}.txt")
        y = parse_label_file(tmp_path / "onnx" / PRED_DIR / f"{fid}.txt")
        assert x.names == y.names
        np.testing.assert_allclose(y.location, x.location, atol=1e-3)
        np.testing.assert_allclose(y.score, x.score, atol=1e-4)
        n += len(x.names)
    assert n > 0


def test_loading_mistakes_are_one_line(trained, tmp_path, capsys):
    path, cfg, model, _ = trained
    assert predict_main([f"checkpoint={tmp_path / 'none.pt'}", "input=x", "output=y"]) == 2
    assert predict_main(["checkpoint", "input=x"]) == 2
    assert predict_main([f"checkpoint={path}", f"input={tmp_path}", f"output={tmp_path / 'o'}"]) == 2
    errs = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert len(errs) == 3 and all(e.startswith("lxl-predict: error: ") for e in errs)
    assert "no such file" in errs[0] and "key=value" in errs[1] and "input: expected a folder in the vod" in errs[2]
    assert not (tmp_path / "o").exists()
    # an old checkpoint without statistics, whose training dataset is gone
    old = {"model": model.state_dict(),
           "config": OmegaConf.to_yaml(OmegaConf.create(resolved_container(cfg))).replace(
               str(cfg.dataset.root), str(tmp_path / "gone"))}
    torch.save(old, tmp_path / "old.pt")
    with pytest.raises(ConfigError, match="checkpoint: expected a checkpoint with its feature_stats"):
        load_deployed(tmp_path / "old.pt")


def test_the_picture_draws_kept_detections_in_their_class_colour():
    from lxl.deploy.vis import CLASS_BGR, GT_BGR, frame_picture
    from lxl.types import Sample

    img = np.full((304, 484, 3), 40, np.uint8)
    k = np.array([[500.0, 0, 242, 0], [0, 500.0, 152, 0], [0, 0, 1, 0]])
    cam_T_radar = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]], np.float64)
    gt = np.array([[10.0, 2.0, 0.0, 4.0, 2.0, 1.6, 0.0]])
    s = Sample(frame_id="00001", dataset="vod", points=np.array([[5.0, 0.0, 0.0]], np.float32),
               point_features=("x", "y", "z"), image=img, image_size=(484, 304), cam_T_radar=cam_T_radar,
               img_T_cam=k, boxes=gt, names=("Car",), tags={})
    boxes = np.array([[12.0, -2.0, 0.0, 4.0, 2.0, 1.6, 0.3], [8.0, 3.0, 0.0, 0.8, 0.8, 1.7, 0.0]])
    pic = frame_picture(s, boxes, np.array([0.9, 0.1]), ["Car", "Pedestrian"], (0, -12.8, -3, 25.6, 12.8, 2),
                        ("Car", "Pedestrian", "Cyclist"), min_score=0.3)
    body = pic[:-26]  # the legend strip (which shows every class colour) below

    def has(colour):
        return bool(np.all(body == np.array(colour, np.uint8), axis=-1).any())

    assert has(CLASS_BGR["Car"]) and has(GT_BGR)
    assert not has(CLASS_BGR["Pedestrian"])  # its score is below the threshold
    legend = pic[-26:]
    assert np.all(legend == np.array(CLASS_BGR["Pedestrian"], np.uint8), axis=-1).any()
    assert pic.shape[1] > 968  # image view (968 wide) beside the BEV


def _checkpoint_on(tmp_path, overrides):
    """An lxl-train-format checkpoint of a smoke model configured for a real dataset (unit feature statistics)."""
    cfg = compose(["experiment=smoke", "image.checkpoint=null", "image.norm_eval=false", "head.score_threshold=0.0",
                   *overrides])
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    stats = {"mean": {f: 0.0 for f in cfg.dataset.features}, "std": {f: 1.0 for f in cfg.dataset.features}}
    path = tmp_path / "best.pt"
    torch.save({"model": model.state_dict(), "config": OmegaConf.to_yaml(OmegaConf.create(resolved_container(cfg))),
                STATS_KEY: json.dumps(stats)}, path)
    return path


def _unlabelled_copy(root, tmp_path, drop):
    rec = tmp_path / "rec"
    shutil.copytree(root, rec)
    for rel in drop:
        shutil.rmtree(rec / rel)
    return rec


def test_the_real_vod_sample_without_labels_or_splits(real_vod, tmp_path, capsys):
    """Three real View-of-Delft frames (the devkit example, single-scan ``radar`` folder, real 1936 x 1216 images):
    LXL predicts every frame, writes a KITTI file per frame and draws them."""
    path = _checkpoint_on(tmp_path, ["dataset=vod", f"dataset.root={real_vod}", "dataset.radar=radar",
                                     "view_transform=sampling"])
    rec = _unlabelled_copy(real_vod, tmp_path, ["lidar/ImageSets", "lidar/training/label_2",
                                                "radar/training/label_2"])
    ids = sorted(p.stem for p in (rec / "radar" / "training" / "velodyne").glob("*.bin"))
    rc = predict_main([f"checkpoint={path}", f"input={rec}", f"output={tmp_path / 'out'}", "progress=false",
                       "vis=true"])
    out = capsys.readouterr().out
    assert rc == 0 and f"{len(ids)} frames predicted" in out and "frames/s" in out
    files = sorted((tmp_path / "out" / PRED_DIR).glob("*.txt"))
    assert [p.stem for p in files] == ids and len(ids) == 3
    lines = [x for p in files for x in p.read_text().splitlines()]
    assert lines and all(len(x.split()) == 16 and x.split()[0] in ("Car", "Pedestrian", "Cyclist") for x in lines)
    assert sorted(p.stem for p in (tmp_path / "out" / "vis").glob("*.png")) == ids


def test_the_real_tj4d_sample_without_labels(real_tj4d, tmp_path, capsys, monkeypatch):
    """41 real TJ4DRadSet frames (no images: the radar-only LXL-R), labels removed; with no ``output=`` the files go
    to a new folder named after the input in the current folder."""
    path = _checkpoint_on(tmp_path, ["dataset=tj4d", f"dataset.root={real_tj4d}", "model=lxl_r"])
    rec = _unlabelled_copy(real_tj4d, tmp_path, ["training/label_2"])
    ids = sorted(p.stem for p in (rec / "training" / "velodyne").glob("*.bin"))
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    rc = predict_main([f"checkpoint={path}", f"input={rec}", "progress=false"])
    out = capsys.readouterr().out
    assert rc == 0 and f"{len(ids)} frames predicted" in out and len(ids) == 41
    assert str(work / "lxl_predict_rec") in out
    files = sorted((work / "lxl_predict_rec" / PRED_DIR).glob("*.txt"))
    assert [p.stem for p in files] == ids
    assert sum(len(p.read_text().splitlines()) for p in files) > 0


def test_the_default_output_is_one_new_folder_in_the_current_one_whatever_the_split(tmp_path, monkeypatch):
    from lxl.deploy.predict_cli import parse

    monkeypatch.chdir(tmp_path)
    args = parse(["checkpoint=m.onnx", f"input={tmp_path / 'drive_03'}", "split=night/val"])
    assert args["output"] == str(tmp_path / "lxl_predict_drive_03_night_val")
    assert parse(["checkpoint=m.onnx", "input=rec"])["output"] == str(tmp_path / "lxl_predict_rec")
    assert parse(["checkpoint=m.onnx", "input=rec", "output=mine"])["output"] == "mine"
