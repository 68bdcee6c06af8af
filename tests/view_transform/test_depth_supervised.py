"""Oracles for ``depth_supervised``: radar depth targets by hand, the BEVDepth BCE by hand, the lift equal to
``depth_sampling``'s, the plugin contract and one training step."""

import math

import pytest
import torch

from lxl.api import build_model, compose
from lxl.geometry.grid import Grid
from lxl.testing import check_view_transform, hand_rig, make_batch, make_view_transform_input, plugin_from_yaml
from lxl.view_transform import VIEW_TRANSFORMS, ViewTransformInput
from lxl.view_transform.depth_supervised import (
    DepthSupervised,
    depth_bce,
    downsample_min_depth,
    pixel_depth_map,
    radar_depth_targets,
)

# The hand calibration (lxl.testing.HandRig): camera 1 m above the radar looking along +x
# (x_cam = -y, y_cam = 1 - z, z_cam = x), f = 200 px, principal point (128, 64), image 256 x 128.
# So u = 128 + 200 * (-y) / x, v = 64 + 200 * (1 - z) / x, d = x.
# 15 depth bins of 2 m over [0, 30): bin = floor(d / 2)
RIG = hand_rig(depth_bins=15)
CAM_T_RADAR, IMG_T_RADAR, IMAGE_HW, GRID = RIG.cam_T_radar, RIG.img_T_radar, RIG.image_hw, RIG.grid


def point_at(u: float, v: float, d: float) -> list[float]:
    """The radar point (x, y, z, rcs) that the hand calibration projects to pixel (u, v) at depth d."""
    return [d, -(u - 128) * d / 200, 1 - (v - 64) * d / 200, 0.0]


def targets(points, strides=(8, 16), mask=None):
    pts = torch.tensor(points, dtype=torch.float64).reshape(1, -1, 4)  # (B=1, P, 4)
    m = torch.ones(pts.shape[:2], dtype=torch.bool) if mask is None else torch.tensor([mask])
    return radar_depth_targets(pts, m, IMG_T_RADAR.double(), IMAGE_HW, strides, GRID)


def test_target_of_a_hand_placed_point():
    # x = 10.5, y = -0.55125, z = 0.44875 -> u = 128 + 200 * 0.55125 / 10.5 = 138.5, v = 64 + 200 * 0.55125 / 10.5
    # = 74.5 -> pixel (row 74, col 138); stride 8: cell (9, 17), stride 16: cell (4, 8); d = 10.5 -> bin 5
    (d8, oh8, valid8), (d16, oh16, valid16) = targets([[10.5, -0.55125, 0.44875, 0.0]])
    full = pixel_depth_map(torch.tensor([[[10.5, -0.55125, 0.44875, 0.0]]]), torch.tensor([[True]]), IMG_T_RADAR,
                           IMAGE_HW, GRID.max_depth)
    assert full.shape == (1, 1, 128, 256)
    assert full[0, 0, 74, 138] == pytest.approx(10.5) and int((full > 0).sum()) == 1
    assert d8.shape == (1, 1, 16, 32) and d16.shape == (1, 1, 8, 16)
    assert d8[0, 0, 9, 17] == pytest.approx(10.5) and int(valid8.sum()) == 1 and bool(valid8[0, 0, 9, 17])
    assert d16[0, 0, 4, 8] == pytest.approx(10.5) and int(valid16.sum()) == 1
    assert oh8.shape == (1, 1, 15, 16, 32)
    assert oh8[0, 0, :, 9, 17].tolist() == [1.0 if k == 5 else 0.0 for k in range(15)]
    assert float(oh8.sum()) == 1.0 and float(oh16[0, 0, 5, 4, 8]) == 1.0


def test_two_points_on_one_pixel_average():
    (d8, oh8, _), = targets([point_at(138.2, 74.7, 10.0), point_at(138.9, 74.1, 14.0)], strides=(8,))
    assert d8[0, 0, 9, 17] == pytest.approx(12.0)  # mean of 10 and 14 -> bin 6
    assert float(oh8[0, 0, 6, 9, 17]) == 1.0 and float(oh8.sum()) == 1.0


def test_two_pixels_in_one_patch_take_the_nearest():
    pts = [point_at(137.5, 73.5, 20.0), point_at(142.5, 78.5, 12.0)]  # pixels (73, 137), (78, 142): one s8 patch
    full = pixel_depth_map(torch.tensor([pts]), torch.ones(1, 2, dtype=torch.bool), IMG_T_RADAR, IMAGE_HW, 30.0)
    assert full[0, 0, 73, 137] == pytest.approx(20.0) and full[0, 0, 78, 142] == pytest.approx(12.0)
    (d8, oh8, valid8), = targets(pts, strides=(8,))
    assert d8[0, 0, 9, 17] == pytest.approx(12.0) and int(valid8.sum()) == 1  # min of the patch, bin 6
    assert float(oh8[0, 0, 6, 9, 17]) == 1.0


