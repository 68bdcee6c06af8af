"""The view transforms' lift, production vs oracle implementation (forward and forward+backward), and
``lss_splat``'s pooling.

Every plugin of the registry (``VIEW_TRANSFORMS.names()``: built-in and third-party) is built with the one
builder, ``lxl.view_transform.build_view_transform``, from its ``conf/view_transform/<name>.yaml`` node, and gets
its inputs through ``ViewTransformInput.restrict`` (the fields of its ``needs`` only), as in the detector. What the
bench reads of the plugin contract (``lxl.view_transform.base``): ``impls`` (the first is timed as "fast", the
second, the oracle, as "literal"; a plugin with one implementation has no literal timing) and ``compress`` (its
convs are replaced by an identity to time the lift; None: the plugin outputs a BEV directly and its whole forward
is timed).
"""

from __future__ import annotations

import math
import time

import torch
from torch import nn

from lxl.bench.common import RADAR_POINTS_PER_FRAME, Timing, log_stderr, seeded_generator, sync, time_fn


def image_channels(cfg) -> int:
    """C_I: the image features' channels (``image.channels``, else ``image.neck_channels``)."""
    return int(cfg.image.channels) if cfg.image.get("channels") is not None else int(cfg.image.neck_channels)


def plugin_names() -> list[str]:
    """Every registered view transform (built-in and third-party), sorted: what the lift bench times."""
    from lxl.view_transform import VIEW_TRANSFORMS

    return VIEW_TRANSFORMS.names()


