"""Oracles for ``oracle_depth`` and its input: the true depth per level (``lxl.model.true_depth_levels``) against a
naive loop over the documented rule, by hand on a placed object, the plugin as ``depth_sampling`` fed the one-hot,
features lifted only near their true depth, and the detector reading the batch's depth maps."""

import dataclasses
import math

import pytest
import torch

from lxl.api import build_model, compose
from lxl.model import true_depth_levels
from lxl.testing import hand_rig, make_batch, plugin_from_yaml
from lxl.view_transform import ViewTransformInput
from lxl.view_transform.lift import project_voxels

RIG = hand_rig()  # u = 128 - 200 y / x, v = 64 + 200 (1 - z) / x, d = x; 256 x 128 image; 30 bins of 1 m
IMG_T_RADAR, IMAGE_HW, GRID = RIG.img_T_radar, RIG.image_hw, RIG.grid


def naive_true_depth(depth_map, map_wh, image_wh, image_hw, level_hw, grid):
    """The rule of ``true_depth_levels`` for one camera, loop by loop: (D, h, w) one-hot."""
    (wd, hd), (w_img, h_img), (h, w) = map_wh, image_wh, level_hw
    fx, fy = w_img / wd, h_img / hd
    sy, sx = image_hw[0] / h, image_hw[1] / w
    best = [[math.inf] * w for _ in range(h)]
    for i in range(hd):
        for j in range(wd):
            d = float(depth_map[i, j])
            if d > 0:
                r, c = math.floor((i + 0.5) * fy / sy), math.floor((j + 0.5) * fx / sx)
                best[r][c] = min(best[r][c], d)
    out = torch.zeros(grid.depth_bins, h, w)
    for r in range(h):
        for c in range(w):
            cu, cv = (c + 0.5) * sx, (r + 0.5) * sy
            if cu < w_img and cv < h_img:  # the depth pixel under the cell's centre
                d = float(depth_map[math.floor(cv / fy), math.floor(cu / fx)])
                if d > 0:
                    best[r][c] = min(best[r][c], d)
            k = math.floor(best[r][c] / grid.depth_bin_size) if math.isfinite(best[r][c]) else grid.depth_bins
            if k < grid.depth_bins:
                out[k, r, c] = 1
    return out


def test_true_depth_equals_a_naive_loop():
    """Two frames of different image and map sizes in one batch (padding), maps finer, as fine as and coarser than
    the levels, non-integer image / map ratios, holes, depths beyond max_depth."""
    g = torch.Generator().manual_seed(0)
    image_hw = (64, 96)  # padded input
    # (image (W, H), map (W', H')) of frame 0; frame 1 is a smaller image with a 1:2 map (padded in the batch)
    cases = [((96, 64), (48, 32)), ((90, 60), (37, 23)), ((96, 64), (192, 128)), ((80, 56), (7, 5))]
    levels = [(8, 12), (4, 6), (2, 3)]  # strides 8, 16, 32
    for case in cases:
        frames = [case, ((60, 40), (30, 20))]
        maps = torch.zeros(2, 1, max(f[1][1] for f in frames), max(f[1][0] for f in frames))  # zero padding
        for b, (_, (w, h)) in enumerate(frames):
            m = torch.rand(h, w, generator=g) * 40  # up to 40 m (max_depth 30: some beyond)
            m[torch.rand(h, w, generator=g) < 0.2] = 0  # holes
            maps[b, 0, :h, :w] = m
        got = true_depth_levels(maps, torch.tensor([f[1] for f in frames]), torch.tensor([f[0] for f in frames]),
                                image_hw, levels, GRID)
        for lvl, (h, w) in enumerate(levels):
            assert got[lvl].shape == (2, 1, GRID.depth_bins, h, w)
            for b, (img_wh, map_wh) in enumerate(frames):
                want = naive_true_depth(maps[b, 0], map_wh, img_wh, image_hw, (h, w), GRID)
                torch.testing.assert_close(got[lvl][b, 0], want, msg=f"{img_wh} {map_wh} level {lvl} frame {b}")
        assert 0 < float(got[0].sum()) < 2 * 8 * 12  # some cells have no depth, most have one


