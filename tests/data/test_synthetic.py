"""The synthetic generator: determinism, resume, layout, config (one source, manifest), sequences and split.

The world's knobs and their effects are tested in ``test_synthetic_world.py``.
"""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from lxl.data import open_dataset
from lxl.data.synthetic import KNOBS, MANIFEST, SynthConfig, generate_dataset, generate_frame, split_ids
from lxl.errors import ConfigError, DataFormatError
from lxl.geometry import transform_points

# two clips of 3 frames, tiny images: what the byte-level tests need
TINY = {"frames": 6, "seed": 11, "image_size": (128, 80), "sequence_frames": 3}


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.md5(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*")) if p.is_file() and not p.is_symlink()
    }


def test_same_seed_gives_identical_bytes_whatever_the_workers_and_the_order(tmp_path):
    cfg = SynthConfig(**TINY)
    a = _digest(generate_dataset(tmp_path / "a", cfg, progress=False, workers=1))
    b = _digest(generate_dataset(tmp_path / "b", cfg, progress=False, workers=2))
    assert a == b and len(a) > 60 and any(k.startswith("lidar/training/depth_2/") for k in a)
    c = _digest(generate_dataset(tmp_path / "c", SynthConfig(**dict(TINY, seed=12)), progress=False, workers=1))
    assert c != a
    # any frame alone, in any order, gives the bytes of the dataset's files
    root = tmp_path / "a"
    for i in (5, 0, 3):
        fr = generate_frame(cfg, i)
        assert fr["image"] == (root / "lidar/training/image_2" / f"{i:05d}.jpg").read_bytes()
        assert fr["depth"] == (root / "lidar/training/depth_2" / f"{i:05d}.png").read_bytes()
        assert fr["points"].tobytes() == (root / "radar_5frames/training/velodyne" / f"{i:05d}.bin").read_bytes()
    # a longer dataset starts with the same clips
    d = _digest(generate_dataset(tmp_path / "d", SynthConfig(**dict(TINY, frames=8)), progress=False, workers=1))
    frame_files = [k for k in a if "/0000" in k and "ImageSets" not in k]
    assert frame_files and all(d[k] == a[k] for k in frame_files)


def test_interrupted_generation_resumes_to_the_same_bytes(tmp_path):
    cfg = SynthConfig(**dict(TINY, seed=2))
    root = generate_dataset(tmp_path / "d", cfg, progress=False)
    ref = _digest(root)
    (root / "radar_5frames" / "training" / "velodyne" / "00001.bin").unlink()
    (root / "lidar" / "training" / "image_2" / "00002.jpg").unlink()
    (root / "lidar" / "training" / "depth_2" / "00004.png").unlink()
    generate_dataset(root, cfg, progress=False)
    assert _digest(root) == ref


def test_refuses_to_mix_configs_in_one_folder(tmp_path):
    generate_dataset(tmp_path / "e", SynthConfig(**dict(TINY, frames=2, seed=0)), progress=False)
    with pytest.raises(DataFormatError, match=r"synth_manifest\.json: manifest: expected .* seed=0 \(not 1\)"):
        generate_dataset(tmp_path / "e", SynthConfig(**dict(TINY, frames=2, seed=1)), progress=False)
    with pytest.raises(DataFormatError, match=r"one generated with size_spread=0\.25 \(not 0\.1\)"):
        generate_dataset(tmp_path / "e", SynthConfig(**dict(TINY, frames=2, seed=0, size_spread=0.1)),
                         progress=False)