def test_downsampling_ignores_empty_pixels_and_pads():
    m = torch.zeros(1, 1, 3, 5)
    m[0, 0, 0, 1], m[0, 0, 1, 0], m[0, 0, 2, 4] = 7.0, 3.0, 5.0
    # stride 2 -> ceil: 2 x 3 cells; cell (0, 0) holds 7 and 3 -> 3; cell (1, 2) holds only 5; others empty
    assert downsample_min_depth(m, 2)[0, 0].tolist() == [[3.0, 0.0, 0.0], [0.0, 0.0, 5.0]]


@pytest.mark.parametrize("point, mask", [
    (point_at(100.5, 60.5, 31.0), True),  # beyond max_depth (30 m)
    ([-5.0, 0.0, 0.0, 0.0], True),  # behind the camera
    (point_at(300.5, 60.5, 10.0), True),  # right of the image
    (point_at(100.5, -3.5, 10.0), True),  # above the image
    (point_at(100.5, 60.5, 10.0), False),  # a padding slot
])
def test_points_that_give_no_target(point, mask):
    for d, oh, valid in targets([point], mask=[mask]):
        assert not valid.any() and float(d.abs().sum()) == 0 and float(oh.sum()) == 0


def test_pixel_map_equals_a_naive_loop_on_random_points():
    g = torch.Generator().manual_seed(0)
    p = 200
    pts = torch.stack([torch.rand(p, generator=g) * 40 - 5, torch.randn(p, generator=g) * 3,
                       torch.randn(p, generator=g), torch.randn(p, generator=g)], -1).double()  # (P, 4)
    pts[:40] = torch.tensor(point_at(150.5, 70.5, 11.0), dtype=torch.float64) + 0.01 * pts[:40]  # a few pile up
    mask = torch.rand(p, generator=g) > 0.1
    sums, counts = {}, {}
    for (x, y, z, _), keep in zip(pts.tolist(), mask.tolist()):
        if not keep or x <= 1e-5 or x >= 30:
            continue
        u, v = 128 + 200 * -y / x, 64 + 200 * (1 - z) / x
        if 0 <= u < 256 and 0 <= v < 128:
            key = (math.floor(v), math.floor(u))
            sums[key] = sums.get(key, 0.0) + x
            counts[key] = counts.get(key, 0) + 1
    expected = torch.zeros(128, 256, dtype=torch.float64)
    for key, s in sums.items():
        expected[key] = s / counts[key]
    got = pixel_depth_map(pts[None], mask[None], IMG_T_RADAR.double(), IMAGE_HW, 30.0)[0, 0]
    assert len(sums) > 20
    torch.testing.assert_close(got, expected)


# --- the loss ------------------------------------------------------------------------------------------------
SMALL_K = torch.tensor([[16.0, 0, 16, 0], [0, 16, 8, 0], [0, 0, 1, 0], [0, 0, 0, 1]])  # 32 x 16 image, f = 16
SMALL_GRID = Grid(pcr=(0.0, -6.4, -2.0, 25.6, 6.4, 2.0), pillar_size=(0.4, 0.4), bev_stride=2, z_bins=5, depth_bins=3,
                  max_depth=30.0)


def tiny_input(probs, points, mask):
    """Stride-8 level of a 32 x 16 image: a 2 x 4 feature map, 3 depth bins of 10 m."""
    b = probs.shape[0]
    return ViewTransformInput(
        image_feats=(torch.zeros(b, 1, 1, 2, 4),), image_shape=(16, 32),
        img_T_radar=(SMALL_K @ CAM_T_RADAR).expand(b, 1, 4, 4), depth=(probs,), depth_logits=(probs.log(),),
        radar_points=torch.tensor(points).reshape(b, -1, 4), radar_points_mask=torch.tensor(mask).reshape(b, -1))


def small_point(u, v, d):
    return [d, -(u - 16) * d / 16, 1 - (v - 8) * d / 16, 0.0]


def test_loss_equals_a_hand_computed_bce():
    # A at (u, v) = (20.5, 4.5), d = 15 -> cell (0, 2), bin 1; B at (3.5, 12.5), d = 25 -> cell (1, 0), bin 2
    pts = [small_point(20.5, 4.5, 15.0), small_point(3.5, 12.5, 25.0)]
    probs = torch.softmax(torch.randn(1, 1, 3, 2, 4, generator=torch.Generator().manual_seed(1)), dim=2)
    vt = plugin_from_yaml("depth_supervised", SMALL_GRID, 1, (8,), out_channels=4, num_convs=1)
    loss = vt.depth_loss(tiny_input(probs, pts, [True, True]))
    pa, pb = probs[0, 0, :, 0, 2].tolist(), probs[0, 0, :, 1, 0].tolist()
    bce_a = -(math.log(1 - pa[0]) + math.log(pa[1]) + math.log(1 - pa[2]))
    bce_b = -(math.log(1 - pb[0]) + math.log(1 - pb[1]) + math.log(pb[2]))
    assert float(loss) == pytest.approx(3.0 * (bce_a + bce_b) / 2, rel=1e-5)


