"""Oracles for the fast sampling-family lift (``impl: fast``) against the literal ``grid_sample`` formula.

Every sampling-family plugin is built twice with the same weights (``impl: fast`` and ``impl: literal``) and must
give the same BEV, voxels and gradients (features, depth, occupancy) to a max relative error of 1e-5 in fp32 (and
to ~1e-12 in fp64), at the small preset and (slow) at the paper config; plus the look-up-table cache (built once
per calibration, invalidated on change, B > 1 with different calibrations, several cameras), the layout written
for the height compression, train == inference, autocast, and the LSS pooling oracle at the paper config.
"""

import copy
import dataclasses

import pytest
import torch

from lxl.api import build_grid, compose
from lxl.testing import hand_rig, make_view_transform_input, plugin_from_yaml
from lxl.view_transform import VIEW_TRANSFORMS, HeightCompression, ViewTransformInput, builtin_names
from lxl.view_transform.cache import CalibrationCache
from lxl.view_transform.fast_lift import SamplingLift, batch_lut, gather_lift, get_lut, sample_volumes
from lxl.view_transform.lift import project_voxels, sample_depth_literal

SMOKE = ["experiment=smoke"]
# The sampling-family test camera: 1 m above the radar looking along +x, f = 200 px, principal point (128, 64).
RIG = hand_rig()
IMG_T_RADAR, IMAGE_HW, GRID = RIG.img_T_radar, RIG.image_hw, RIG.grid
# the plugins holding the family's composed lift (SamplingLift); not a hand-kept list: derived from the registry
SAMPLING_FAMILY = [n for n in builtin_names() if isinstance(
    getattr(plugin_from_yaml(n, GRID, 4, (8, 16, 32), compose(SMOKE)), "lifter", None), SamplingLift)]


def test_the_sampling_family_is_the_six_sampling_plugins():
    assert SAMPLING_FAMILY == ["crn_occupancy", "depth_sampling", "depth_supervised", "lxl_occupancy", "oracle_depth",
                               "sampling"]


def _max_rel_err(a: torch.Tensor, b: torch.Tensor) -> float:
    """max |a - b| / max |b| (elementwise relative error is undefined at the many exact zeros)."""
    a, b = a.detach().double(), b.detach().double()
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-30))


def _build_pair(overrides: list[str], name: str, in_channels: int, out_channels: int = 8):
    """The plugin with ``impl: fast`` and ``impl: literal`` (its YAML, ``overrides``' grid) and identical weights."""
    cfg = compose(overrides + [f"view_transform={name}"])
    grid = build_grid(cfg)
    torch.manual_seed(0)
    fast = plugin_from_yaml(name, grid, in_channels, (8, 16, 32), cfg, out_channels=out_channels, impl="fast")
    literal = plugin_from_yaml(name, grid, in_channels, (8, 16, 32), cfg, out_channels=out_channels, impl="literal")
    literal.load_state_dict(fast.state_dict())
    return fast, literal


def _leaves(inp: ViewTransformInput, dtype=torch.float32) -> ViewTransformInput:
    """Fresh leaf copies of the differentiable inputs (features, depth probabilities, occupancy)."""
    def leaf(t):
        return None if t is None else t.detach().to(dtype).clone().requires_grad_(True)

    return dataclasses.replace(
        inp, image_feats=tuple(leaf(f) for f in inp.image_feats), depth=tuple(leaf(d) for d in inp.depth),
        depth_logits=None, radar_occupancy=leaf(inp.radar_occupancy),
        img_T_radar=inp.img_T_radar.to(dtype), radar_points=inp.radar_points.to(dtype))


def _run(vt, inp: ViewTransformInput, grad_seed: int = 1):
    """Forward (eval mode: BN of crn's occupancy net uses running stats) and backward of a fixed random gradient of
    the lifted voxels (what the implementations compute; the BEV is compared forward). Not a gradient of the BEV:
    through the height compression's ReLUs a pre-activation within rounding of 0 (e.g. where crn's masked occupancy
    is a trilinear tail of ~1e-9) takes another side in each implementation, which changes that gradient by O(1)."""
    vt.eval()
    out = vt(inp)
    g = torch.Generator().manual_seed(grad_seed)
    gv = torch.randn(out.voxels.shape, generator=g, dtype=torch.float64).to(out.voxels.dtype)
    loss = (out.voxels * gv).sum() + sum(out.aux_losses.values(), torch.zeros((), dtype=out.bev.dtype))
    loss.backward()
    grads = [f.grad for f in inp.image_feats] + [d.grad for d in inp.depth] + [inp.radar_occupancy.grad]
    return out, grads


