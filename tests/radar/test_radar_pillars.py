"""Pillarisation, pillar features and scatter (lxl.radar.pillars) against literal oracles."""

import math

import numpy as np
import pytest
import torch

from lxl.radar.pillars import PFNLayer, PillarEncoder, PillarFeatureNet, PointPillarsScatter, hard_pillarize


def loop_pillarize(points, mask, grid, max_points, max_pillars):
    """Naive mmcv ``hard_voxelize`` (one frame at a time, one point at a time), batch index prepended.

    Returns a list of ``((b, z, y, x), [point rows])`` in output order.
    """
    x0, y0, z0, _, _, z1 = grid.pcr
    lo = np.array([x0, y0, z0], dtype=np.float32)
    size = np.array([*grid.pillar_size, z1 - z0], dtype=np.float32)
    n = (grid.pillar_nx, grid.pillar_ny, 1)
    result = []
    for b in range(points.shape[0]):
        pillars: dict[tuple[int, int, int], list] = {}
        for p in range(points.shape[1]):
            if not mask[b, p]:
                continue
            row = points[b, p].numpy()
            idx = []
            for j in range(3):
                c = math.floor(float((np.float32(row[j]) - lo[j]) / size[j]))
                if c < 0 or c >= n[j]:
                    break
                idx.append(c)
            else:
                key = (idx[2], idx[1], idx[0])  # (z, y, x)
                if key not in pillars:
                    if len(pillars) >= max_pillars:
                        continue
                    pillars[key] = []
                if len(pillars[key]) < max_points:
                    pillars[key].append(row)
        result += [((b, *key), rows) for key, rows in pillars.items()]  # dicts keep insertion order
    return result


def assert_matches_oracle(out, expected, T, F):
    assert out.points.shape == (len(expected), T, F)
    assert out.coords.dtype == torch.int32 and out.coords.shape == (len(expected), 4)
    assert out.coords.tolist() == [list(c) for c, _ in expected]
    assert out.num_points.tolist() == [len(rows) for _, rows in expected]
    for m, (_, rows) in enumerate(expected):
        k = len(rows)
        torch.testing.assert_close(out.points[m, :k], torch.from_numpy(np.stack(rows)), rtol=0, atol=0)
        assert not out.points[m, k:].any()


@pytest.mark.parametrize(("max_points", "max_pillars"), [(3, 40), (10, 16000), (1, 5)])
def test_matches_loop_oracle(tiny_grid, random_batch, max_points, max_pillars):
    # 20 x 20 pillars and up to 400 points: many shared pillars, out-of-range points, binding caps
    points, mask = random_batch(tiny_grid, [400, 37, 0, 250], seed=1)
    out = hard_pillarize(points, mask, tiny_grid, max_points, max_pillars)
    expected = loop_pillarize(points, mask, tiny_grid, max_points, max_pillars)
    assert_matches_oracle(out, expected, max_points, 7)
    assert len(expected) > 0
    per_frame = torch.bincount(out.coords[:, 0].long(), minlength=4)
    assert per_frame.max() <= max_pillars and out.num_points.max() <= max_points
    if max_pillars == 40:  # the caps bind in this case
        assert per_frame[0] == 40 and out.num_points.max() == max_points


def test_oracle_on_vod_grid(vod_grid, random_batch):
    points, mask = random_batch(vod_grid, [600, 300], margin=0.05, seed=2)
    out = hard_pillarize(points, mask, vod_grid, 10, 16000)
    assert_matches_oracle(out, loop_pillarize(points, mask, vod_grid, 10, 16000), 10, 7)


def test_first_come_first_served_order(tiny_grid):
    # pillars A, B, A, C, A: output A (3 points, in order), B, C
    a, b, c = (0.05, 0.05), (1.0, 0.5), (3.0, -1.5)
    xy = [a, b, (0.1, 0.1), c, (0.02, 0.15)]
    points = torch.tensor([[[x, y, 0.0, float(i)] for i, (x, y) in enumerate(xy)]])
    out = hard_pillarize(points, torch.ones(1, 5, dtype=torch.bool), tiny_grid, 10, 100)
    assert out.coords[:, 3].tolist() == [0, 6, 18]  # x index: floor(x / 0.16)
    assert out.num_points.tolist() == [3, 1, 1]
    assert out.points[0, :3, 3].tolist() == [0.0, 2.0, 4.0]  # arrival order kept inside a pillar
    # with a pillar cap of 2, C is dropped but A still collects its late point
    out2 = hard_pillarize(points, torch.ones(1, 5, dtype=torch.bool), tiny_grid, 10, 2)
    assert out2.coords[:, 3].tolist() == [0, 6] and out2.num_points.tolist() == [3, 1]


def test_deterministic(tiny_grid, random_batch):
    points, mask = random_batch(tiny_grid, [300, 200], seed=3)
    a = hard_pillarize(points, mask, tiny_grid, 4, 30)
    b = hard_pillarize(points.clone(), mask.clone(), tiny_grid, 4, 30)
    for x, y in zip(a, b):
        assert torch.equal(x, y)


