"""Oracles for ``crn_occupancy``: a hand-placed point's frustum cell, the voxelisation against a naive loop, an
occupancy of ones against ``lxl_occupancy``, gradients into the 3-D convs, the contract and one training step; the
sparse-conv mask (zero outside the dilated occupied cells, against a naive loop; no spreading between the blocks;
fast == literal with it); the sparse convs against dense ``conv3d`` with BatchNorm statistics over the active cells
written out."""

import math

import pytest
import torch

from lxl.api import build_model, compose
from lxl.testing import check_view_transform, hand_rig, make_batch, make_view_transform_input, plugin_from_yaml
from lxl.view_transform import VIEW_TRANSFORMS, ViewTransformInput
from lxl.view_transform.crn_occupancy import (
    CRNOccupancy,
    FrustumOccupancyNet,
    neighbour_index,
    occupied_mask,
    sparse_conv3d,
    voxelize_frustum,
)
from lxl.view_transform.lift import project_voxels

# The hand calibration (lxl.testing.HandRig): camera 1 m above the radar looking along +x
# (x_cam = -y, y_cam = 1 - z, z_cam = x), f = 200 px, principal point (128, 64), image 256 x 128.
# So u = 128 + 200 * (-y) / x, v = 64 + 200 * (1 - z) / x, d = x.
# 32 x 16 BEV of 0.8 m, 4 height bins, 30 depth bins of 1 m.
RIG = hand_rig()
IMG_T_RADAR, IMAGE_HW, GRID = RIG.img_T_radar, RIG.image_hw, RIG.grid
FEATURES = ("x", "y", "z", "rcs", "v_r")


def point_at(u: float, v: float, d: float, rcs: float = 0.0, vr: float = 0.0) -> list[float]:
    """The radar point (x, y, z, rcs, v_r) that the hand calibration projects to pixel (u, v) at depth d."""
    return [d, -(u - 128) * d / 200, 1 - (v - 64) * d / 200, rcs, vr]