def _compare(name: str, overrides: list[str], in_channels: int, batch_size: int = 2, dtype=torch.float32,
             tol: float = 1e-5, perturb_second_calibration: bool = False):
    fast, literal = _build_pair(overrides, name, in_channels)
    inp, _ = make_view_transform_input(compose(overrides), in_channels=in_channels, batch_size=batch_size, seed=3)
    if perturb_second_calibration and batch_size > 1:
        t = inp.img_T_radar.clone()
        t[1:, :, 0, 3] += 40.0  # shift frame 1's principal-point column: another calibration in the same batch
        inp = dataclasses.replace(inp, img_T_radar=t)
    if dtype == torch.float64:
        fast, literal = fast.double(), literal.double()
    a, b = _leaves(inp, dtype), _leaves(inp, dtype)
    out_f, grads_f = _run(fast, a)
    out_l, grads_l = _run(literal, b)
    assert out_f.bev.dtype == dtype
    errs = {"bev": _max_rel_err(out_f.bev, out_l.bev), "voxels": _max_rel_err(out_f.voxels, out_l.voxels)}
    names = [f"feat{i}" for i in range(3)] + [f"depth{i}" for i in range(3)] + ["occupancy"]
    for n, gf, gl in zip(names, grads_f, grads_l):
        assert (gf is None) == (gl is None), (name, n)
        if gl is not None:
            errs[n] = _max_rel_err(gf, gl)
    for k, v in out_l.aux_losses.items():
        errs[k] = _max_rel_err(out_f.aux_losses[k], v)
    bad = {k: v for k, v in errs.items() if not v <= tol}
    assert not bad, f"{name}: fast vs literal max relative error above {tol}: {bad} (all: {errs})"
    # the occupancy gradient exists exactly for the plugins that read it
    assert (grads_f[-1] is not None) == (name == "lxl_occupancy")
    return errs


# --- fast == literal -------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", SAMPLING_FAMILY)
def test_fast_equals_literal_small_preset_fp32(name):
    _compare(name, ["experiment=small"], in_channels=32)


@pytest.mark.parametrize("name", ["depth_sampling", "lxl_occupancy", "crn_occupancy"])
def test_fast_equals_literal_fp64(name):
    _compare(name, SMOKE, in_channels=8, dtype=torch.float64, tol=1e-12)


@pytest.mark.parametrize("name", ["sampling", "lxl_occupancy"])
def test_fast_equals_literal_with_two_calibrations_in_one_batch(name):
    _compare(name, SMOKE, in_channels=8, batch_size=3, perturb_second_calibration=True)


@pytest.mark.parametrize("name", [pytest.param(n, marks=() if n == "lxl_occupancy" else pytest.mark.slow)
                                  for n in SAMPLING_FAMILY])
def test_fast_equals_literal_paper_config_fp32(name):
    """C = 384, levels 152x244 / 76x122 / 38x61, D = 60, 160 x 160 x 5 voxels (``experiment=lxl_vod``); ~13 s for
    ``lxl_occupancy`` (kept in the default run), the others are marked slow."""
    _compare(name, ["experiment=lxl_vod"], in_channels=384, batch_size=1)


def test_several_cameras_sum_like_the_literal_formula():
    """N = 2 cameras of one frame share output voxels (the LUT sorts their samples by voxel)."""
    fast, literal = _build_pair(SMOKE, "lxl_occupancy", 6)
    inp, _ = make_view_transform_input(compose(SMOKE), in_channels=6, batch_size=2, seed=5)

    def two_cams(t):  # (B, 1, ...) -> (B, 2, ...), the second camera's data perturbed
        return torch.cat([t, t.flip(-1) * 0.5 + 0.1], dim=1)

    cal = inp.img_T_radar.clone()
    cal2 = cal.clone()
    cal2[..., 0, 3] -= 30.0  # the second camera looks a little to the side
    inp2 = dataclasses.replace(
        inp, image_feats=tuple(two_cams(f) for f in inp.image_feats),
        depth=tuple(torch.softmax(two_cams(d), 2) for d in inp.depth), img_T_radar=torch.cat([cal, cal2], 1))
    a, b = _leaves(inp2), _leaves(inp2)
    out_f, grads_f = _run(fast, a)
    out_l, grads_l = _run(literal, b)
    assert fast.lifter.cache.camera_builds == 2  # both frames share the calibrations: one LUT per distinct camera
    assert _max_rel_err(out_f.voxels, out_l.voxels) < 1e-5
    for gf, gl in zip(grads_f, grads_l):
        assert _max_rel_err(gf, gl) < 1e-5


