"""Oracles for the sampling family: projection, self-coordinate sampling, depth weights, LXL's two branches."""

import numpy as np
import pytest
import torch

from lxl.testing import hand_rig, plugin_from_yaml
from lxl.view_transform import HeightCompression, ViewTransformInput
from lxl.view_transform.lift import lift_literal, project_voxels

RIG = hand_rig()  # the hand calibration (lxl.testing.HandRig): u = 128 - 200 y / x, v = 64 + 200 (1 - z) / x, d = x
CAM_T_RADAR, K, IMG_T_RADAR, IMAGE_HW, GRID = RIG.cam_T_radar, RIG.K, RIG.img_T_radar, RIG.image_hw, RIG.grid


def test_grid_of_the_test():
    assert (GRID.nx, GRID.ny, GRID.nz) == (32, 16, 4)


def test_projection_of_a_voxel_centre_by_hand():
    proj = project_voxels(GRID, IMG_T_RADAR, IMAGE_HW)
    # voxel (z=1, y=9, x=12): centre x = 0.8 * 12.5 = 10, y = -6.4 + 0.8 * 9.5 = 1.2, z = -2 + 1.5 = -0.5
    v = (1 * GRID.ny + 9) * GRID.nx + 12
    # camera (-1.2, 1.5, 10) -> u = 128 + 200 * -0.12 = 104, v = 64 + 200 * 0.15 = 94
    torch.testing.assert_close(proj.pixels[0, 0, v], torch.tensor([104.0, 94.0]))
    torch.testing.assert_close(proj.metric_depth[0, 0, v], torch.tensor(10.0))
    torch.testing.assert_close(proj.grid2d[0, 0, v], torch.tensor([104 / 256 * 2 - 1, 94 / 128 * 2 - 1]))
    assert bool(proj.mask[0, 0, v])
    # on the stride-8 feature map this is cell column 13, row 11 (align_corners=False: pixel u -> u/8 - 0.5)
    assert (int(104 // 8), int(94 // 8)) == (13, 11)


def test_mask_rejects_behind_outside_and_too_far():
    proj = project_voxels(GRID, IMG_T_RADAR, IMAGE_HW)
    u, v = proj.pixels[0, 0, :, 0], proj.pixels[0, 0, :, 1]
    inside = (u > 0) & (u < 256) & (v > 0) & (v < 128) & (proj.metric_depth[0, 0] > 0) & (proj.metric_depth[0, 0] < 30)
    assert torch.equal(proj.mask[0, 0], inside)
    assert 0 < inside.float().mean() < 1


def _coord_features(stride: int, channels: int = 2) -> torch.Tensor:
    """(1, 1, C, h, w) map whose channels 0/1 hold each cell's own pixel-centre coordinates (u, v)."""
    h, w = IMAGE_HW[0] // stride, IMAGE_HW[1] // stride
    f = torch.zeros(1, 1, channels, h, w)
    f[0, 0, 0] = ((torch.arange(w) + 0.5) * stride)[None, :]
    f[0, 0, 1] = ((torch.arange(h) + 0.5) * stride)[:, None]
    return f


def _inp(feats, depth=None, occ=None):
    return ViewTransformInput(image_feats=tuple(feats), image_shape=IMAGE_HW, img_T_radar=IMG_T_RADAR,
                              depth=None if depth is None else tuple(depth), radar_occupancy=occ)


def _interior(stride):
    """Voxels projecting at least one cell away from the border (where bilinear sampling is exact)."""
    proj = project_voxels(GRID, IMG_T_RADAR, IMAGE_HW)
    u, v = proj.pixels[0, 0, :, 0], proj.pixels[0, 0, :, 1]
    m = proj.mask[0, 0] & (u > stride) & (u < 256 - stride) & (v > stride) & (v < 128 - stride)
    return proj, m


def test_sampling_a_map_of_its_own_pixel_coordinates_returns_them():
    vt = plugin_from_yaml("sampling", GRID, 2, (8,), out_channels=4)
    vox = vt.lift(_inp([_coord_features(8)]))  # (1, 2, Z, Y, X)
    proj, m = _interior(8)
    got = vox[0].reshape(2, -1).T  # (V, 2)
    assert m.sum() > 100
    torch.testing.assert_close(got[m], proj.pixels[0, 0][m], atol=1e-3, rtol=1e-5)
    assert torch.all(got[~proj.mask[0, 0]] == 0)


def test_sampling_sums_the_levels():
    vt = plugin_from_yaml("sampling", GRID, 2, (8, 16), out_channels=4)
    vox = vt.lift(_inp([_coord_features(8), _coord_features(16)]))
    proj, m = _interior(16)
    torch.testing.assert_close(vox[0].reshape(2, -1).T[m], 2 * proj.pixels[0, 0][m], atol=2e-3, rtol=1e-5)


def test_depth_sampling_weights_are_trilinear_depth_probabilities():
    torch.manual_seed(0)
    stride, d = 8, GRID.depth_bins
    h, w = IMAGE_HW[0] // stride, IMAGE_HW[1] // stride
    p = torch.softmax(torch.randn(d), 0)
    depth = p.view(1, 1, d, 1, 1).expand(1, 1, d, h, w).contiguous()  # the same distribution at every pixel
    feats = torch.ones(1, 1, 1, h, w)
    vt = plugin_from_yaml("depth_sampling", GRID, 1, (stride,), out_channels=4)
    vox = lift_literal(GRID, _inp([feats], [depth]), ("depth",))
    proj, m = _interior(stride)
    # oracle: bin k is centred at (k + 0.5) m; linear interpolation between neighbouring bin centres
    t = proj.metric_depth[0, 0] / GRID.depth_bin_size - 0.5
    k = torch.arange(d, dtype=torch.float32)
    hat = torch.clamp(1 - (t[:, None] - k[None]).abs(), min=0)  # (V, D)
    expected = (hat * p[None]).sum(1)
    torch.testing.assert_close(vox[0, 0].reshape(-1)[m], expected[m], atol=1e-6, rtol=1e-5)
    assert vt.needs == {"image_feats", "depth"}


def _random_inputs(levels=((8, 6), (16, 6)), seed=0):
    g = torch.Generator().manual_seed(seed)
    feats, depth = [], []
    for stride, c in levels:
        h, w = IMAGE_HW[0] // stride, IMAGE_HW[1] // stride
        feats.append(torch.randn(1, 1, c, h, w, generator=g))
        depth.append(torch.softmax(torch.randn(1, 1, GRID.depth_bins, h, w, generator=g), 2))
    return feats, depth


def test_lxl_occupancy_with_occupancy_one_is_depth_sampling_plus_plain_features():
    feats, depth = _random_inputs()
    lxl, ds, sp = (plugin_from_yaml(n, GRID, 6, (8, 16), out_channels=8)
                   for n in ("lxl_occupancy", "depth_sampling", "sampling"))
    ones = torch.ones(1, GRID.nz, GRID.ny, GRID.nx)
    out1 = lxl(_inp(feats, depth, ones)).voxels
    torch.testing.assert_close(out1[:, :6], ds(_inp(feats, depth)).voxels)
    torch.testing.assert_close(out1[:, 6:], sp.lift(_inp(feats)))
    out0 = lxl(_inp(feats, depth, torch.zeros_like(ones))).voxels
    assert torch.all(out0[:, 6:] == 0)
    torch.testing.assert_close(out0[:, :6], out1[:, :6])
    # the occupancy multiplies voxel by voxel
    occ = torch.rand(1, GRID.nz, GRID.ny, GRID.nx)
    torch.testing.assert_close(lxl(_inp(feats, depth, occ)).voxels[:, 6:], out1[:, 6:] * occ[:, None])
    assert lxl.compress.in_channels == 12


def test_height_compression_folds_z_major():
    vox = torch.arange(3 * 4, dtype=torch.float32).reshape(1, 3, 4, 1, 1)  # (B, C=3, Z=4, 1, 1), value 4c + z
    folded = HeightCompression.fold(vox)[0, :, 0, 0]
    # channel z * C + c holds voxel (c, z)
    assert folded.tolist() == [4 * c + z for z in range(4) for c in range(3)]


@pytest.mark.parametrize("name", ["sampling", "depth_sampling", "lxl_occupancy"])
def test_bev_output_shape(name):
    feats, depth = _random_inputs()
    vt = plugin_from_yaml(name, GRID, 6, (8, 16), out_channels=8)
    out = vt(_inp(feats, depth, torch.rand(1, GRID.nz, GRID.ny, GRID.nx)))
    assert out.bev.shape == (1, 8, GRID.ny, GRID.nx) and torch.isfinite(out.bev).all()


def test_numpy_and_torch_projection_agree():
    from lxl.geometry import project_to_image

    proj = project_voxels(GRID, IMG_T_RADAR, IMAGE_HW)
    c = GRID.voxel_centres().reshape(-1, 3).double().numpy()
    uv, d = project_to_image(c, K[:3].double().numpy(), CAM_T_RADAR.double().numpy())
    np.testing.assert_allclose(proj.pixels[0, 0].numpy(), uv, rtol=1e-5, atol=1e-3)