def test_range_boundaries(vod_grid):
    # mmcv: kept iff 0 <= floor((p - min) / size) < n on x, y and z (z: one bin over [-3, 2))
    cases = [
        ((0.0, 0.0, 0.0), True),  # x at its minimum
        ((-1e-4, 0.0, 0.0), False),
        ((51.2, 0.0, 0.0), False),  # x at its maximum is out
        ((51.19, 0.0, 0.0), True),
        ((10.0, -25.6, 0.0), True),
        ((10.0, 25.6, 0.0), False),
        ((10.0, 25.59, 0.0), True),
        ((10.0, 0.0, -3.0), True),
        ((10.0, 0.0, -3.001), False),
        ((10.0, 0.0, 2.0), False),
        ((10.0, 0.0, 1.999), True),
        ((float("nan"), 0.0, 0.0), False),
    ]
    points = torch.tensor([[list(p) for p, _ in cases]])
    # put every case in its own pillar: offset y by a distinct multiple of 0.32 where y is free
    for i, ((_, y, _), _) in enumerate(cases):
        if y == 0.0:
            points[0, i, 1] = -20.0 + 0.32 * i + 0.05
    out = hard_pillarize(points, torch.ones(1, len(cases), dtype=torch.bool), vod_grid, 10, 100)
    kept_y = sorted(out.points[:, 0, 1].tolist())
    expected_y = sorted(points[0, i, 1].item() for i, (_, keep) in enumerate(cases) if keep)
    assert kept_y == pytest.approx(expected_y)
    assert (out.coords[:, 1] == 0).all()
    # the extreme cells
    assert out.coords[:, 3].min() == 0 and out.coords[:, 3].max() == 319
    assert out.coords[:, 2].min() == 0 and out.coords[:, 2].max() == 319


def test_masked_and_padding_points_are_ignored(tiny_grid):
    # zero padding lies inside the range (origin), so the mask alone must exclude it
    points = torch.zeros(2, 4, 3)
    points[0, 0] = torch.tensor([1.0, 0.3, 0.0])
    mask = torch.tensor([[True, False, False, False], [False, False, False, False]])
    out = hard_pillarize(points, mask, tiny_grid, 10, 10)
    assert out.coords.tolist() == [[0, 0, 11, 6]]  # y: floor((0.3 + 1.6) / 0.16) = 11; x: floor(1 / 0.16) = 6


def test_plus_x_is_a_larger_x_index(vod_grid):
    points = torch.tensor([[[10.0, 0.0, 0.0], [20.0, 0.0, 0.0], [20.0, 5.0, 0.0]]])
    out = hard_pillarize(points, torch.ones(1, 3, dtype=torch.bool), vod_grid, 10, 100)
    (_, _, y0, x0), (_, _, y1, x1), (_, _, y2, x2) = out.coords.tolist()
    assert x1 > x0 and y1 == y0 and y2 > y1 and x2 == x1
    assert (x0, y0) == (62, 160)  # floor(10 / 0.16) = 62 (62.5), floor(25.6 / 0.16) = 160


def test_empty_inputs(tiny_grid):
    for points, mask in [(torch.zeros(2, 0, 5), torch.zeros(2, 0, dtype=torch.bool)),
                         (torch.zeros(2, 3, 5), torch.zeros(2, 3, dtype=torch.bool))]:
        out = hard_pillarize(points, mask, tiny_grid, 10, 10)
        assert out.points.shape == (0, 10, 5) and out.num_points.shape == (0,) and out.coords.shape == (0, 4)


def test_decorate_hand_example(vod_grid, paper_radar):
    # a 2-point pillar at x index 6 (x in [0.96, 1.12)) and y index 163 (y in [0.48, 0.64))
    pfn = PillarFeatureNet(4, vod_grid, paper_radar["pillar"]["feat_channels"])
    points = torch.tensor([[[1.0, 0.5, 0.0, 7.0], [1.1, 0.6, -1.0, 8.0]]])
    pillars = hard_pillarize(points, torch.ones(1, 2, dtype=torch.bool), vod_grid, 10, 100)
    assert pillars.coords.tolist() == [[0, 0, 163, 6]]
    feats = pfn.decorate(*pillars)
    assert feats.shape == (1, 10, 10)
    # mean (1.05, 0.55, -0.5); centre (6 * 0.16 + 0.08, 163 * 0.16 + 0.08 - 25.6, 0 * 5 + 2.5 - 3) = (1.04, 0.56, -0.5)
    expected = torch.tensor([
        [1.0, 0.5, 0.0, 7.0, -0.05, -0.05, 0.5, -0.04, -0.06, 0.5],
        [1.1, 0.6, -1.0, 8.0, 0.05, 0.05, -0.5, 0.06, 0.04, -0.5],
    ])
    torch.testing.assert_close(feats[0, :2], expected, atol=1e-5, rtol=0)
    assert not feats[0, 2:].any()  # padding slots zeroed