def test_the_knobs_live_in_one_yaml_file_and_the_manifest_records_them_all(tmp_path):
    from omegaconf import OmegaConf

    from lxl.api import compose, config_dir

    shared = OmegaConf.to_container(OmegaConf.load(config_dir() / "dataset" / "base" / "synth.yaml"))
    assert set(shared) == set(KNOBS) and len(KNOBS) >= 20
    for fmt in ("vod", "tj4d"):
        composed = compose([f"dataset={fmt}_synth"]).dataset.synth
        node = SynthConfig.from_node(composed, fmt)
        # a knob left out takes the YAML value: the same world as the composed config's
        assert SynthConfig(frames=node.frames, seed=node.seed, format=fmt, image_size=node.image_size) == node
        assert {k: getattr(node, k) for k in KNOBS} == {k: tuple(v) if isinstance(v, list) else v
                                                        for k, v in shared.items()}
        # a command-line override reaches the generator
        tweaked = compose([f"dataset={fmt}_synth", "dataset.synth.pitch_jitter=0"]).dataset.synth
        assert SynthConfig.from_node(tweaked, fmt).pitch_jitter == 0.0
    root = generate_dataset(tmp_path / "m", SynthConfig(**dict(TINY, frames=1)), progress=False)
    manifest = json.loads((root / MANIFEST).read_text())
    # every knob, except glare at its default 0 (off: left out, so manifests made before the knob stay valid)
    recorded = set(KNOBS) - {"glare"}
    assert set(manifest) == recorded | {"frames", "seed", "format", "image_size", "version"}
    assert manifest["version"] == 3 and manifest["sequence_frames"] == 3 and manifest["image_size"] == [128, 80]
    assert {k: manifest[k] for k in recorded if k != "sequence_frames"} == {
        k: list(v) if isinstance(v, list) else v for k, v in shared.items() if k not in ("sequence_frames", "glare")}
    assert shared["glare"] == 0.0


@pytest.mark.parametrize(("change", "message"), [
    ({"image_size": (130, 80)}, r"^synth\.image_size: expected a multiple of depth_downsample = 4 in W and H, "
                                r"got \(130, 80\)$"),
    ({"size_spread": -0.1}, r"^synth\.size_spread: expected in \[0, 0\.5\], got -0\.1$"),
    ({"sequence_frames": 0}, r"^synth\.sequence_frames: expected at least 1, got 0$"),
    ({"format": "kitti"}, r"^synth\.format: expected 'vod' or 'tj4d', got 'kitti'$"),
])
def test_a_bad_knob_is_one_line_naming_it(change, message):
    with pytest.raises(ConfigError, match=message):
        SynthConfig(**dict(TINY, **change))


def test_from_node_takes_exactly_the_generators_keys():
    node = {k: getattr(SynthConfig(**TINY), k) for k in ("frames", "seed", "image_size", *KNOBS)}
    assert SynthConfig.from_node(node, "vod") == SynthConfig(**TINY)
    with pytest.raises(ConfigError, match=r"^dataset\.synth\.pitch_jiter: expected one of .*, got 'an unknown key'"):
        SynthConfig.from_node(dict(node, pitch_jiter=1.0), "vod")
    with pytest.raises(ConfigError, match=r"^dataset\.synth\.signs: expected a value"):
        SynthConfig.from_node({k: v for k, v in node.items() if k != "signs"}, "vod")


def test_vod_layout_is_the_real_one(synth_vod):
    r = synth_vod
    for p in ("lidar/ImageSets/train.txt", "lidar/ImageSets/val.txt", "lidar/ImageSets/test.txt",
              "lidar/training/calib/00000.txt", "lidar/training/image_2/00000.jpg",
              "lidar/training/label_2/00000.txt", "lidar/training/pose/00000.json",
              "lidar/training/tags/00000.json", "lidar/training/depth_2/00000.png",
              "radar/training/velodyne/00000.bin", "radar_3frames/training/velodyne/00000.bin",
              "radar_5frames/training/velodyne/00000.bin", "radar_5frames/training/calib/00000.txt"):
        assert (r / p).is_file(), p
    assert (r / "radar_5frames" / "training" / "label_2").is_symlink()
    # 12 frames in clips of 10: the first clip trains, the second (2 frames) validates
    assert len((r / "lidar/ImageSets/train.txt").read_text().split()) == 10
    pose = [json.loads(line) for line in (r / "lidar/training/pose/00000.json").read_text().splitlines()]
    assert [next(iter(d)) for d in pose] == ["odomToCamera", "mapToCamera", "UTMToCamera"]


def test_tj4d_has_tags_and_depth_maps_in_its_layout(synth_tj4d):
    tags = json.loads((synth_tj4d / "training" / "tags" / "000000.json").read_text())
    assert set(tags) == {"lighting", "ego_speed", "sequence"} and tags["sequence"] == "0000"
    assert (synth_tj4d / "training" / "depth_2" / "000000.png").is_file()


