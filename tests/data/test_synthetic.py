"""The synthetic generator: determinism, resume, layout, statistics of the world."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from lxl.data import open_dataset
from lxl.data.synthetic import SynthConfig, generate_dataset
from lxl.errors import DataFormatError


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*")) if p.is_file() and not p.is_symlink()
    }


def test_same_seed_gives_identical_bytes(tmp_path):
    cfg = SynthConfig(frames=3, seed=11)
    a = _digest(generate_dataset(tmp_path / "a", cfg, progress=False))
    b = _digest(generate_dataset(tmp_path / "b", cfg, progress=False))
    assert a == b and len(a) > 20
    c = _digest(generate_dataset(tmp_path / "c", SynthConfig(frames=3, seed=12), progress=False))
    assert c != a


def test_interrupted_generation_resumes_to_the_same_bytes(tmp_path):
    cfg = SynthConfig(frames=3, seed=2)
    root = generate_dataset(tmp_path / "d", cfg, progress=False)
    ref = _digest(root)
    (root / "radar_5frames" / "training" / "velodyne" / "00001.bin").unlink()
    (root / "lidar" / "training" / "image_2" / "00002.jpg").unlink()
    generate_dataset(root, cfg, progress=False)
    assert _digest(root) == ref


def test_refuses_to_mix_configs_in_one_folder(tmp_path):
    generate_dataset(tmp_path / "e", SynthConfig(frames=2, seed=0), progress=False)
    with pytest.raises(DataFormatError, match=r"synth_manifest\.json: manifest: expected .* seed=0 \(not 1\)"):
        generate_dataset(tmp_path / "e", SynthConfig(frames=2, seed=1), progress=False)


def test_vod_layout_is_the_real_one(synth_vod):
    r = synth_vod
    for p in ("lidar/ImageSets/train.txt", "lidar/ImageSets/val.txt", "lidar/ImageSets/test.txt",
              "lidar/training/calib/00000.txt", "lidar/training/image_2/00000.jpg",
              "lidar/training/label_2/00000.txt", "lidar/training/pose/00000.json",
              "radar/training/velodyne/00000.bin", "radar_3frames/training/velodyne/00000.bin",
              "radar_5frames/training/velodyne/00000.bin", "radar_5frames/training/calib/00000.txt"):
        assert (r / p).is_file(), p
    assert (r / "radar_5frames" / "training" / "label_2").is_symlink()
    assert len((r / "lidar/ImageSets/train.txt").read_text().split()) == 9
    pose = [json.loads(line) for line in (r / "lidar/training/pose/00000.json").read_text().splitlines()]
    assert [next(iter(d)) for d in pose] == ["odomToCamera", "mapToCamera", "UTMToCamera"]


def test_world_statistics_are_plausible(tmp_path):
    root = generate_dataset(tmp_path / "w", SynthConfig(frames=24, seed=7), progress=False)
    ds = open_dataset(root, "vod", split="train")
    dist, n_pts, lighting, rcs = {"Car": [], "Pedestrian": [], "Cyclist": []}, [], set(), {}
    from lxl.geometry import points_in_boxes

    for s in ds:
        n_pts.append(len(s.points))
        lighting.add(s.tags["lighting"])
        inside = points_in_boxes(s.points[:, :3], s.boxes * np.array([1, 1, 1, 1.2, 1.5, 1.2, 1]))
        for k, name in enumerate(s.names):
            if name in dist:
                dist[name].append((np.hypot(*s.boxes[k, :2]), inside[:, k].sum()))
                rcs.setdefault(name, []).extend(s.feature("rcs")[inside[:, k]].tolist())
    assert 300 < np.mean(n_pts) < 3000
    assert lighting == {"dark", "standard", "shiny"}
    car = np.array(dist["Car"])
    # counts fall with range
    assert car[car[:, 0] < 15, 1].mean() > 2 * car[car[:, 0] > 30, 1].mean()
    # metal cars reflect more than pedestrians
    assert np.mean(rcs["Car"]) > np.mean(rcs["Pedestrian"]) + 5
    ped = np.array(dist["Pedestrian"])
    assert car[car[:, 0] < 20, 1].mean() > ped[ped[:, 0] < 20, 1].mean()
    ranges = np.concatenate([np.array(v)[:, 0] for v in dist.values()])
    assert ranges.min() > 1.5 and ranges.max() <= 50.0 and ranges.max() > 30


def test_velocity_fields_follow_the_motion_model(synth_vod):
    # static clutter: v_r_comp ~ 0 while v_r ~ -ego_speed * cos(azimuth)
    for s in open_dataset(synth_vod, "vod", split="train"):
        ego = float(s.tags["ego_speed"])
        if ego < 3:
            continue
        from lxl.geometry import points_in_boxes

        on_obj = points_in_boxes(s.points[:, :3], s.boxes * np.array([1, 1, 1, 1.5, 1.5, 1.5, 1])).any(1)
        p = s.points[~on_obj]
        u_x = p[:, 0] / np.linalg.norm(p[:, :3], axis=1)
        v_r, v_c = p[:, 4], p[:, 5]
        static = np.abs(v_c) < 0.3
        assert static.mean() > 0.8
        np.testing.assert_allclose(np.median(v_r[static] + ego * u_x[static]), 0.0, atol=0.05)
        return
    pytest.fail("no moving-ego frame in the fixture")
