"""The data pipeline for the ablation's sanity rows: the true depth maps are loaded exactly when the view transform
needs them (one line when the dataset has none), stay consistent with the image and calibration through the resize
and the flip, and LXL-R draws the same data order and augmentation as LXL for the same seed."""

import numpy as np
import pytest
import torch

from lxl.api import build_model, compose
from lxl.data.pipeline import build_dataset, build_loader, open_split
from lxl.data.transforms import RandomFlipY, ResizeImage
from lxl.errors import ConfigError
from lxl.geometry import flip_boxes_y
from lxl.harness.trainer import EpochSampler
from lxl.testing import make_sample, scene_depth_map

ORACLE = ["view_transform=oracle_depth"]


def _on(root, *overrides):
    return compose(["experiment=smoke", "dataset=vod", f"dataset.root={root}", *overrides])


def _stats(cfg):
    return {"mean": {f: 0.0 for f in cfg.dataset.features}, "std": {f: 1.0 for f in cfg.dataset.features}}


def test_resize_and_flip_keep_the_depth_map_consistent_with_the_image_and_calibration():
    """The transformed frame's depth map is the scene rendered again with the transformed calibration and image size
    (same map size): the resize keeps it standing for the same image blocks, the flip moves no camera."""
    cfg = compose(["experiment=small"])
    s = make_sample(cfg, np.random.default_rng(1), depth_map=True)
    ground = cfg.grid.pcr[2] + 2.6
    before = scene_depth_map(s.img_T_cam, s.cam_T_radar, s.image_size, s.depth_map.shape[::-1], ground, s.boxes)
    np.testing.assert_allclose(s.depth_map, before)
    rng = np.random.default_rng(0)
    t = RandomFlipY(p=1.0)(ResizeImage(scale=0.37)(s), rng)
    assert t.image_size != s.image_size and not np.allclose(t.cam_T_radar, s.cam_T_radar)
    np.testing.assert_allclose(t.boxes, flip_boxes_y(s.boxes))
    again = scene_depth_map(t.img_T_cam, t.cam_T_radar, t.image_size, t.depth_map.shape[::-1], ground, t.boxes)
    np.testing.assert_allclose(t.depth_map, again, rtol=1e-5)
    assert float((again > 0).mean()) > 0.2


def test_the_depth_maps_are_loaded_for_the_view_transform_that_needs_them(synth_vod):
    oracle, plain = _on(synth_vod, *ORACLE), _on(synth_vod)
    assert oracle.dataset.depth_maps is False  # not asked for by the dataset config: the plugin's needs ask
    assert open_split(oracle, "train").depth_maps and not open_split(plain, "train").depth_maps
    assert open_split(_on(synth_vod, "dataset.depth_maps=true"), "train").depth_maps
    assert not open_split(_on(synth_vod, *ORACLE, "model=lxl_r"), "train").depth_maps  # no camera, no depth


def test_an_oracle_batch_from_disk_trains(synth_vod):
    cfg = _on(synth_vod, *ORACLE)
    ds = build_dataset(cfg, "train", True, _stats(cfg), seed=0)
    batch = next(iter(build_loader(cfg, ds, batch_size=2, shuffle=False)))
    raw = ds.reader[0]
    assert batch.depth_maps.shape[-2:] == raw.depth_map.shape  # the map as on disk, the image resized
    assert tuple(batch.image_sizes[0].tolist()) != raw.image_size
    torch.manual_seed(0)
    losses = build_model(cfg).train().loss(batch)
    assert torch.isfinite(losses["loss"])


def test_a_dataset_without_depth_maps_is_one_line_naming_the_view_transform(real_vod):
    cfg = _on(real_vod, *ORACLE, "dataset.radar=radar")
    with pytest.raises(ConfigError) as e:
        open_split(cfg, "train")
    msg = str(e.value)
    assert msg.startswith("view_transform=oracle_depth: expected a dataset with true depth maps") and "depth_2" in msg
    assert "\n" not in msg
    assert len(open_split(_on(real_vod, "dataset.radar=radar"), "train")) > 0  # the other plugins need none


def test_lxl_r_draws_the_same_data_order_and_augmentation_as_lxl(synth_vod):
    """Same seed: the same epoch order (EpochSampler: seed and epoch only) and, frame by frame, the same flip and
    the same points, boxes and calibration for the radar-only model (which loads no images) as for LXL."""
    lxl, lxl_r = _on(synth_vod), _on(synth_vod, "model=lxl_r")
    assert lxl.model.point_flip_prob == lxl_r.model.point_flip_prob > 0
    a = build_dataset(lxl, "train", True, _stats(lxl), seed=3)
    b = build_dataset(lxl_r, "train", True, _stats(lxl_r), seed=3)
    assert a.reader.images and not b.reader.images and len(a) == len(b) > 2
    flipped = set()
    for epoch in (0, 1):
        a.set_epoch(epoch)
        b.set_epoch(epoch)
        assert EpochSampler(len(a), 3, epoch, True).indices() == EpochSampler(len(b), 3, epoch, True).indices()
        for i in range(len(a)):
            x, y = a[i], b[i]
            assert np.array_equal(x.points, y.points) and np.array_equal(x.boxes, y.boxes), (epoch, i)
            assert np.array_equal(x.cam_T_radar, y.cam_T_radar) and x.names == y.names
            flipped.add(not np.array_equal(x.cam_T_radar, a.reader[i].cam_T_radar))
    assert flipped == {True, False}  # the flip happened to some frames, not all: the comparison saw both