def test_pfn_layer_matches_formula_in_train_mode():
    # mmdet3d: BN statistics over every (pillar, slot), padding slots included; max over all slots
    torch.manual_seed(0)
    layer = PFNLayer(5, 8, last_layer=True).train()
    x = torch.randn(6, 4, 5)
    x[:, 2:] = 0.0
    y = x @ layer.linear.weight.T  # (M, T, 8)
    mean = y.mean(dim=(0, 1))
    var = y.var(dim=(0, 1), unbiased=False)
    expected = torch.relu((y - mean) / torch.sqrt(var + 1e-3)).max(dim=1).values
    torch.testing.assert_close(layer(x), expected, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(layer.norm.running_mean, 0.01 * mean, atol=1e-6, rtol=1e-5)  # momentum 0.01


def test_pfn_multi_layer_widths(vod_grid):
    pfn = PillarFeatureNet(7, vod_grid, feat_channels=(32, 64))
    assert pfn.out_channels == 64
    assert [layer.linear.weight.shape for layer in pfn.pfn_layers] == [(16, 13), (64, 32)]
    pillars = hard_pillarize(torch.tensor([[[1.0, 0.0, 0.0, 0, 0, 0, 0]]]), torch.ones(1, 1, dtype=torch.bool),
                             vod_grid, 10, 10)
    assert pfn.eval()(*pillars).shape == (1, 64)
    with pytest.raises(ValueError, match="must be even"):
        PillarFeatureNet(7, vod_grid, feat_channels=(33, 64))


def test_scatter_places_features():
    scatter = PointPillarsScatter(ny=4, nx=5)
    feats = torch.tensor([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    coords = torch.tensor([[0, 0, 1, 3], [1, 0, 2, 0], [1, 0, 3, 4]], dtype=torch.int32)
    bev = scatter(feats, coords, batch_size=2)
    assert bev.shape == (2, 2, 4, 5)
    expected = torch.zeros(2, 2, 4, 5)
    expected[0, :, 1, 3] = feats[0]
    expected[1, :, 2, 0] = feats[1]
    expected[1, :, 3, 4] = feats[2]
    assert torch.equal(bev, expected)


def test_encoder_shape_empty_frames_and_batch_independence(tiny_grid, random_batch, paper_radar):
    torch.manual_seed(0)
    enc = PillarEncoder(7, tiny_grid, **{**paper_radar["pillar"], "max_points_per_pillar": 5,
                                          "max_pillars": (30, 60)}).eval()
    points, mask = random_batch(tiny_grid, [120, 0, 40], seed=4)
    bev = enc(points, mask)
    assert bev.shape == (3, enc.out_channels, 20, 20) and enc.out_channels == 64
    assert not bev[1].any()  # the frame without points is empty
    # each frame equals the frame run alone (unequal point counts, padding ignored)
    for b, n in enumerate([120, 0, 40]):
        alone = enc(points[b:b + 1, :max(n, 1)], mask[b:b + 1, :max(n, 1)])
        torch.testing.assert_close(bev[b:b + 1], alone)
    # changing frame 1 does not change frame 0
    other, other_mask = random_batch(tiny_grid, [120, 90, 40], seed=5)
    other[0], other_mask[0] = points[0], mask[0]
    torch.testing.assert_close(enc(other, other_mask)[0], bev[0])


def test_encoder_all_empty_batch_train_and_eval(tiny_grid, paper_radar):
    enc = PillarEncoder(7, tiny_grid, **paper_radar["pillar"])
    for train in (True, False):
        enc.train(train)
        bev = enc(torch.zeros(2, 3, 7), torch.zeros(2, 3, dtype=torch.bool))
        assert bev.shape == (2, 64, 20, 20) and not bev.any()
    assert int(enc.pfn.pfn_layers[0].norm.num_batches_tracked) == 0


def test_train_and_eval_pillar_caps(tiny_grid, random_batch, paper_radar):
    pillar = paper_radar["pillar"]
    enc = PillarEncoder(7, tiny_grid, **{**pillar, "max_pillars": (5, 8)})
    points, mask = random_batch(tiny_grid, [300, 300], margin=0.0, seed=6)
    enc.train()
    assert enc.pillar_cap == 5
    assert torch.bincount(enc.pillarize(points, mask).coords[:, 0].long()).tolist() == [5, 5]
    enc.eval()
    assert enc.pillar_cap == 8
    assert torch.bincount(enc.pillarize(points, mask).coords[:, 0].long()).tolist() == [8, 8]
    assert PillarEncoder(7, tiny_grid, **{**pillar, "max_pillars": 7}).max_pillars == (7, 7)
    with pytest.raises(ValueError, match="max_pillars"):
        PillarEncoder(7, tiny_grid, **{**pillar, "max_pillars": (1, 2, 3)})


def test_encoder_gradients_reach_pfn(tiny_grid, random_batch, paper_radar):
    enc = PillarEncoder(7, tiny_grid, **paper_radar["pillar"]).train()
    points, mask = random_batch(tiny_grid, [50, 20], seed=7)
    enc(points, mask).sum().backward()
    grad = enc.pfn.pfn_layers[0].linear.weight.grad
    assert grad is not None and torch.isfinite(grad).all() and grad.abs().sum() > 0
