"""Oracles for ``lss_splat``: a hand-placed lit pixel, a naive loop over frustum points, literal == fast pooling
(values and gradients), agreement with ``depth_sampling`` under one-hot depth, the geometry cache, empty far
cells, the plugin contract and a Hydra-composed training step."""

import dataclasses
import math

import numpy as np
import pytest
import torch

import lxl.view_transform.lss_splat as lss
from lxl.api import build_grid, build_model, compose
from lxl.geometry.grid import Grid
from lxl.testing import check_view_transform, hand_rig, make_batch, make_view_transform_input, plugin_from_yaml
from lxl.view_transform import VIEW_TRANSFORMS, ViewTransformInput
from lxl.view_transform.lift import lift_literal, project_voxels

# The sampling family's hand calibration (lxl.testing.HandRig): camera 1 m above the radar looking along +x
# (x_cam = -y, y_cam = -(z - 1), z_cam = x), f = 200 px, principal point (128, 64) in a 256 x 128 image;
# 32 x 16 BEV of 0.8 m, 4 height bins of 1 m, 30 depth bins of 1 m.
RIG = hand_rig()
IMG_T_RADAR, IMAGE_HW, GRID = RIG.img_T_radar, RIG.image_hw, RIG.grid
IMPLS = lss.LSSSplat.impls

# A grid of 1 m voxels whose x centres (i + 0.5) coincide with the depth-bin centres (k + 0.5), and a camera
# whose optical axis runs through the voxel centres y = 0.5, z = 0.5 (x_cam = -(y - 0.5), y_cam = -(z - 0.5),
# z_cam = x) with its principal point (132, 68) on the centre of stride-8 cell (i=8, j=16).
GRID_1M = Grid(pcr=(0.0, -8.0, -2.0, 32.0, 8.0, 2.0), pillar_size=(0.5, 0.5), bev_stride=2, z_bins=4,
               depth_bins=30, max_depth=30.0)  # X=32, Y=16, Z=4