def test_loss_is_zero_safe_and_frames_without_points_add_nothing():
    pts = [small_point(20.5, 4.5, 15.0), small_point(3.5, 12.5, 25.0)]
    logits = torch.randn(2, 1, 3, 2, 4, generator=torch.Generator().manual_seed(2), requires_grad=True)
    probs = torch.softmax(logits, dim=2)
    vt = plugin_from_yaml("depth_supervised", SMALL_GRID, 1, (8,), out_channels=4, num_convs=1)
    one = vt.depth_loss(tiny_input(probs[:1], pts, [True, True]))
    # frame 1 has no real points: the loss is frame 0's (normalised by frame 0's two target pixels)
    two = vt.depth_loss(tiny_input(probs, pts + pts, [True, True, False, False]))
    torch.testing.assert_close(two, one)
    none = vt.depth_loss(tiny_input(probs, pts + pts, [False] * 4))
    assert float(none.detach()) == 0.0
    none.backward()
    assert torch.isfinite(logits.grad).all() and float(logits.grad.abs().sum()) == 0


def test_loss_weight_and_gradient_reach_the_depth_logits_only_where_targets_are():
    cfg = compose(["experiment=smoke", "view_transform=depth_supervised"])
    inp, grid = make_view_transform_input(cfg, in_channels=4)
    kw = dict(grid=grid, in_channels=4, strides=(8, 16, 32), out_channels=6, num_convs=1)
    plain = plugin_from_yaml("depth_supervised", **kw, depth_loss_weight=1.0).depth_loss(inp)
    weighted = plugin_from_yaml("depth_supervised", **kw).depth_loss(inp)  # the YAML's weight
    assert float(plain.detach()) > 0
    torch.testing.assert_close(weighted, 3.0 * plain)
    levels = radar_depth_targets(inp.radar_points, inp.radar_points_mask, inp.img_T_radar, inp.image_shape,
                                 (8, 16, 32), grid)
    per_level = [depth_bce(p, oh, valid) for p, (_, oh, valid) in zip(inp.depth, levels)]
    torch.testing.assert_close(plain, sum(per_level) / 3)  # the mean over the levels
    weighted.backward()
    for logits, (_, _, valid) in zip(inp.depth_logits, levels):
        g = logits.grad.abs().sum(2)  # (B, N, h, w)
        assert valid.any() and bool((g[valid] > 0).all()) and float(g[~valid].sum()) == 0


def test_bev_equals_depth_sampling_for_the_same_weights():
    cfg = compose(["experiment=smoke"])
    inp, grid = make_view_transform_input(cfg, in_channels=4)
    kw = dict(grid=grid, in_channels=4, strides=(8, 16, 32), out_channels=6, num_convs=2)
    ref = plugin_from_yaml("depth_sampling", **kw).eval()
    vt = plugin_from_yaml("depth_supervised", **kw).eval()
    vt.load_state_dict(ref.state_dict())
    with torch.no_grad():
        a, b = ref(inp), vt(inp)
    torch.testing.assert_close(b.voxels, a.voxels, rtol=0, atol=0)
    torch.testing.assert_close(b.bev, a.bev, rtol=0, atol=0)
    assert set(b.aux_losses) == {"vt/depth"} and torch.isfinite(b.aux_losses["vt/depth"])


def test_contract_with_the_yaml_options():
    cfg = compose(["experiment=smoke", "view_transform=depth_supervised"])
    assert cfg.view_transform.name == "depth_supervised" and cfg.view_transform.depth_loss_weight == 3.0
    report = check_view_transform(VIEW_TRANSFORMS.get("depth_supervised"), cfg, cfg.view_transform)
    assert report["aux_losses"] == ["vt/depth"] and report["out_shape"] == (2, 6, 40, 40)


def test_model_trains_a_step_and_logs_the_depth_loss():
    cfg = compose(["experiment=smoke", "view_transform=depth_supervised"])
    torch.manual_seed(0)
    model = build_model(cfg)
    assert isinstance(model.camera.view_transform, DepthSupervised)
    losses = model.loss(make_batch(cfg, batch_size=2))
    assert "vt/depth" in losses and float(losses["vt/depth"].detach()) > 0 and torch.isfinite(losses["loss"])
    losses["loss"].backward()
    grads = [p.grad for p in model.camera.depth_head.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads) and any(g.abs().sum() > 0 for g in grads)
