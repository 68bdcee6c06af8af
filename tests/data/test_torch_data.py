"""The collate of the true depth maps into a Batch: padded, sized, moved with the batch; all frames or none."""

import dataclasses

import numpy as np
import pytest
import torch

from lxl.api import compose
from lxl.data.torch_data import Collate
from lxl.testing import make_sample

CFG = compose(["experiment=smoke"])


def _samples(n=2):
    rng = np.random.default_rng(0)
    return [make_sample(CFG, rng, frame_id=f"{i:05d}", depth_map=False) for i in range(n)]


def test_depth_maps_are_padded_and_sized():
    a, b = _samples()
    a = a.replace(depth_map=np.full((5, 7), 3.0, np.float32))
    b = b.replace(depth_map=np.arange(12, dtype=np.float32).reshape(3, 4) + 1)
    batch = Collate(tuple(CFG.dataset.classes))([a, b])
    assert batch.depth_maps.shape == (2, 1, 5, 7) and batch.depth_maps.dtype == torch.float32
    assert batch.depth_map_sizes.tolist() == [[7, 5], [4, 3]]
    assert torch.equal(batch.depth_maps[0, 0], torch.full((5, 7), 3.0))
    assert torch.equal(batch.depth_maps[1, 0, :3, :4], torch.from_numpy(b.depth_map))
    assert float(batch.depth_maps[1, 0, 3:].abs().sum() + batch.depth_maps[1, 0, :, 4:].abs().sum()) == 0  # padding
    moved = batch.to("cpu")
    assert moved.depth_maps is not None and moved.depth_map_sizes is not None


def test_frames_without_depth_maps_give_none_and_a_mixed_batch_is_refused():
    a, b = _samples()
    batch = Collate(tuple(CFG.dataset.classes))([a, b])
    assert batch.depth_maps is None and batch.depth_map_sizes is None
    with pytest.raises(ValueError, match=r"frames \['00001'\] have no depth map but others of the batch have one"):
        Collate(tuple(CFG.dataset.classes))([a.replace(depth_map=np.ones((2, 2), np.float32)), b])


def test_make_batch_gives_depth_maps_where_the_pipeline_would():
    oracle = compose(["experiment=smoke", "view_transform=oracle_depth"])
    rng = np.random.default_rng(0)
    s = make_sample(oracle, rng)
    assert s.depth_map is not None and s.depth_map.dtype == np.float32
    assert s.depth_map.shape == (s.image_size[1] // 2, s.image_size[0] // 2)
    assert 0 < float((s.depth_map > 0).mean()) < 1  # ground (and boxes) below the horizon, nothing above it
    assert make_sample(CFG, np.random.default_rng(0)).depth_map is None  # lxl_occupancy: none
    same = make_sample(CFG, np.random.default_rng(0), depth_map=True)  # the depth map draws no random numbers
    assert dataclasses.replace(same, depth_map=None).frame_id == s.frame_id and np.array_equal(same.points, s.points)
