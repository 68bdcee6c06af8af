"""``lxl.bench.lift``: every registered plugin timed fast vs literal in the smoke run, LSS pooling, and the lift
bench's plugin plumbing (the registry's names, the one builder, the detector's input restriction)."""

import math
from types import SimpleNamespace

import torch

from lxl.bench.lift import _vt_call, build_plugin, plugin_names, timed_impls, vt_inputs
from lxl.view_transform import DEPTH, IMAGE_FEATS, RADAR_OCCUPANCY, RADAR_POINTS, VIEW_TRANSFORMS

# The six plugins of the paper's ablation: each has a fast path and its literal oracle (a new plugin need not).
PAPER_PLUGINS = {"sampling", "depth_sampling", "depth_supervised", "crn_occupancy", "lxl_occupancy", "lss_splat"}


def test_every_plugin_has_fast_literal_and_speedup(smoke_bench):
    res, _, _ = smoke_bench
    vt = res["view_transform"]
    assert PAPER_PLUGINS <= set(VIEW_TRANSFORMS.names()) <= set(vt)
    for name, r in vt.items():
        assert r["impls"] == list(timed_impls(name).values()), name
        assert r["scope"] in ("lift", "forward"), name  # forward: a plugin without a height compression
        assert r["fast_ms"] > 0 and r["fast_fwd_bwd_ms"] > 0, name
        if len(r["impls"]) < 2:  # one implementation: nothing to compare with
            assert math.isnan(r["literal_ms"]) and math.isnan(r["speedup"]) and name not in PAPER_PLUGINS, name
            continue
        assert r["literal_ms"] > 0 and r["literal_fwd_bwd_ms"] > 0, name
        assert math.isclose(r["speedup"], r["literal_ms"] / r["fast_ms"], rel_tol=1e-6), name
    for name in PAPER_PLUGINS:  # a fast path and its literal oracle, and a height compression
        assert vt[name]["impls"] == ["fast", "literal"] and vt[name]["scope"] == "lift", name
    lp = res["lss_pooling"]
    assert lp["fast_ms"] > 0 and lp["literal_ms"] > 0
    assert math.isclose(lp["speedup"], lp["literal_ms"] / lp["fast_ms"], rel_tol=1e-6)


def test_the_bench_times_the_registry():
    assert plugin_names() == VIEW_TRANSFORMS.names() and PAPER_PLUGINS <= set(plugin_names())


def test_timed_impls_are_the_first_two_of_the_contract(monkeypatch):
    for impls, expected in (((), {"fast": None}), (("only",), {"fast": "only"}),
                            (("cuda", "reference", "slow"), {"fast": "cuda", "literal": "reference"})):
        monkeypatch.setattr(VIEW_TRANSFORMS, "get", lambda name, impls=impls: SimpleNamespace(impls=impls))
        assert timed_impls("any") == expected, impls


def test_build_plugin_is_the_configured_plugin_with_the_compression_convs_removed():
    from lxl.api import compose

    feats, _, _, _, grid, strides = vt_inputs(compose(["experiment=smoke"]), torch.device("cpu"))
    for impl in ("fast", "literal"):
        vt = build_plugin(["experiment=smoke"], "lxl_occupancy", impl, grid, strides, torch.device("cpu"))
        assert type(vt) is VIEW_TRANSFORMS.get("lxl_occupancy") and vt.impl == impl
        assert isinstance(vt.compress.convs, torch.nn.Identity)
        assert vt.in_channels == vt.out_channels == feats[0].shape[2]


class _Recorder:
    def __init__(self, needs):
        self.needs = frozenset(needs)

    def __call__(self, inp):
        self.inp = inp
        return inp


def test_vt_call_passes_only_what_the_plugin_needs():
    feats, depth = [torch.zeros(1, 1, 2, 3, 4)], [torch.zeros(1, 1, 5, 3, 4)]
    occ = torch.zeros(1, 2, 3, 4)
    batch = SimpleNamespace(images=torch.zeros(1, 1, 3, 24, 32), img_T_radar=torch.eye(4)[None, None],
                            points=torch.zeros(1, 7, 5), points_mask=torch.ones(1, 7, dtype=torch.bool),
                            point_features=("x", "y", "z", "rcs", "v"))
    only = _Recorder({IMAGE_FEATS})
    inp = _vt_call(only, feats, depth, occ, batch)
    assert inp.image_feats[0] is feats[0] and inp.image_shape == (24, 32)
    assert inp.depth is None and inp.radar_occupancy is None and inp.radar_points is None
    assert inp.radar_points_mask is None and inp.depth_logits is None
    every = _Recorder({IMAGE_FEATS, DEPTH, RADAR_OCCUPANCY, RADAR_POINTS})
    inp = _vt_call(every, feats, depth, occ, batch)
    assert inp.depth[0] is depth[0] and inp.radar_occupancy is occ and inp.radar_points is batch.points
    assert inp.radar_points_mask is batch.points_mask and inp.point_features == batch.point_features


def test_a_literal_above_its_plugin_s_bench_grid_is_not_timed_and_says_so(monkeypatch):
    """A plugin whose literal oracle is a per-voxel loop (``literal_bench_max_voxels``, OFT's) has only its fast path
    timed on a larger grid, and the result says why."""
    from lxl.bench.lift import bench_view_transform

    oft = VIEW_TRANSFORMS.get("oft")
    assert oft.literal_bench_max_voxels == 64 * 64 * 8
    monkeypatch.setattr(oft, "literal_bench_max_voxels", 10)  # smaller than the smoke grid
    runs = {"fast": 1, "literal": 1, "warmup_vt": 0}
    r = bench_view_transform(["experiment=smoke"], "oft", "cpu", runs, log=lambda m: None)
    assert r["fast_ms"] > 0 and math.isnan(r["literal_ms"]) and math.isnan(r["speedup"])
    assert r["impls"] == ["fast", "literal"] and "literal not timed: its oracle is a per-voxel loop" in \
        r["detail"]["notes"][0]
    monkeypatch.setattr(oft, "literal_bench_max_voxels", None)  # no cap: both timed
    r = bench_view_transform(["experiment=smoke"], "oft", "cpu", runs, log=lambda m: None)
    assert r["literal_ms"] > 0 and "notes" not in r["detail"]