AXIS_CAM_T_RADAR = torch.tensor([[0.0, -1, 0, 0.5], [0, 0, -1, 0.5], [1, 0, 0, 0], [0, 0, 0, 1]])
AXIS_K = torch.tensor([[200.0, 0, 132, 0], [0, 200, 68, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
AXIS_IMG_T_RADAR = (AXIS_K @ AXIS_CAM_T_RADAR)[None, None]


def _inp(feats, depth, img_T_radar=IMG_T_RADAR, image_shape=IMAGE_HW):
    return ViewTransformInput(image_feats=tuple(feats), image_shape=image_shape, img_T_radar=img_T_radar,
                              depth=tuple(depth))


def _build(grid, impl="fast", strides=(8,), c=1):
    return plugin_from_yaml("lss_splat", grid, c, strides, out_channels=4, num_convs=1, impl=impl)


def _max_rel_err(a: torch.Tensor, b: torch.Tensor) -> float:
    """max |a - b| / max |b| (elementwise relative error is undefined at the many exact zeros)."""
    a, b = a.detach().double(), b.detach().double()
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-30))


# --- one lit pixel -------------------------------------------------------------------------------------------------
def test_frustum_point_by_hand():
    # stride-8 cell (i=11, j=13) is centred at pixel (108, 92); bin 9 at 9.5 m:
    # x_cam = (108 - 128) / 200 * 9.5 = -0.95, y_cam = (92 - 64) / 200 * 9.5 = 1.33 -> radar (9.5, 0.95, -0.33)
    pts = lss.frustum_points(GRID, IMG_T_RADAR, [(16, 32)], [8])[0]  # (1, 1, D, 16, 32, 3)
    assert pts.shape == (1, 1, 30, 16, 32, 3) and pts.dtype == torch.float32
    torch.testing.assert_close(pts[0, 0, 9, 11, 13], torch.tensor([9.5, 0.95, -0.33]))
    flat, valid = lss.voxelise(pts[0, 0, 9, 11, 13], GRID)
    # ix = floor(9.5 / 0.8) = 11, iy = floor((0.95 + 6.4) / 0.8) = 9, iz = floor(-0.33 + 2) = 1
    assert bool(valid) and int(flat) == (1 * GRID.ny + 9) * GRID.nx + 11


@pytest.mark.parametrize("impl", IMPLS)
@pytest.mark.parametrize("bins, expected", [
    ({9: 1.0}, {(1, 9, 11): 1.0}),
    # bin 20 (20.5 m): radar (20.5, 2.05, -1.87) -> ix = floor(25.6) = 25, iy = floor(10.56) = 10, iz = floor(0.13) = 0
    ({9: 0.25, 20: 0.75}, {(1, 9, 11): 0.25, (0, 10, 25): 0.75}),
])
def test_single_lit_pixel_lands_in_the_hand_computed_voxels(impl, bins, expected):
    feats = torch.zeros(1, 1, 2, 16, 32)
    feats[0, 0, :, 11, 13] = torch.tensor([2.0, -3.0])  # only cell (i=11, j=13) is lit
    depth = torch.softmax(torch.randn(1, 1, 30, 16, 32), 2)  # unlit pixels: any distribution
    depth[0, 0, :, 11, 13] = 0
    for k, p in bins.items():
        depth[0, 0, k, 11, 13] = p
    vox = _build(GRID, impl, c=2).splat(_inp([feats], [depth]))  # (1, 2, Z, Y, X)
    want = torch.zeros_like(vox)
    for (z, y, x), p in expected.items():
        want[0, :, z, y, x] = p * torch.tensor([2.0, -3.0])
    torch.testing.assert_close(vox, want)


# --- fast == naive loop == literal ---------------------------------------------------------------------------------
def _generic_camera(yaw: float, pitch: float, t, f: float, c) -> torch.Tensor:
    """img_T_radar of a camera rotated off +x (non-round numbers, so no frustum point sits on a voxel face)."""
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    r_yaw = torch.tensor([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]], dtype=torch.float64)
    r_pitch = torch.tensor([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]], dtype=torch.float64)
    radar_T_cam_axes = torch.tensor([[0, 0, 1], [-1, 0, 0], [0, -1, 0.0]], dtype=torch.float64)  # cam -> radar axes
    radar_R_cam = r_yaw @ r_pitch @ radar_T_cam_axes
    cam_T_radar = torch.eye(4, dtype=torch.float64)
    cam_T_radar[:3, :3] = radar_R_cam.T
    cam_T_radar[:3, 3] = -radar_R_cam.T @ torch.tensor(t, dtype=torch.float64)
    k = torch.tensor([[f, 0, c[0], 0], [0, f * 1.013, c[1], 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=torch.float64)
    return (k @ cam_T_radar).float()


TINY_GRID = Grid(pcr=(0.0, -8.0, -2.0, 32.0, 8.0, 2.0), pillar_size=(0.5, 0.5), bev_stride=4, z_bins=3,
                 depth_bins=8, max_depth=31.0)  # X=16, Y=8, Z=3 of 2 m x 2 m x 1.33 m; bins of 3.875 m
TINY_HW, TINY_STRIDES = (32, 64), (8, 16)


def _tiny_inputs(seed=0):
    """B=2 frames with different calibrations, N=2 cameras each, 2 levels, C=3."""
    g = torch.Generator().manual_seed(seed)
    cams = [[(0.07, 0.03, (0.3, 0.1, 1.2)), (-0.41, 0.05, (0.2, -0.3, 1.1))],
            [(0.13, -0.02, (0.1, 0.2, 1.3)), (0.52, 0.01, (-0.2, 0.4, 0.9))]]
    t = torch.stack([torch.stack([_generic_camera(yw, p, tr, 37.3, (31.7, 15.2)) for yw, p, tr in frame])
                     for frame in cams])  # (B=2, N=2, 4, 4)
    feats, depth = [], []
    for s in TINY_STRIDES:
        h, w = TINY_HW[0] // s, TINY_HW[1] // s
        feats.append(torch.randn(2, 2, 3, h, w, generator=g).requires_grad_(True))
        depth.append(torch.softmax(torch.randn(2, 2, TINY_GRID.depth_bins, h, w, generator=g), 2).requires_grad_(True))
    return feats, depth, t


def _naive_splat(grid, feats, depth, img_T_radar, strides):
    """The LSS formula as a Python loop over frustum points, in float64 numpy (independent of lxl's geometry).

    Returns the (B, C, Z, Y, X) voxels and the smallest distance of any in-range point's voxel coordinate
    ``(p - min) / cell`` to an integer (a precondition: no point may sit on a voxel face, where fp32 and fp64
    may floor differently)."""
    b, n, c = feats[0].shape[:3]
    out = np.zeros((b, c, grid.nz, grid.ny, grid.nx))
    lo, cell = np.array(grid.pcr[:3]), np.array(grid.cell_size)
    dims = np.array([grid.nx, grid.ny, grid.nz])
    margin = np.inf
    for bi in range(b):
        for ni in range(n):
            inv = np.linalg.inv(img_T_radar[bi, ni].double().numpy())
            for f, dp, s in zip(feats, depth, strides):
                f, dp = f[bi, ni].detach().double().numpy(), dp[bi, ni].detach().double().numpy()
                for k in range(dp.shape[0]):
                    d = (k + 0.5) * grid.max_depth / grid.depth_bins
                    for i in range(f.shape[1]):
                        for j in range(f.shape[2]):
                            u, v = (j + 0.5) * s, (i + 0.5) * s
                            p = (inv @ np.array([u * d, v * d, d, 1.0]))[:3]
                            q = (p - lo) / cell
                            idx = np.floor(q).astype(int)
                            if np.all(idx >= 0) and np.all(idx < dims):
                                margin = min(margin, float(np.min(np.abs(q - np.round(q)))))
                                out[bi, :, idx[2], idx[1], idx[0]] += dp[k, i, j] * f[:, i, j]
    return torch.from_numpy(out), margin


def _grads(vox, feats, depth, weight):
    return torch.autograd.grad((vox * weight).sum(), [*feats, *depth])


def test_fast_and_literal_equal_a_naive_loop_over_frustum_points():
    feats, depth, t = _tiny_inputs()
    naive, margin = _naive_splat(TINY_GRID, feats, depth, t, TINY_STRIDES)
    assert margin > 1e-4, "test calibration puts a frustum point on a voxel face"
    assert (naive != 0).any(dim=1).sum() > 50  # many voxels reached, by both frames and cameras
    inp = _inp(feats, depth, t, TINY_HW)
    fast = _build(TINY_GRID, "fast", TINY_STRIDES, c=3).splat(inp)
    literal = _build(TINY_GRID, "literal", TINY_STRIDES, c=3).splat(inp)
    assert fast.dtype == torch.float32 and fast.shape == (2, 3, 3, 8, 16)
    assert _max_rel_err(fast, naive) <= 1e-5
    assert _max_rel_err(literal, naive) <= 1e-5
    w = torch.randn(fast.shape, generator=torch.Generator().manual_seed(1))
    for gf, gl in zip(_grads(fast, feats, depth, w), _grads(literal, feats, depth, w)):
        assert gf.abs().sum() > 0 and _max_rel_err(gf, gl) <= 1e-5


def test_fast_equals_literal_at_the_small_experiment():
    cfg = compose(["experiment=small", "view_transform=lss_splat"])
    grid = build_grid(cfg)
    inp, grid2 = make_view_transform_input(cfg, in_channels=8, batch_size=2)
    assert grid2 == grid and (grid.nx, grid.ny, grid.nz, grid.depth_bins) == (64, 64, 5, 60)
    t = inp.img_T_radar.clone()
    t[1, 0, 0] *= 1.05  # frame 1 gets another calibration (fx, skew and cx scaled)
    inp = dataclasses.replace(inp, img_T_radar=t)
    fast = _build(grid, "fast", (8, 16, 32), c=8).splat(inp)
    literal = _build(grid, "literal", (8, 16, 32), c=8).splat(inp)
    assert (fast[0] != 0).any() and (fast[1] != 0).any()
    assert not torch.equal(fast[0] != 0, fast[1] != 0)  # the two calibrations reach different voxels
    assert _max_rel_err(fast, literal) <= 1e-5
    w = torch.randn(fast.shape, generator=torch.Generator().manual_seed(2))
    leaves = [*inp.image_feats, *inp.depth_logits]
    gf = torch.autograd.grad((fast * w).sum(), leaves, retain_graph=True)  # the depth softmax is shared
    gl = torch.autograd.grad((literal * w).sum(), leaves)
    for a, b in zip(gf, gl):
        assert a.abs().sum() > 0 and _max_rel_err(a, b) <= 1e-5


# --- agreement with depth_sampling ---------------------------------------------------------------------------------
@pytest.mark.parametrize("impl", IMPLS)
def test_one_hot_depth_agrees_with_depth_sampling_on_the_ray(impl):
    """With one lit feature cell and a one-hot depth at bin k, splatting and sampling agree on the ray's voxel.

    "Agree" here means: the lit cell's ray (the camera's optical axis, GRID_1M / AXIS_IMG_T_RADAR) passes exactly
    through the voxel centres (x, 0.5, 0.5) for x = 0.5 .. 29.5, which are also the depth-bin centres. Splatting
    puts the single frustum point (cell centre, bin k) into its voxel (iz=2, iy=8, ix=k) with value 1 and leaves
    every other voxel 0. Sampling evaluates bilinear x trilinear interpolation at every voxel centre: at (2, 8, k) it
    samples exactly the cell centre at exactly the bin centre, so it is 1 too; elsewhere it is non-zero only inside
    the interpolation footprint of that point (same depth slice ix=k, projection within one stride of the cell
    centre), with the tent weight ``(1 - |du|/s)(1 - |dv|/s)``. Up to 24.5 m the neighbouring voxels project more
    than one 8-px cell away, so the two lifts are identical everywhere; beyond, sampling also spreads onto the
    neighbours while splatting (nearest bin, no interpolation) does not.
    """
    stride, (h, w) = 8, (16, 32)
    feats = torch.zeros(1, 1, 1, h, w)
    feats[0, 0, 0, 8, 16] = 1.0  # cell centre (132, 68) = the principal point
    vt = _build(GRID_1M, impl)
    proj = project_voxels(GRID_1M, AXIS_IMG_T_RADAR, IMAGE_HW)
    du = (proj.pixels[0, 0, :, 0] - 132).abs() / stride  # (V,)
    dv = (proj.pixels[0, 0, :, 1] - 68).abs() / stride
    tent = (1 - du).clamp(min=0) * (1 - dv).clamp(min=0)  # bilinear weight of the lit cell at each voxel centre
    for k in range(GRID_1M.depth_bins):
        depth = torch.zeros(1, 1, GRID_1M.depth_bins, h, w)
        depth[:, :, k] = 1.0  # one-hot at bin k everywhere, so the depth interpolation only acts along d
        inp = _inp([feats], [depth], AXIS_IMG_T_RADAR)
        splat = vt.splat(inp)[0, 0]  # (Z, Y, X)
        samp = lift_literal(GRID_1M, inp, ("depth",))[0, 0]
        want = torch.zeros_like(splat)
        want[2, 8, k] = 1.0
        torch.testing.assert_close(splat, want)  # exactly the ray voxel
        torch.testing.assert_close(samp[2, 8, k], torch.tensor(1.0))  # ... where sampling agrees
        in_slice = torch.zeros_like(samp, dtype=torch.bool)
        in_slice[..., k] = True
        expected = torch.where(in_slice.reshape(-1) & proj.mask[0, 0], tent, torch.zeros_like(tent))
        torch.testing.assert_close(samp.reshape(-1), expected, atol=1e-5, rtol=1e-5)  # the footprint, nothing else
        if k + 0.5 < 25:  # 200 px * 1 m / d > 8 px: no neighbour within one cell
            torch.testing.assert_close(samp, splat, atol=1e-5, rtol=0)


# --- empty far cells -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("impl", IMPLS)
def test_far_cells_beyond_the_last_ray_stay_zero(impl):
    """Uniform depth, all-ones features, one stride-32 level: splatting leaves (i) every cell beyond the last
    depth-bin centre (x >= 30 m, 29.5 m being the farthest point) and (ii) most in-view far cells between the
    diverging rays (ray spacing 32 px * d / 200 px = 4.7 m at 29.5 m, cells are 1 m) empty, while depth_sampling
    fills every cell in view (the paper's Fig. "splatting"). Near the camera the rays are denser than the cells."""
    h, w = 4, 8
    feats = torch.ones(1, 1, 1, h, w)
    depth = torch.full((1, 1, GRID_1M.depth_bins, h, w), 1 / GRID_1M.depth_bins)
    inp = _inp([feats], [depth], AXIS_IMG_T_RADAR)
    splat = _build(GRID_1M, impl, strides=(32,)).splat(inp)[0, 0].sum(0)  # (Y, X) BEV occupancy of the splat
    samp = lift_literal(GRID_1M, inp, ("depth",))[0, 0].sum(0)  # (Y, X)
    assert torch.all(splat[:, 30:] == 0)
    in_view = samp > 0
    assert in_view[:, :30].any(0).all()  # every x column up to 30 m has cells in view
    empty_in_view = in_view & (splat == 0)  # (Y, X)
    near, far = empty_in_view[:, :6], empty_in_view[:, 20:30]
    assert near.sum() == 0  # d < 6 m: rays 0.96 m apart or less
    assert far.sum() > 0.5 * in_view[:, 20:30].sum()


# --- the geometry cache --------------------------------------------------------------------------------------------
def test_geometry_cache_is_reused_for_the_same_calibration_and_rebuilt_for_another():
    cfg = compose(["experiment=smoke"])
    inp, grid = make_view_transform_input(cfg, in_channels=4, batch_size=2)
    vt = _build(grid, strides=(8, 16, 32), c=4)
    cache = vt.geometry_cache
    assert not any("geometry" in k for k in vt.state_dict())  # the cache is not model state
    g1 = vt.get_geometry(inp)
    assert (cache.camera_builds, cache.batch_builds) == (1, 1)  # both frames share one calibration
    out1 = vt.splat(inp)
    assert vt.get_geometry(inp) is g1 and (cache.camera_builds, cache.batch_builds) == (1, 1)
    t = inp.img_T_radar.clone()
    t[1, 0, 1, 3] += 4.0  # frame 1: a different calibration (principal point shifted)
    moved = dataclasses.replace(inp, img_T_radar=t)
    out2 = vt.splat(moved)
    assert (cache.camera_builds, cache.batch_builds) == (2, 2)
    torch.testing.assert_close(out2[0], out1[0])
    assert not torch.equal(out2[1], out1[1])
    literal = lss.pool_literal(grid, moved.image_feats, moved.depth, t, (8, 16, 32))
    assert _max_rel_err(out2, literal) <= 1e-5
    vt.splat(inp)  # back to the first batch: its camera is still cached, only the batch is re-assembled
    assert (cache.camera_builds, cache.batch_builds) == (2, 3)
    # any other key component rebuilds: image shape / level sizes, device-independent grid change
    h, w = inp.image_shape
    shapes = [(-(-(h + 32) // s), -(-w // s)) for s in (8, 16, 32)]
    g3 = lss.batch_geometry(cache, grid, inp.img_T_radar, (h + 32, w), shapes, (8, 16, 32))
    assert cache.camera_builds == 3 and g3.level_shapes == tuple(shapes)
    other = dataclasses.replace(grid, z_bins=grid.z_bins + 1)
    g4 = lss.batch_geometry(cache, other, inp.img_T_radar, inp.image_shape, g1.level_shapes, (8, 16, 32))
    assert cache.camera_builds == 4 and g4.grid_shape[0] == grid.z_bins + 1


# --- contract, config, errors, training step -----------------------------------------------------------------------
@pytest.mark.parametrize("impl", IMPLS)
def test_contract(impl):
    cfg = compose(["experiment=smoke", "view_transform=lss_splat"])
    assert cfg.view_transform.name == "lss_splat" and cfg.view_transform.impl == "fast"  # the YAML's choice
    report = check_view_transform(lss.LSSSplat, cfg, {**cfg.view_transform, "impl": impl})
    assert report["out_shape"] == (2, 6, 40, 40) and report["needs"] == ["depth", "image_feats"]


def test_registered_and_bad_options_fail_loudly():
    assert VIEW_TRANSFORMS.get("lss_splat") is lss.LSSSplat and lss.LSSSplat.name == "lss_splat"
    with pytest.raises(ValueError, match="view_transform.impl: expected one of fast, literal, got 'cuda'"):
        _build(GRID, impl="cuda")
    feats = [torch.zeros(1, 1, 1, 16, 32)]
    with pytest.raises(ValueError, match=r"depth\[0\] has shape"):
        _build(GRID).splat(_inp(feats, [torch.zeros(1, 1, 7, 16, 32)]))
    with pytest.raises(ValueError, match=r"image_feats\[0\] is 16 x 32"):
        _build(GRID, strides=(16,)).splat(_inp(feats, [torch.zeros(1, 1, 30, 16, 32)]))


def test_composes_from_hydra_and_trains_a_step():
    cfg = compose(["experiment=smoke", "view_transform=lss_splat"])
    model = build_model(cfg)
    vt = model.camera.view_transform
    assert isinstance(vt, lss.LSSSplat) and vt.impl == "fast"
    assert model.camera.depth_head is not None  # DEPTH in needs -> the builder made a depth net
    losses = model.loss(make_batch(cfg, batch_size=2))
    assert torch.isfinite(losses["loss"])
    losses["loss"].backward()
    assert vt.compress.convs[0].weight.grad.abs().sum() > 0
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.camera.depth_head.parameters())