def test_a_placed_object_by_hand():
    """A 2 x 2 block at 7.4 m in front of a 20.5 m background, on a 1:1 map of a 32 x 16 image, stride-8 level: the
    cell holding the object takes its depth (bin 7), the others the background's (bin 20), the sky none."""
    m = torch.full((1, 1, 16, 32), 20.5)
    m[0, 0, :4] = 0  # sky: the top rows (cells of row 0 keep the background below it)
    m[0, 0, 9:11, 17:19] = 7.4  # pixels 17-18 x 9-10: level cell (row 1, col 2)
    m[0, 0, :8, 24:] = 0  # no depth at all in cell (row 0, col 3)
    (oh,) = true_depth_levels(m, torch.tensor([[32, 16]]), torch.tensor([[32, 16]]), (16, 32), [(2, 4)], GRID)
    bins = oh[0, 0].argmax(0)
    has = oh[0, 0].sum(0)
    assert has.tolist() == [[1, 1, 1, 0], [1, 1, 1, 1]]
    assert bins[1, 2] == 7 and bins[0, 0] == bins[1, 0] == bins[0, 2] == bins[1, 3] == 20


def _inputs(true_depth, c=3, strides=(8, 16), seed=0):
    g = torch.Generator().manual_seed(seed)
    feats = [torch.randn(1, 1, c, 128 // s, 256 // s, generator=g, dtype=torch.float64) for s in strides]
    return ViewTransformInput(image_feats=tuple(feats), image_shape=IMAGE_HW, img_T_radar=IMG_T_RADAR.double(),
                              true_depth=tuple(true_depth))


@pytest.mark.parametrize("impl", ["fast", "literal"])
def test_the_plugin_is_depth_sampling_fed_the_true_depth(impl):
    m = 3 + torch.rand(1, 1, 64, 128, generator=torch.Generator().manual_seed(1), dtype=torch.float64) * 30
    td = true_depth_levels(m, torch.tensor([[128, 64]]), torch.tensor([[256, 128]]), IMAGE_HW, [(16, 32), (8, 16)],
                           GRID)
    inp = _inputs([t.double() for t in td])
    torch.manual_seed(0)
    oracle = plugin_from_yaml("oracle_depth", GRID, 3, (8, 16), out_channels=5, impl=impl).double().eval()
    ref = plugin_from_yaml("depth_sampling", GRID, 3, (8, 16), out_channels=5, impl=impl).double().eval()
    ref.load_state_dict(oracle.state_dict())  # the same modules: the height compression alone
    got = oracle(inp)
    want = ref(ViewTransformInput(image_feats=inp.image_feats, image_shape=IMAGE_HW, img_T_radar=inp.img_T_radar,
                                  depth=inp.true_depth))
    torch.testing.assert_close(got.voxels, want.voxels, rtol=0, atol=0)
    torch.testing.assert_close(got.bev, want.bev, rtol=0, atol=0)
    assert float(got.voxels.abs().sum()) > 0


def test_features_are_lifted_only_within_a_bin_of_their_true_depth():
    """Every feature cell of the one level at a true depth of 10.3 m (bin 10): a voxel receives features only if its
    centre's camera depth is within one bin (the trilinear taps of bin 10: centres 9.5 .. 11.5 m)."""
    td = true_depth_levels(torch.full((1, 1, 128, 256), 10.3), torch.tensor([[256, 128]]),
                           torch.tensor([[256, 128]]), IMAGE_HW, [(16, 32)], GRID)
    vt = plugin_from_yaml("oracle_depth", GRID, 3, (8,), out_channels=5, impl="literal").double()
    vox = vt(_inputs([td[0].double()], strides=(8,))).voxels  # (1, 3, Z, Y, X)
    proj = project_voxels(GRID, IMG_T_RADAR, IMAGE_HW)
    d = proj.metric_depth[0, 0].reshape(GRID.nz, GRID.ny, GRID.nx)
    lifted = vox[0].abs().sum(0) > 0  # (Z, Y, X)
    assert bool(lifted.any()) and bool(((d[lifted] > 9.5) & (d[lifted] < 11.5)).all())
    near = proj.mask[0, 0].reshape(lifted.shape) & (d > 9.6) & (d < 11.4)  # in view, well inside the taps
    assert int(near.sum()) > 10 and bool(lifted[near].all())


def test_the_detector_bins_the_batch_depth_maps():
    cfg = compose(["experiment=smoke", "view_transform=oracle_depth"])
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    assert model.camera.depth_head is None  # no depth net: the depth is the data's
    batch = make_batch(cfg, batch_size=2)
    assert batch.depth_maps is not None and tuple(batch.depth_map_sizes[0].tolist()) == batch.depth_maps.shape[:1:-1]
    with torch.no_grad():
        ref = model.features(batch)[0].image_bev
        farther = model.features(dataclasses.replace(batch, depth_maps=batch.depth_maps + 3))[0]
    assert torch.isfinite(ref).all() and float((farther.image_bev - ref).abs().max()) > 0
    no_maps = dataclasses.replace(batch, depth_maps=None, depth_map_sizes=None)
    with pytest.raises(ValueError, match="view transform 'oracle_depth' needs the true depth: the batch has no depth"):
        model.features(no_maps)