def test_hand_calibration_with_voxels_on_the_image_border():
    """The sampling-family test camera (many voxels project within a pixel of the border: zero-padding taps)."""
    g = torch.Generator().manual_seed(0)
    feats = [torch.randn(1, 1, 3, IMAGE_HW[0] // s, IMAGE_HW[1] // s, generator=g) for s in (8, 16)]
    depth = [torch.softmax(torch.randn(1, 1, GRID.depth_bins, IMAGE_HW[0] // s, IMAGE_HW[1] // s, generator=g), 2)
             for s in (8, 16)]
    occ = torch.rand(1, GRID.nz, GRID.ny, GRID.nx, generator=g)
    inp = ViewTransformInput(image_feats=tuple(feats), image_shape=IMAGE_HW, img_T_radar=IMG_T_RADAR,
                             depth=tuple(depth), radar_occupancy=occ)
    outs = {}
    for impl in ("fast", "literal"):
        torch.manual_seed(0)
        vt = plugin_from_yaml("lxl_occupancy", GRID, 3, (8, 16), out_channels=4, impl=impl)
        outs[impl] = vt(inp).voxels
    assert _max_rel_err(outs["fast"], outs["literal"]) < 1e-6
    proj = project_voxels(GRID, IMG_T_RADAR, IMAGE_HW)
    u = proj.pixels[0, 0, :, 0]
    assert bool((proj.mask[0, 0] & (u < 4)).any())  # the test does exercise border taps


# --- the look-up table and its cache ---------------------------------------------------------------------------------
def test_lut_is_built_once_per_calibration_and_rebuilt_on_change():
    fast, _ = _build_pair(SMOKE, "depth_sampling", 4)
    inp, _ = make_view_transform_input(compose(SMOKE), in_channels=4, batch_size=2)
    with torch.no_grad():
        for _ in range(3):
            fast(inp)
    cache = fast.lifter.cache
    assert (cache.camera_builds, cache.batch_builds) == (1, 1)  # two frames, one calibration, three calls
    moved = inp.img_T_radar.clone()
    moved[0, 0, 1, 3] += 1e-3  # a tiny change of frame 0's calibration is a new calibration
    with torch.no_grad():
        fast(dataclasses.replace(inp, img_T_radar=moved))
    assert (cache.camera_builds, cache.batch_builds) == (2, 2)
    with torch.no_grad():
        fast(dataclasses.replace(inp, img_T_radar=moved.flip(0)))  # same cameras, other order: no camera rebuild
        fast(inp)
    assert cache.camera_builds == 2 and cache.batch_builds == 4
    cache.clear()
    with torch.no_grad():
        fast(inp)
    assert cache.camera_builds == 3


def test_lut_key_holds_shapes_and_precision():
    inp, grid = make_view_transform_input(compose(SMOKE), in_channels=4, batch_size=1)
    cache = CalibrationCache(16)
    shapes = [tuple(f.shape[-2:]) for f in inp.image_feats]
    a = batch_lut(cache, grid, inp.img_T_radar, inp.image_shape, shapes)
    assert batch_lut(cache, grid, inp.img_T_radar, inp.image_shape, shapes) is a
    batch_lut(cache, grid, inp.img_T_radar, inp.image_shape, shapes, dtype=torch.float64)
    batch_lut(cache, grid, inp.img_T_radar, (inp.image_shape[0] + 32, inp.image_shape[1]), shapes)
    batch_lut(cache, grid, inp.img_T_radar, inp.image_shape, shapes, branches=2)  # same cameras, another layout
    assert cache.camera_builds == 3 and cache.batch_builds == 4


def test_lut_matches_the_literal_depth_sampling_and_drops_masked_voxels():
    inp, grid = make_view_transform_input(compose(["experiment=small"]), in_channels=4, batch_size=1)
    lut = get_lut(CalibrationCache(16), grid, inp, branches=1)
    proj = project_voxels(grid, inp.img_T_radar, inp.image_shape)
    assert lut.num_voxels == int(proj.mask.sum())  # exactly the voxels the literal mask keeps
    with torch.no_grad():
        fast = sample_volumes(inp.depth, lut)  # (Q, L)
        for lvl, d in enumerate(inp.depth):
            lit = sample_depth_literal(d, proj)[0, 0, lut.occ_index]  # (Q,) at the LUT's voxels
            assert _max_rel_err(fast[:, lvl], lit) < 1e-6
    assert bool((lut.offsets[1:] >= lut.offsets[:-1]).all())


def test_fast_output_is_the_height_compression_layout():
    """``folded`` is ``HeightCompression.fold(voxels)`` (channel z * C' + c) without a copy, channels_last."""
    inp, grid = make_view_transform_input(compose(SMOKE), in_channels=5, batch_size=2)
    lut = get_lut(CalibrationCache(16), grid, inp, branches=2)
    with torch.no_grad():
        res = gather_lift(inp.image_feats, lut, [sample_volumes(inp.depth, lut), None])
    assert res.voxels.shape == (2, 10, grid.nz, grid.ny, grid.nx)
    assert res.folded.shape == (2, 10 * grid.nz, grid.ny, grid.nx)
    assert res.folded.is_contiguous(memory_format=torch.channels_last)
    assert res.folded.data_ptr() == res.voxels.data_ptr()
    torch.testing.assert_close(res.folded, HeightCompression.fold(res.voxels), rtol=0, atol=0)


# --- training, inference, precision ----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["lxl_occupancy", "crn_occupancy"])
def test_training_and_inference_paths_agree(name):
    fast, _ = _build_pair(SMOKE, name, 6)
    fast.eval()
    inp, _ = make_view_transform_input(compose(SMOKE), in_channels=6, batch_size=2)
    with torch.inference_mode():
        ref = fast(inp).bev.clone()  # the LUT is built here, in inference mode
    a = _leaves(inp)
    out = fast(a)  # grad mode reuses the LUT built in inference mode
    torch.testing.assert_close(out.bev, ref, rtol=0, atol=0)
    out.bev.square().sum().backward()
    assert all(f.grad is not None and f.grad.abs().sum() > 0 for f in a.image_feats)
    assert all(d.grad is not None and d.grad.abs().sum() > 0 for d in a.depth)


@pytest.mark.parametrize("name", SAMPLING_FAMILY)
def test_autocast_bf16_runs_and_stays_close(name):
    fast, literal = _build_pair(SMOKE, name, 8)
    inp, _ = make_view_transform_input(compose(SMOKE), in_channels=8, batch_size=1)
    inp = _leaves(inp)
    ref = {}
    for impl, vt in (("fast", fast), ("literal", literal)):
        vt.eval()
        with torch.no_grad():
            ref[impl] = vt(inp).voxels.float()
        with torch.autocast("cpu", dtype=torch.bfloat16):
            bf = vt(dataclasses.replace(inp, image_feats=tuple(f.bfloat16() for f in inp.image_feats)))
        assert torch.isfinite(bf.bev).all() and bf.bev.dtype == torch.bfloat16
        assert _max_rel_err(bf.voxels.float(), ref[impl]) < 2e-2, impl
        bf.bev.float().sum().backward()  # gradients flow under autocast too
    assert _max_rel_err(ref["fast"], ref["literal"]) < 1e-5


@pytest.mark.parametrize("name", [n for n in builtin_names() if VIEW_TRANSFORMS.get(n).impls])
def test_impl_option_is_validated_and_names_the_config_file(name):
    with pytest.raises(ValueError, match=rf"view_transform.impl: expected one of fast, literal, got 'fastest'; "
                                         rf"set in conf/view_transform/{name}.yaml"):
        plugin_from_yaml(name, GRID, 4, (8, 16), compose(SMOKE), impl="fastest")


@pytest.mark.parametrize("name", builtin_names())
def test_every_plugin_config_selects_its_production_impl(name):
    impls = VIEW_TRANSFORMS.get(name).impls
    assert impls == ("fast", "literal") or name not in SAMPLING_FAMILY + ["lss_splat"]
    node = compose(["experiment=smoke", f"view_transform={name}"]).view_transform
    assert node.get("impl") == (impls[0] if impls else None)


def test_deepcopy_starts_with_an_empty_cache():
    fast, _ = _build_pair(SMOKE, "sampling", 4)
    inp, _ = make_view_transform_input(compose(SMOKE), in_channels=4, batch_size=1)
    with torch.no_grad():
        fast(inp)
    assert copy.deepcopy(fast).lifter.cache.camera_builds == 0


# --- LSS pooling at the paper config -------------------------------------------------------------------------------
def test_lss_fast_pooling_equals_literal_at_the_paper_config():
    import lxl.view_transform.lss_splat as lss

    cfg = compose(["experiment=lxl_vod"])
    inp, grid = make_view_transform_input(cfg, in_channels=64, batch_size=1)
    shapes = [tuple(f.shape[-2:]) for f in inp.image_feats]
    with torch.no_grad():
        geom = lss.batch_geometry(CalibrationCache(16), grid, inp.img_T_radar, inp.image_shape, shapes, (8, 16, 32))
        fast = lss.pool_fast(inp.image_feats, inp.depth, geom)
        lit = lss.pool_literal(grid, inp.image_feats, inp.depth, inp.img_T_radar, (8, 16, 32))
    assert _max_rel_err(fast, lit) < 1e-5