def vt_inputs(cfg, device: torch.device, seed: int = 0):
    """Random inputs of the preset's real shapes: (features, depth probabilities, occupancy, batch, grid, strides).

    Features are per level (1, 1, C_I, h_l, w_l), depth probabilities (1, 1, D, h_l, w_l), the occupancy
    (1, Z, Y, X) in [0, 1]; the depth is a softmax of random logits, computed here once (in the model the depth
    net does it). The batch has a depth map of its scene (``lxl.testing.scene_depth_map``) for :func:`true_depth`."""
    from lxl.build import build_grid
    from lxl.image import ImageEncoder
    from lxl.testing import make_batch

    grid = build_grid(cfg)
    strides = tuple(ImageEncoder(**{**cfg.image, "checkpoint": None}).strides)
    batch = make_batch(cfg, batch_size=1, seed=seed, num_points=RADAR_POINTS_PER_FRAME, depth_maps=True).to(device)
    h, w = batch.images.shape[-2:]
    g = torch.Generator().manual_seed(seed)
    c = image_channels(cfg)
    feats = [torch.randn(1, 1, c, -(-h // s), -(-w // s), generator=g).to(device) for s in strides]
    depth = [torch.softmax(torch.randn(1, 1, grid.depth_bins, -(-h // s), -(-w // s), generator=g), dim=2).to(device)
             for s in strides]
    occ = torch.rand(1, grid.nz, grid.ny, grid.nx, generator=g).to(device)
    return feats, depth, occ, batch, grid, strides


def true_depth(batch, feats, grid) -> tuple[torch.Tensor, ...]:
    """The one-hot true depth per level of the batch's depth maps, computed once here (in the model
    ``lxl.model.true_depth_levels`` does it before the view transform, outside the timed lift)."""
    from lxl.model import true_depth_levels

    return true_depth_levels(batch.depth_maps, batch.depth_map_sizes, batch.image_sizes,
                             tuple(batch.images.shape[-2:]), [tuple(f.shape[-2:]) for f in feats], grid)


def build_plugin(overrides: list[str], name: str, impl: str | None, grid, strides, device: torch.device) -> nn.Module:
    """The plugin from ``conf/view_transform/<name>.yaml`` with ``impl`` (None: a plugin without ``impls``) and the
    compression convs removed (when it has a ``compress``)."""
    from lxl.api import compose
    from lxl.view_transform import build_view_transform

    cfg = compose(overrides + [f"view_transform={name}"])
    vt = build_view_transform(cfg.view_transform, grid, image_channels(cfg), strides,
                              radar_channels=sum(int(c) for c in cfg.radar.fpn.out_channels),
                              **({} if impl is None else {"impl": impl}))
    if vt.compress is not None:
        vt.compress.convs = nn.Identity()  # time the lift: what reaches the first compression conv
    return vt.to(device)


def timed_impls(name: str) -> dict[str, str | None]:
    """``{"fast": production impl, "literal": oracle impl}`` of plugin ``name`` from its ``impls`` (only "fast",
    mapped to None, for a plugin with one implementation)."""
    from lxl.view_transform import VIEW_TRANSFORMS

    impls = VIEW_TRANSFORMS.get(name).impls
    return dict(zip(("fast", "literal"), impls[:2], strict=False)) if impls else {"fast": None}


def _vt_call(vt, feats, depth, occ, batch, true_depth=None):
    """``vt`` on the full input restricted to ``vt.needs`` (the detector's restriction); ``true_depth``: per level
    (:func:`true_depth`), for a plugin that needs it."""
    from lxl.view_transform import ViewTransformInput
    from lxl.view_transform.base import RADAR_BEV

    radar_bev = None
    if RADAR_BEV in vt.needs:  # a fixed random radar BEV of the plugin's C_P (queries initialised from the radar)
        b, g = feats[0].shape[0], vt.grid
        radar_bev = torch.randn(b, vt.radar_channels, g.ny, g.nx, generator=torch.Generator().manual_seed(0)).to(
            device=feats[0].device, dtype=feats[0].dtype)
    inp = ViewTransformInput(
        image_feats=tuple(feats), image_shape=tuple(batch.images.shape[-2:]), img_T_radar=batch.img_T_radar,
        depth=tuple(depth), depth_logits=None, radar_occupancy=occ, radar_points=batch.points,
        radar_points_mask=batch.points_mask, point_features=batch.point_features,
        true_depth=None if true_depth is None else tuple(true_depth), radar_bev=radar_bev)
    return vt(inp.restrict(vt.needs))


def bench_view_transform(overrides: list[str], name: str, device: str | torch.device, runs: dict,
                         log=log_stderr) -> dict:
    """fast vs literal lift of one plugin (:func:`timed_impls`), forward and forward+backward.

    Each phase gets a freshly built plugin (an empty look-up-table cache), so tables built in inference mode are
    never reused for training.

    Args:
        runs: ``{"fast": n, "literal": n, "warmup_vt": n}`` timed runs per implementation and untimed warm-ups.

    Returns:
        ``fast_ms``, ``literal_ms``, ``speedup`` (forward), the same ``_fwd_bwd``, ``lut_build_ms``, ``impls`` (the
        implementations timed as fast and literal), ``scope`` ("lift" or "forward") and the ``detail``; the literal
        numbers and speed-ups are NaN for a plugin with one implementation.
    """
    from lxl.api import compose

    device = torch.device(device)
    feats, depth, occ, batch, grid, strides = vt_inputs(compose(overrides), device)
    td = true_depth(batch, feats, grid)
    out: dict = {}
    roles = impls = timed_impls(name)
    scope = "lift"
    from lxl.view_transform import VIEW_TRANSFORMS

    cap = VIEW_TRANSFORMS.get(name).literal_bench_max_voxels
    voxels = grid.nz * grid.ny * grid.nx
    if "literal" in roles and cap is not None and voxels > cap:
        out.setdefault("notes", []).append(f"literal not timed: its oracle is a per-voxel loop, timed up to {cap} "
                                           f"voxels (this grid: {voxels})")
        roles = {k: v for k, v in roles.items() if k != "literal"}
    for role, impl in roles.items():
        vt = build_plugin(overrides, name, impl, grid, strides, device)
        scope = "lift" if vt.compress is not None else "forward"
        vt.eval()
        with torch.inference_mode():
            sync(device)
            t0 = time.perf_counter()
            ref = _vt_call(vt, feats, depth, occ, batch, td)  # first call: builds the look-up table
            sync(device)
            first = (time.perf_counter() - t0) * 1e3
            # a fixed random output gradient in the output's memory format (as a conv's backward would return it)
            grad = torch.empty_like(ref.bev, dtype=torch.float32).normal_(generator=seeded_generator(device))
            del ref
            fwd = time_fn(lambda vt=vt: _vt_call(vt, feats, depth, occ, batch, td), runs[role], runs["warmup_vt"],
                          device)
        vt = build_plugin(overrides, name, impl, grid, strides, device)
        leaves = [f.clone().requires_grad_(True) for f in feats] + [d.clone().requires_grad_(True) for d in depth]
        occ_leaf = occ.clone().requires_grad_(True)
        nl = len(feats)

        def step(vt=vt, leaves=leaves, occ_leaf=occ_leaf, grad=grad, nl=nl):
            for t in leaves + [occ_leaf]:
                t.grad = None
            res = _vt_call(vt, leaves[:nl], leaves[nl:], occ_leaf, batch, td)
            tensors = [res.bev] + list(res.aux_losses.values())
            grads = [grad if grad.dtype == res.bev.dtype else grad.to(res.bev.dtype)]
            grads += [torch.ones_like(v) for v in res.aux_losses.values()]
            torch.autograd.backward(tensors, grads)

        vt.train()
        try:
            fb = time_fn(step, runs[role], runs["warmup_vt"], device)
        except (MemoryError, RuntimeError) as exc:  # the data-segment cap of the subprocess
            if "alloc" not in str(exc).lower() and not isinstance(exc, MemoryError):
                raise
            fb = Timing(math.nan, math.nan, math.nan, 0)
            out.setdefault("notes", []).append(f"{role} fwd+bwd: out of memory under the cap ({exc})"[:300])
        out[role] = {"fwd": fwd.as_dict(), "fwd_bwd": fb.as_dict(), "first_call_ms": round(first, 2)}
        log(f"  {name:17s} {impl or role:7s} fwd {fwd.median_ms:9.1f} ms   fwd+bwd {fb.median_ms:9.1f} ms")
        del vt
    none = Timing(math.nan, math.nan, math.nan, 0).as_dict()
    f, lit = out["fast"], out.get("literal", {"fwd": none, "fwd_bwd": none})  # (out may also hold "notes")
    return {
        "fast_ms": f["fwd"]["median_ms"], "literal_ms": lit["fwd"]["median_ms"],
        "speedup": lit["fwd"]["median_ms"] / f["fwd"]["median_ms"],
        "fast_fwd_bwd_ms": f["fwd_bwd"]["median_ms"], "literal_fwd_bwd_ms": lit["fwd_bwd"]["median_ms"],
        "speedup_fwd_bwd": lit["fwd_bwd"]["median_ms"] / f["fwd_bwd"]["median_ms"],
        "lut_build_ms": round(f["first_call_ms"] - f["fwd"]["median_ms"], 2), "detail": out,
        "impls": list(impls.values()), "scope": scope,
    }


def bench_lss_pooling(overrides: list[str], device: str | torch.device, runs: dict) -> dict:
    """``pool_fast`` vs ``pool_literal`` of ``lss_splat`` (forward, inference mode); the fast timing includes the
    geometry look-up in the calibration cache (a hit), as in the plugin's forward."""
    from lxl.api import compose
    from lxl.view_transform import lss_splat as lss
    from lxl.view_transform.cache import CalibrationCache

    device = torch.device(device)
    feats, depth, _, batch, grid, strides = vt_inputs(compose(overrides), device)
    cache = CalibrationCache(int(compose(overrides + ["view_transform=lss_splat"]).view_transform.cache_size))
    shapes = [tuple(f.shape[-2:]) for f in feats]
    image_shape = tuple(batch.images.shape[-2:])
    with torch.inference_mode():
        t0 = time.perf_counter()
        geom = lss.batch_geometry(cache, grid, batch.img_T_radar, image_shape, shapes, strides)
        build = (time.perf_counter() - t0) * 1e3
        fast = time_fn(lambda: lss.pool_fast(feats, depth, lss.batch_geometry(cache, grid, batch.img_T_radar,
                                                                              image_shape, shapes, strides)),
                       runs["fast"], runs["warmup_vt"], device)
        lit = time_fn(lambda: lss.pool_literal(grid, feats, depth, batch.img_T_radar, strides), runs["literal"],
                      runs["warmup_vt"], device)
    return {"fast_ms": fast.median_ms, "literal_ms": lit.median_ms, "speedup": lit.median_ms / fast.median_ms,
            "geometry_build_ms": round(build, 2), "frustum_points_in_grid": int(geom.feat_index.numel()),
            "detail": {"fast": fast.as_dict(), "literal": lit.as_dict()}}