def voxelize(points, mask, stride=16):
    pts = torch.tensor(points, dtype=torch.float64).reshape(1, -1, 5)  # (B=1, P, 5)
    m = torch.tensor(mask).reshape(1, -1)
    return voxelize_frustum(pts, m, IMG_T_RADAR.double(), IMAGE_HW, (128 // stride, 256 // stride), GRID)


def test_a_hand_placed_point_lands_in_its_frustum_cell():
    # x = 10.5, y = -0.55125, z = 0.44875 -> u = 128 + 200 * 0.55125 / 10.5 = 138.5, v = 74.5, d = 10.5:
    # stride 16 -> column floor(138.5 / 16) = 8, row floor(74.5 / 16) = 4, depth bin floor(10.5 / 1) = 10
    pts = [[10.5, -0.55125, 0.44875, 2.0, -1.0], point_at(143.0, 79.0, 10.9, 4.0, 3.0),  # the same cell
           point_at(100.5, 60.5, 31.0), [-5.0, 0.0, 0.0, 0.0, 0.0], point_at(300.5, 60.5, 10.0),  # dropped
           point_at(100.5, 60.5, 10.0, 9.0)]  # a padding slot
    cells = voxelize(pts, [True, True, True, True, True, False])
    assert cells.shape == (1, 1, 2 + 2, 30, 8, 16)  # (B, N, occupied + log-count + 2 features, D, h, w)
    occupied = cells[0, 0, 0].nonzero().tolist()
    assert occupied == [[10, 4, 8]]
    torch.testing.assert_close(cells[0, 0, :, 10, 4, 8], torch.tensor([1.0, math.log(3.0), 3.0, 1.0],
                                                                      dtype=torch.float64))  # mean rcs, v_r
    assert float(cells.abs().sum()) == pytest.approx(1 + math.log(3) + 3 + 1)


def test_voxelisation_equals_a_naive_loop_on_random_points():
    g = torch.Generator().manual_seed(0)
    b, p, stride = 2, 300, 8
    h, w = 128 // stride, 256 // stride
    pts = torch.stack([torch.rand(b, p, generator=g) * 40 - 5, torch.randn(b, p, generator=g) * 3,
                       torch.randn(b, p, generator=g), torch.randn(b, p, generator=g),
                       torch.randn(b, p, generator=g)], -1).double()  # (B, P, 5)
    pts[:, :60, :3] = torch.tensor(point_at(150.5, 70.5, 11.5)[:3], dtype=torch.float64) + 0.02 * pts[:, :60, :3]
    mask = torch.rand(b, p, generator=g) > 0.1
    t = IMG_T_RADAR.double().expand(b, 1, 4, 4)
    got = voxelize_frustum(pts, mask, t, IMAGE_HW, (h, w), GRID)
    expected = torch.zeros(b, 1, 4, 30, h, w, dtype=torch.float64)
    count = torch.zeros(b, 30, h, w)
    for i in range(b):
        for (x, y, z, rcs, vr), keep in zip(pts[i].tolist(), mask[i].tolist()):
            if not keep or x <= 1e-5:
                continue
            u, v, k = 128 + 200 * -y / x, 64 + 200 * (1 - z) / x, math.floor(x / 1.0)
            col, row = math.floor(u / stride), math.floor(v / stride)
            if 0 <= col < w and 0 <= row < h and 0 <= k < 30:
                count[i, k, row, col] += 1
                expected[i, 0, 2:, k, row, col] += torch.tensor([rcs, vr], dtype=torch.float64)
    nz = count > 0
    expected[:, 0, 0] = nz.double()
    expected[:, 0, 1] = torch.log1p(count.double())
    expected[:, 0, 2:] /= count.clamp(min=1)[:, None].double()
    assert int(nz.sum()) > 50 and int(count.max()) > 1
    torch.testing.assert_close(got, expected)


def _inputs(b=1, c=6, strides=(8, 16), seed=0):
    g = torch.Generator().manual_seed(seed)
    feats = [torch.randn(b, 1, c, 128 // s, 256 // s, generator=g) for s in strides]
    depth = [torch.softmax(torch.randn(b, 1, GRID.depth_bins, 128 // s, 256 // s, generator=g), 2) for s in strides]
    pts = torch.tensor([point_at(138.5, 74.5, 10.5, 1.0, 1.0)] * b).reshape(b, 1, 5)
    return ViewTransformInput(
        image_feats=tuple(feats), image_shape=IMAGE_HW, img_T_radar=IMG_T_RADAR.expand(b, 1, 4, 4), depth=tuple(depth),
        depth_logits=tuple(d.log() for d in depth), radar_points=pts,
        radar_points_mask=torch.ones(b, 1, dtype=torch.bool), point_features=FEATURES)


def test_occupancy_of_ones_reproduces_lxl_occupancy_with_ones():
    inp = _inputs()
    vt = plugin_from_yaml("crn_occupancy", GRID, 6, (8, 16), out_channels=8, point_features=FEATURES)
    lxl = plugin_from_yaml("lxl_occupancy", GRID, 6, (8, 16), out_channels=8)
    ref = lxl(ViewTransformInput(**{**inp.__dict__, "radar_occupancy": torch.ones(1, GRID.nz, GRID.ny, GRID.nx)}))
    ones = torch.ones(1, 1, GRID.depth_bins, 128 // 16, 256 // 16)
    vox = vt.lift(inp, ones)  # (1, 12, Z, Y, X)
    assert vt.compress.in_channels == 12
    # the depth half is depth_sampling's everywhere
    torch.testing.assert_close(vox[:, :6], ref.voxels[:, :6])
    # the radar half is sum_l F_l wherever the trilinear sample of the ones volume is 1, i.e. at least half a
    # frustum cell (8 px) from the image border and half a depth bin from 0 and max_depth (zero padding beyond)
    proj = project_voxels(GRID, IMG_T_RADAR, IMAGE_HW)
    u, v, d = proj.pixels[0, 0, :, 0], proj.pixels[0, 0, :, 1], proj.metric_depth[0, 0]
    inner = proj.mask[0, 0] & (u > 8) & (u < 248) & (v > 8) & (v < 120) & (d > 0.5) & (d < 29.5)
    got, want = vox[0, 6:].reshape(6, -1), ref.voxels[0, 6:].reshape(6, -1)  # (C, V)
    assert inner.sum() > 100
    torch.testing.assert_close(got[:, inner], want[:, inner])
    assert bool(((got.abs() <= want.abs() + 1e-6) | ~proj.mask[0, 0]).all())  # attenuated at the borders only
    assert float(vt.lift(inp, torch.zeros_like(ones))[:, 6:].abs().sum()) == 0


def test_gradients_reach_the_3d_convs_and_the_prior_is_low():
    cfg = compose(["experiment=smoke"])
    inp, grid = make_view_transform_input(cfg, in_channels=4)
    vt = plugin_from_yaml("crn_occupancy", grid, 4, (8, 16, 32), cfg, out_channels=6, num_convs=1)
    assert float(vt.occupancy_net.out.bias.detach()) == pytest.approx(-4.595, abs=1e-3)
    vt(inp).bev.square().mean().backward()
    convs = [m for m in vt.occupancy_net.modules() if isinstance(m, torch.nn.Conv3d)]
    assert len(convs) == 4
    for m in convs:
        assert m.weight.grad is not None and float(m.weight.grad.abs().sum()) > 0


def test_zero_point_frames_are_finite():
    cfg = compose(["experiment=smoke"])
    inp, grid = make_view_transform_input(cfg, in_channels=4)
    vt = plugin_from_yaml("crn_occupancy", grid, 4, (8, 16, 32), cfg, out_channels=6, num_convs=1).eval()
    empty = ViewTransformInput(**{**inp.__dict__, "radar_points_mask": torch.zeros_like(inp.radar_points_mask)})
    cells = vt.voxelize(empty)
    assert cells.shape == (2, 1, 6, grid.depth_bins, 10, 16) and float(cells.abs().sum()) == 0
    occ = vt.predict_occupancy(cells)
    assert torch.isfinite(occ).all() and occ.shape == (2, 1, grid.depth_bins, 10, 16)
    with torch.no_grad():
        out = vt(empty)
    assert torch.isfinite(out.bev).all() and torch.isfinite(out.voxels).all()


def test_contract_with_the_yaml_options():
    cfg = compose(["experiment=smoke", "view_transform=crn_occupancy"])
    kwargs = dict(cfg.view_transform)
    assert kwargs.pop("name") == "crn_occupancy" and kwargs["frustum_level"] == 1
    assert list(kwargs["point_features"]) == list(cfg.dataset.features)
    report = check_view_transform(VIEW_TRANSFORMS.get("crn_occupancy"), cfg, cfg.view_transform)
    assert report["out_shape"] == (2, 6, 40, 40)


def test_wrong_point_columns_fail_loudly():
    inp = _inputs()
    vod = ["x", "y", "z", "rcs", "v_r", "v_r_comp", "time"]
    vt = plugin_from_yaml("crn_occupancy", GRID, 6, (8, 16), out_channels=8, point_features=vod)  # VoD's 7 columns
    with pytest.raises(ValueError, match="point_features"):
        vt(inp)
    with pytest.raises(ValueError, match="frustum_level"):
        plugin_from_yaml("crn_occupancy", GRID, 6, (8, 16), out_channels=8, point_features=vod, frustum_level=2)


def test_model_trains_a_step():
    cfg = compose(["experiment=smoke", "view_transform=crn_occupancy"])
    torch.manual_seed(0)
    model = build_model(cfg)
    assert isinstance(model.camera.view_transform, CRNOccupancy) and model.occupancy is None
    losses = model.loss(make_batch(cfg, batch_size=2))
    assert torch.isfinite(losses["loss"])
    losses["loss"].backward()
    w = model.camera.view_transform.occupancy_net.out.weight.grad
    assert w is not None and torch.isfinite(w).all() and float(w.abs().sum()) > 0


def _random_cells(seed=0, b=2, c=4, shape=(12, 6, 10), occupied=8):
    """(B, C, D, h, w) cell inputs with ``occupied`` occupied cells per frame (channel 0 = 1 there, features random)."""
    g = torch.Generator().manual_seed(seed)
    cells = torch.zeros(b, c, *shape, dtype=torch.float64)
    for i in range(b):
        flat = torch.randperm(math.prod(shape), generator=g)[:occupied]
        k, r, q = flat // (shape[1] * shape[2]), flat // shape[2] % shape[1], flat % shape[2]
        cells[i, 0, k, r, q] = 1
        cells[i, 1:, k, r, q] = torch.randn(c - 1, occupied, generator=g, dtype=torch.float64)
    return cells


def _dilated_by_hand(cells, radius):
    """The literal rule: a cell is kept iff an occupied cell lies within Chebyshev distance ``radius``."""
    b, _, d, h, w = cells.shape
    keep = torch.zeros(b, d, h, w, dtype=torch.bool)
    for i in range(b):
        occ = cells[i, 0].nonzero().tolist()
        for k in range(d):
            for r in range(h):
                for q in range(w):
                    keep[i, k, r, q] = any(max(abs(k - a), abs(r - e), abs(q - f)) <= radius for a, e, f in occ)
    return keep


@pytest.mark.parametrize("radius", [0, 1, 2])
def test_the_occupancy_is_zero_outside_the_dilated_occupied_cells(radius):
    cells = _random_cells()
    torch.manual_seed(0)
    net = FrustumOccupancyNet(4, 8, 3, 0.01, mask_radius=radius).double()
    keep = _dilated_by_hand(cells, radius)
    torch.testing.assert_close(occupied_mask(cells, radius)[:, 0], keep.double())
    for mode in (net.train, net.eval):
        mode()
        with torch.no_grad():
            occ = net(cells)  # (B, D, h, w)
        assert float(occ[~keep].abs().max()) == 0
        assert bool((occ[keep] > 0).all()) and 0 < int(keep.sum()) < keep.numel()


def test_without_a_mask_the_dense_convs_spread_into_every_empty_cell():
    cells = _random_cells()
    torch.manual_seed(0)
    net = FrustumOccupancyNet(4, 8, 3, 0.01, mask_radius=None).double().eval()
    occ = net(cells)
    torch.testing.assert_close(occ, net.out(net.convs(cells)).sigmoid()[:, 0])  # the unmasked formula
    assert bool((occ[~_dilated_by_hand(cells, 3)] > 0).all())  # beyond the 3 blocks' reach too (BN shift, prior)


@pytest.mark.parametrize("radius, sees_only_itself", [(0, True), (None, False)])
def test_an_isolated_occupied_cell_sees_only_itself_as_with_submanifold_sparse_convs(radius, sees_only_itself):
    """Masking every block's output (not only the last) keeps the empty neighbours at zero between the convs: the
    occupancy of a cell with no occupied neighbour equals that of the same cell alone in a 1x1x1 frustum."""
    cells = torch.zeros(1, 4, 7, 7, 7, dtype=torch.float64)
    cells[0, :, 3, 3, 3] = torch.tensor([1.0, 0.7, -1.2, 0.4], dtype=torch.float64)
    torch.manual_seed(0)
    net = FrustumOccupancyNet(4, 8, 3, 0.01, mask_radius=radius).double()
    for m in net.modules():  # a BN state that shifts the empty cells
        if isinstance(m, torch.nn.BatchNorm3d):
            m.running_mean.uniform_(-1, 1)
            m.bias.data.uniform_(0.5, 1)
    net.eval()
    alone = net(cells[:, :, 3:4, 3:4, 3:4])[0, 0, 0, 0]
    assert bool(torch.isclose(net(cells)[0, 3, 3, 3], alone)) == sees_only_itself


@pytest.mark.parametrize("radius", [0, 2, None])
def test_fast_and_literal_agree_with_every_mask(radius):
    cfg = compose(["experiment=smoke", "view_transform=crn_occupancy"])
    inp, grid = make_view_transform_input(cfg, in_channels=4, dtype=torch.float64)
    torch.manual_seed(0)
    fast, literal = (plugin_from_yaml("crn_occupancy", grid, 4, (8, 16, 32), cfg, out_channels=6, impl=i,
                                      occ_mask_radius=radius).double().eval() for i in ("fast", "literal"))
    literal.load_state_dict(fast.state_dict())
    with torch.no_grad():
        occ = fast.predict_occupancy(fast.voxelize(inp))
        got, want = fast(inp), literal(inp)
    assert bool((occ == 0).any()) == (radius is not None)  # the mask empties cells (none are empty without it)
    assert float(got.voxels[:, 4:].abs().sum()) > 0  # the occupancy branch is not empty
    torch.testing.assert_close(got.bev, want.bev, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(got.voxels, want.voxels, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("bad", [-1, 1.5, True, "1"])
def test_a_bad_mask_radius_is_named(bad):
    with pytest.raises(ValueError, match=r"view_transform.occ_mask_radius .*expected an integer >= 0 .* or null"):
        plugin_from_yaml("crn_occupancy", GRID, 6, (8, 16), out_channels=8, point_features=FEATURES,
                         occ_mask_radius=bad)


def test_sparse_conv3d_equals_a_dense_conv3d_of_the_zero_filled_grid_values_and_gradients():
    g = torch.Generator().manual_seed(5)
    keep = torch.rand(2, 5, 4, 6, generator=g) < 0.3  # (B, D, h, w) active cells, borders included
    active = keep.nonzero()
    feats = torch.randn(active.shape[0], 3, generator=g, dtype=torch.float64, requires_grad=True)
    weight = torch.randn(4, 3, 3, 3, 3, generator=g, dtype=torch.float64, requires_grad=True)
    got = sparse_conv3d(feats, neighbour_index(active, tuple(keep.shape)), weight)
    grid = torch.zeros(2, 5, 4, 6, 3, dtype=torch.float64).index_put((*active.t(),), feats)  # zero elsewhere
    dense = torch.nn.functional.conv3d(grid.permute(0, 4, 1, 2, 3), weight, padding=1)  # (B, C_out, D, h, w)
    want = dense.permute(0, 2, 3, 4, 1)[keep]
    torch.testing.assert_close(got, want, rtol=0, atol=1e-12)
    up = torch.randn_like(got)
    g_got = torch.autograd.grad(got, (feats, weight), up)
    g_want = torch.autograd.grad(want, (feats, weight), up)
    for a, b in zip(g_got, g_want, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10)


@pytest.mark.parametrize("radius", [0, 1])
def test_the_occupancy_net_equals_dense_convs_with_batchnorm_over_the_active_cells(radius):
    """The literal formula, layer by layer: dense ``conv3d`` of the grid (zero outside the kept cells), BatchNorm
    with the mean and biased variance of the kept cells only (running statistics updated with their unbiased
    variance), ReLU, back to zero outside; then the 1x1x1 conv and the sigmoid, zero outside."""
    cells = _random_cells()
    torch.manual_seed(0)
    net = FrustumOccupancyNet(4, 8, 3, 0.01, mask_radius=radius).double().train()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    got = net(cells)
    keep = _dilated_by_hand(cells, radius)  # (B, D, h, w)
    x = cells * keep[:, None]
    for i in range(0, 9, 3):
        conv, bn = net.convs[i], net.convs[i + 1]
        y = torch.nn.functional.conv3d(x, conv.weight, padding=1)
        kept = y.permute(0, 2, 3, 4, 1)[keep]  # (M, C)
        mean, var = kept.mean(0), kept.var(0, unbiased=False)
        y = (y - mean[:, None, None, None]) / torch.sqrt(var[:, None, None, None] + bn.eps)
        y = y * bn.weight[:, None, None, None] + bn.bias[:, None, None, None]
        x = torch.relu(y) * keep[:, None]
        m = bn.momentum
        torch.testing.assert_close(bn.running_mean, (1 - m) * before[f"convs.{i + 1}.running_mean"] + m * mean)
        torch.testing.assert_close(bn.running_var, (1 - m) * before[f"convs.{i + 1}.running_var"]
                                   + m * kept.var(0, unbiased=True))
    want = torch.sigmoid(torch.nn.functional.conv3d(x, net.out.weight, net.out.bias))[:, 0] * keep
    torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)
    assert float(got.detach()[~keep].abs().max()) == 0


@pytest.mark.parametrize("occupied", [0, 1])
def test_training_on_frames_with_no_or_one_occupied_cell_is_finite(occupied):
    cells = torch.zeros(1, 4, 5, 5, 5, dtype=torch.float64)
    if occupied:
        cells[0, :, 2, 2, 2] = torch.tensor([1.0, 0.5, 0.3, -0.2], dtype=torch.float64)
    net = FrustumOccupancyNet(4, 8, 2, 0.01, mask_radius=0).double().train()
    occ = net(cells)
    assert occ.shape == (1, 5, 5, 5) and bool(torch.isfinite(occ).all())
    assert int((occ > 0).sum()) == occupied


@pytest.mark.parametrize("radius", [0, 1])
def test_the_dense_masked_form_is_the_sparse_net_in_eval_mode(radius):
    """``dense_masked`` (the ONNX export's form: fixed shapes) gives the sparse convs' numbers with BatchNorm's
    running statistics, and refuses training mode (whose statistics it would take over the whole frustum)."""
    cells = _random_cells()
    torch.manual_seed(0)
    net = FrustumOccupancyNet(4, 8, 3, 0.01, mask_radius=radius).double()
    for m in net.modules():  # non-trivial running statistics
        if isinstance(m, torch.nn.BatchNorm3d):
            m.running_mean.uniform_(-0.3, 0.3)
            m.running_var.uniform_(0.5, 2.0)
    net.eval()
    sparse = net(cells)
    net.dense_masked = True
    dense = net(cells)
    torch.testing.assert_close(dense, sparse, rtol=1e-10, atol=1e-12)
    assert float(sparse.abs().sum()) > 0 and float(dense[~_dilated_by_hand(cells, radius)].abs().max()) == 0
    with pytest.raises(RuntimeError, match="eval-mode form"):
        net.train()(cells)