def test_the_split_is_by_whole_sequence():
    cfg = SynthConfig(**dict(TINY, frames=25, sequence_frames=10))  # clips 0-9, 10-19, 20-24
    train, val = split_ids(cfg)
    assert train == [f"{i:05d}" for i in range(20)] and val == [f"{i:05d}" for i in range(20, 25)]
    cfg = SynthConfig(**dict(TINY, frames=100, sequence_frames=10))
    train, val = split_ids(cfg)
    assert len(val) == 20 and train + val == [f"{i:05d}" for i in range(100)]  # round(10 clips * 0.25) = 2
    assert {int(f) // 10 for f in train}.isdisjoint({int(f) // 10 for f in val})


def test_the_split_files_hold_whole_sequences(synth_vod):
    seq = {s: {x.tags["sequence"] for x in open_dataset(synth_vod, "vod", split=s, images=False)}
           for s in ("train", "val")}
    assert seq == {"train": {"0000"}, "val": {"0001"}}


def test_sequences_share_objects_moved_with_the_ego(tmp_path):
    cfg = SynthConfig(**dict(TINY, frames=4, sequence_frames=4))
    root = generate_dataset(tmp_path / "q", cfg, progress=False)
    ds = open_dataset(root, "vod", split="train", images=False)
    from lxl.data.kitti import parse_label_file

    tracks, ego = {}, []
    for s in ds:
        assert s.tags["sequence"] == "0000"
        cam_T_odom = np.array(json.loads((root / "lidar/training/pose" / f"{s.frame_id}.json").read_text()
                                         .splitlines()[0])["odomToCamera"]).reshape(4, 4)
        odom_T_radar = np.linalg.inv(cam_T_odom) @ s.cam_T_radar
        ego.append(odom_T_radar[:3, 3])
        ids = parse_label_file(root / "lidar/training/label_2" / f"{s.frame_id}.txt").truncated.astype(int)
        for tid, name, box in zip(ids, s.names, s.boxes):
            tracks.setdefault(tid, []).append((int(s.frame_id), name, transform_points(odom_T_radar, box[None, :3])[0]))
    # the ego moves along x at the tagged speed
    ego = np.array(ego)
    speed = float(ds[0].tags["ego_speed"])
    np.testing.assert_allclose(np.diff(ego[:, 0]), speed * cfg.frame_interval, atol=0.01)
    np.testing.assert_allclose(ego[:, 1:], 0.0, atol=1e-9)
    # an object keeps its id and name and moves at a constant velocity in the odometry frame
    followed = 0
    for tid, obs in tracks.items():
        assert len({name for _, name, _ in obs}) == 1, tid
        frames = [f for f, _, _ in obs]
        xy = np.array([p[:2] for _, _, p in obs])
        if len(obs) >= 3 and frames == list(range(frames[0], frames[0] + len(obs))):
            step = np.diff(xy, axis=0)
            np.testing.assert_allclose(step, step[:1].repeat(len(step), 0), atol=1e-4)
            followed += 1
    assert followed >= 3
    moved = [np.linalg.norm(np.array([p[:2] for _, _, p in obs])[-1] - obs[0][2][:2]) for obs in tracks.values()]
    assert max(moved) > 1.0 and min(moved) < 1e-4  # movers and parked / static ones


def test_world_statistics_are_plausible(tmp_path):
    # clips of 2 frames: 12 clips, so every lighting shows up
    root = generate_dataset(tmp_path / "w", SynthConfig(frames=24, seed=7, sequence_frames=2), progress=False)
    ds = open_dataset(root, "vod", split="train")
    dist, n_pts, lighting = {"Car": [], "Pedestrian": [], "Cyclist": []}, [], set()
    from lxl.geometry import points_in_boxes

    for s in ds:
        n_pts.append(len(s.points))
        lighting.add(s.tags["lighting"])
        inside = points_in_boxes(s.points[:, :3], s.boxes * np.array([1, 1, 1, 1.2, 1.5, 1.2, 1]))
        for k, name in enumerate(s.names):
            if name in dist:
                dist[name].append((np.hypot(*s.boxes[k, :2]), inside[:, k].sum()))
    assert 300 < np.mean(n_pts) < 3000
    assert lighting == {"dark", "standard", "shiny"}
    car = np.array(dist["Car"])
    # counts fall with range
    assert car[car[:, 0] < 15, 1].mean() > 2 * car[car[:, 0] > 30, 1].mean()
    # metal cars give more points than pedestrians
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
