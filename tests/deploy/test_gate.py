"""The illumination gate: the factor against its literal formula, the gate's rule and file round trip, the choice
of thresholds on train (it finds the gate that helps, and stays off when none does), GatedDetector's routing, and
lxl-gate end to end at the smoke preset."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from lxl.data.kitti import KittiLabels
from lxl.deploy.gate import (
    SATURATED,
    GatedDetector,
    Illumination,
    Thresholds,
    batch_illumination,
    choose_thresholds,
    gated_labels,
    illumination,
)
from lxl.errors import ConfigError


def test_the_factor_is_the_bt601_mean_and_saturated_share():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (7, 9, 3), dtype=np.uint8)
    img[0, :3] = 255  # some saturated pixels
    lum = [[0.114 * float(p[0]) + 0.587 * float(p[1]) + 0.299 * float(p[2]) for p in row] for row in img]
    flat = [v for row in lum for v in row]
    f = illumination(img)
    assert f.mean_luminance == pytest.approx(sum(flat) / len(flat) / 255.0, rel=1e-6)
    assert f.saturated_fraction == pytest.approx(sum(v >= SATURATED for v in flat) / len(flat))
    assert f.saturated_fraction >= 3 / 63
    blue = np.zeros((2, 2, 3), np.uint8)
    blue[..., 0] = 255  # OpenCV order: B first
    assert illumination(blue).mean_luminance == pytest.approx(0.114, rel=1e-6)
    with pytest.raises(ValueError, match="uint8 BGR"):
        illumination(np.zeros((4, 4), np.uint8))


def test_the_batch_factor_leaves_the_padding_out():
    from types import SimpleNamespace

    img = np.full((10, 12, 3), 200, np.uint8)
    padded = torch.zeros(1, 1, 3, 32, 32, dtype=torch.uint8)
    padded[0, 0, :, :10, :12] = torch.from_numpy(img).permute(2, 0, 1)
    b = SimpleNamespace(images=padded, image_sizes=torch.tensor([[12, 10]]), batch_size=1)
    assert batch_illumination(b)[0] == illumination(img)


def test_the_gate_rule_and_its_file_form():
    t = Thresholds(luminance_low=0.1, luminance_high=0.6, saturated_high=0.05)
    assert not t.radar_only(Illumination(0.3, 0.0))
    assert t.radar_only(Illumination(0.05, 0.0)) and t.radar_only(Illumination(0.7, 0.0))
    assert t.radar_only(Illumination(0.3, 0.06)) and not t.radar_only(Illumination(0.3, 0.05))
    off = Thresholds()
    assert off.off and not off.radar_only(Illumination(1.0, 1.0)) and off.describe().startswith("off")
    d = json.loads(json.dumps(Thresholds(0.1, math.inf, 0.02).as_dict()))
    assert d["luminance_high"] is None and Thresholds.from_dict(d) == Thresholds(0.1, math.inf, 0.02)
    with pytest.raises(ConfigError, match="thresholds.saturated_high: expected a number or null"):
        Thresholds.from_dict({"saturated_high": "high"})


def _labels(rows, scored):
    """rows: (x, z, score) Cars 1.5 m x 1.8 m x 4 m, axis-aligned, 100 px tall in the image."""
    k = len(rows)
    if not k:
        return KittiLabels.empty(with_score=scored)
    return KittiLabels(names=("Car",) * k, truncated=np.zeros(k), occluded=np.zeros(k, np.int64),
                       alpha=np.zeros(k), bbox=np.tile([100.0, 100.0, 200.0, 200.0], (k, 1)),
                       dims_hwl=np.tile([1.5, 1.8, 4.0], (k, 1)),
                       location=np.asarray([[x, 1.5, z] for x, z, _ in rows], float), rotation_y=np.zeros(k),
                       score=np.asarray([s for *_, s in rows], float) if scored else None, lines=np.arange(1, k + 1))


def _world(n=40, lxl_fails_when_bright=True):
    """Frames with one car each; LXL finds it exactly except (optionally) in the bright frames, where it reports a
    confident ghost instead; LXL-R finds it everywhere but 1.5 m off (a miss at IoU 0.5 in 3-D) every third frame."""
    gt, a, b, fac = {}, {}, {}, {}
    for i in range(n):
        f = f"{i:05d}"
        bright = i % 4 == 0
        fac[f] = Illumination(0.8 if bright else 0.4 + 0.005 * i, 0.1 if bright else 0.0)
        gt[f] = _labels([(0.0, 10.0, None)], False)
        a[f] = _labels([(6.0, 30.0, 0.95)] if bright and lxl_fails_when_bright else [(0.0, 10.0, 0.9)], True)
        b[f] = _labels([(1.5 if i % 3 == 0 else 0.0, 10.0, 0.6)], True)
    return gt, a, b, fac


def test_the_choice_on_train_finds_the_gate_that_helps():
    gt, a, b, fac = _world()
    c = choose_thresholds(gt, a, b, fac, "vod")
    off = next(x for x in c.scores if all(v is None for v in x["thresholds"].values()))
    assert c.score > off["score"] + 5  # the gate is worth something on these frames
    routed = {f for f in a if c.thresholds.radar_only(fac[f])}
    assert routed == {f for i, f in enumerate(sorted(a)) if i % 4 == 0}  # exactly the bright frames
    assert c.switched == len(routed)
    gated = gated_labels(a, b, fac, c.thresholds)
    assert all(gated[f] is (b[f] if f in routed else a[f]) for f in a)


def test_the_gate_stays_off_when_no_threshold_helps():
    gt, a, b, fac = _world(lxl_fails_when_bright=False)
    c = choose_thresholds(gt, a, b, fac, "vod")
    assert c.thresholds.off and c.switched == 0
    assert c.score == pytest.approx(max(x["score"] for x in c.scores))


def test_the_gated_detector_runs_only_the_model_a_batch_needs():
    from types import SimpleNamespace

    class Model:
        def __init__(self, tag):
            self.tag, self.calls = tag, 0

        def predict(self, batch):
            self.calls += 1
            return [f"{self.tag}{i}" for i in range(batch.batch_size)]

    dark, bright = np.full((8, 8, 3), 100, np.uint8), np.full((8, 8, 3), 255, np.uint8)
    imgs = torch.from_numpy(np.stack([dark, bright])).permute(0, 3, 1, 2)[:, None]
    b = SimpleNamespace(images=imgs, image_sizes=torch.tensor([[8, 8], [8, 8]]), batch_size=2)
    lxl, lxl_r = Model("lxl"), Model("lxl_r")
    g = GatedDetector(lxl, lxl_r, Thresholds(saturated_high=0.5))
    assert g.predict(b) == ["lxl0", "lxl_r1"] and g.last_routes == [False, True]
    only = SimpleNamespace(images=imgs[:1], image_sizes=torch.tensor([[8, 8]]), batch_size=1)
    g.predict(only)
    assert (lxl.calls, lxl_r.calls) == (2, 1)  # the dark frame alone needs no LXL-R


@pytest.mark.slow
def test_lxl_gate_end_to_end_and_its_gate_file_runs_in_lxl_predict(tmp_path, smoke_data, lxl_env):
    """Two smoke runs (LXL, LXL-R): lxl-gate writes the gate, the three models' files, the report; lxl-predict runs
    the gate file and writes, frame by frame, the model the gate picks."""
    import subprocess
    import sys

    runs = {}
    for name, extra in (("lxl", ["view_transform=sampling"]), ("lxl_r", ["model=lxl_r"])):
        out = tmp_path / name
        p = subprocess.run([sys.executable, "-m", "lxl.harness.train", "experiment=smoke", *extra,
                            "trainer.max_steps=2", "trainer.epochs=1", f"paths.root={out}", f"paths.output_dir={out}",
                            f"paths.data_dir={smoke_data}"], env=lxl_env, capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-3000:]
        runs[name] = out
    gate_out, report = tmp_path / "gate", tmp_path / "gated.md"
    args = [sys.executable, "-m", "lxl.deploy.gate_cli", "--lxl", str(runs["lxl"]), "--lxl-r", str(runs["lxl_r"]),
            "--out", str(gate_out), "--report", str(report), "--resamples", "50", "--no-progress"]
    q = subprocess.run(args, env=lxl_env, capture_output=True, text=True, timeout=600)
    assert q.returncode == 0, q.stdout[-2000:] + q.stderr[-3000:]
    text = report.read_text()
    assert "| LXL |" in text and "| Gated (LXL-R when badly lit) |" in text and "Does the gate help?" in text
    res = json.loads((gate_out / "s0" / "result.json").read_text())
    assert set(res["metrics"]) == {"lxl", "lxl_r", "gated"}
    # the gated file of each val frame is LXL-R's where the gate routes it there, LXL's elsewhere
    thr = Thresholds.from_dict(res["thresholds"])
    for f, d in res["val_factors"].items():
        src = "lxl_r" if thr.radar_only(Illumination(**d)) else "lxl"
        assert (gate_out / "s0" / "predictions_gated" / f"{f}.txt").read_text() == \
            (gate_out / "s0" / f"predictions_{src}" / f"{f}.txt").read_text()
    # a second lxl-gate into the same folder is refused; the report is not overwritten without --overwrite
    r = subprocess.run(args, env=lxl_env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 2 and "--out: expected a new folder" in r.stderr
    # mistakes found before anything is written: an LXL-R run as --lxl, the same LXL seed twice
    for lxl, lxl_r, needle in (([runs["lxl_r"]], [runs["lxl"]], "lxl: a camera model (LXL), lxl_r: a radar-only"),
                               ([runs["lxl"]] * 2, [runs["lxl_r"]] * 2, "LXL runs of distinct seeds")):
        bad = [sys.executable, "-m", "lxl.deploy.gate_cli", "--lxl", *map(str, lxl), "--lxl-r", *map(str, lxl_r),
               "--out", str(tmp_path / "never"), "--no-progress"]
        r = subprocess.run(bad, env=lxl_env, capture_output=True, text=True, timeout=600)
        lines = [x for x in r.stderr.splitlines() if x.strip()]
        assert r.returncode == 2 and len(lines) == 1 and needle in lines[0], r.stderr[-2000:]
        assert not (tmp_path / "never").exists()
    # the gate file is a model lxl-predict runs: a gate that fires on every frame gives LXL-R's files
    gate = json.loads((gate_out / "s0" / "gate.json").read_text())
    # the checkpoints are named relative to the gate file's folder: a results tree moved as a whole keeps working
    assert not Path(gate["lxl"]).is_absolute() and not Path(gate["lxl_r"]).is_absolute()
    gate["thresholds"] = {"luminance_low": 2.0, "luminance_high": None, "saturated_high": None}
    always = gate_out / "s0" / "always.json"
    always.write_text(json.dumps(gate))
    from lxl.deploy.load import load_deployed
    from lxl.deploy.predict import PRED_DIR, predict_folder

    dep = load_deployed(always)
    root = json.loads((gate_out / "s0" / "result.json").read_text())["lxl"]
    assert root.endswith("best.pt")
    from omegaconf import OmegaConf

    s = predict_folder(dep, OmegaConf.select(dep.cfg, "dataset.root"), tmp_path / "pred", split="val",
                       progress=False, log=lambda m: None)
    assert s.predicted and not s.bad
    from lxl.data.kitti import parse_label_file

    n = 0
    def ordered(labels):  # detections whose scores tie to the printed digit may come in either order
        key = np.lexsort(np.round(labels.location, 1).T[::-1])
        return [labels.names[i] for i in key], labels.location[key], labels.score[key]

    for f in s.predicted:  # batch 1 here, batch 2 in lxl-gate: equal up to the last printed digit
        xn, xl, xs = ordered(parse_label_file(tmp_path / "pred" / PRED_DIR / f"{f}.txt"))
        yn, yl, ys = ordered(parse_label_file(gate_out / "s0" / "predictions_lxl_r" / f"{f}.txt"))
        assert xn == yn
        np.testing.assert_allclose(xl, yl, atol=1e-3)
        np.testing.assert_allclose(xs, ys, atol=1e-4)
        n += len(xn)
    assert n > 0


def test_a_gate_file_reads_relative_and_absolute_checkpoint_paths_and_refuses_others(tmp_path):
    from lxl.deploy.gate import GATE_KIND, read_gate_file

    (tmp_path / "runs").mkdir()
    for name in ("a.pt", "b.pt"):
        (tmp_path / "runs" / name).write_bytes(b"")
    gate = tmp_path / "out" / "s0" / "gate.json"
    gate.parent.mkdir(parents=True)
    base = {"kind": GATE_KIND, "thresholds": {}}
    gate.write_text(json.dumps({**base, "lxl": "../../runs/a.pt", "lxl_r": str(tmp_path / "runs" / "b.pt")}))
    d = read_gate_file(gate)
    assert d["lxl"] == str((tmp_path / "runs" / "a.pt").resolve())  # relative to the gate file's folder
    assert d["lxl_r"] == str((tmp_path / "runs" / "b.pt").resolve())  # an earlier file's absolute path
    # the gate's folder moved without the runs: the relative path misses, the absolute one it also records holds
    moved = tmp_path / "elsewhere" / "a" / "b" / "gate.json"  # ../../runs is elsewhere/runs from here
    moved.parent.mkdir(parents=True)
    moved.write_text(json.dumps({**base, "lxl": "../../runs/a.pt", "lxl_absolute": str(tmp_path / "runs" / "a.pt"),
                                 "lxl_r": "../../runs/b.pt"}))
    with pytest.raises(ConfigError, match="'lxl_r' names an existing checkpoint") as e:
        read_gate_file(moved)  # lxl_r has no absolute path to fall back to
    assert "\n" not in str(e.value) and str(moved) in str(e.value)
    moved.write_text(json.dumps({**base, "lxl": "../../runs/a.pt", "lxl_absolute": str(tmp_path / "runs" / "a.pt"),
                                 "lxl_r": "../../runs/b.pt", "lxl_r_absolute": str(tmp_path / "runs" / "b.pt")}))
    d = read_gate_file(moved)
    assert d["lxl"] == str((tmp_path / "runs" / "a.pt").resolve())
    assert d["lxl_r"] == str((tmp_path / "runs" / "b.pt").resolve())
    gate.write_text(json.dumps({**base, "lxl": 3, "lxl_r": "b.pt"}))
    with pytest.raises(ConfigError, match="'lxl' is a checkpoint path") as e:
        read_gate_file(gate)
    assert "\n" not in str(e.value)
