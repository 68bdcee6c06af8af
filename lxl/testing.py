"""Test-input factories and the plugin contract, shared by lxl's tests and third-party plugin authors.

* :func:`make_batch` — a random but valid :class:`~lxl.types.Batch` for a config: radar points inside the
  point-cloud range, an image of the configured size, the dataset's real calibration scaled to it, GT
  boxes of the configured classes inside the camera view and, where the data pipeline would load them, depth maps
  of that scene (:func:`scene_depth_map`).
* :func:`check_view_transform` — the view-transform plugin contract, callable from any plugin's own tests.
* :func:`plugin_config` / :func:`plugin_from_yaml` — a built-in plugin's ``conf/view_transform/<name>.yaml`` node,
  and the plugin built from it (through :func:`~lxl.view_transform.build_view_transform`) with overrides.
* :func:`hand_rig` — the hand-made calibration rig whose projections are computable by hand.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from lxl.data.synthetic import BICYCLE, CLASSES, SynthConfig
from lxl.data.torch_data import Collate
from lxl.geometry import box_corners, project_to_image
from lxl.geometry.grid import Grid
from lxl.types import Batch, Sample


@dataclasses.dataclass(frozen=True)
class HandRig:
    """A calibration whose projections are computable by hand (:func:`hand_rig`).

    The camera sits 1 m above the radar looking along +x: ``x_cam = -y``, ``y_cam = 1 - z``, ``z_cam = x``;
    f = 200 px, principal point (128, 64) in a 256 x 128 image. So ``u = 128 + 200 * (-y) / x``,
    ``v = 64 + 200 * (1 - z) / x``, ``d = x``.

    Attributes:
        cam_T_radar: (4, 4) float32 radar -> camera.
        K: (4, 4) float32 intrinsics.
        img_T_radar: (B=1, N=1, 4, 4) ``K @ cam_T_radar``.
        image_hw: (H, W) = (128, 256).
        grid: 32 x 16 BEV of 0.8 m over x in [0, 25.6), y in [-6.4, 6.4), 4 height bins of 1 m over z in [-2, 2),
            ``depth_bins`` depth bins over [0, 30 m).
    """

    cam_T_radar: torch.Tensor
    K: torch.Tensor
    img_T_radar: torch.Tensor
    image_hw: tuple[int, int]
    grid: Grid


def grid_from_yaml(name: str = "vod", **fields) -> Grid:
    """The grid of ``conf/grid/<name>.yaml`` with ``fields`` replaced (e.g. a smaller ``pcr`` at VoD's
    resolutions for a fast test)."""
    from lxl.api import build_grid, compose

    return dataclasses.replace(build_grid(compose([f"grid={name}"])), **fields)


def head_from_yaml(in_channels: int, class_names, grid: Grid, cfg: DictConfig | None = None, **overrides):
    """The :class:`~lxl.head.CenterHead` of ``cfg.head`` (default: the ``lxl_vod`` experiment, i.e. the paper's
    ``conf/head/centerpoint.yaml``) for ``class_names`` on ``grid``, with keyword arguments ``overrides`` replaced
    (e.g. ``tasks=...``, ``post_max_size=3``). Compose ``cfg`` once per test module: composing takes a while."""
    from lxl.api import compose
    from lxl.build import head_kwargs
    from lxl.head import CenterHead

    cfg = compose(["experiment=lxl_vod"]) if cfg is None else cfg
    kwargs = {**head_kwargs(cfg, grid, tuple(class_names)), **overrides}
    return CenterHead(in_channels, tuple(class_names), grid, **kwargs)


def hand_rig(depth_bins: int = 30) -> HandRig:
    """The hand-made calibration rig of the view-transform and geometry tests (:class:`HandRig`)."""
    cam_T_radar = torch.tensor([[0.0, -1, 0, 0], [0, 0, -1, 1.0], [1, 0, 0, 0], [0, 0, 0, 1]])
    k = torch.tensor([[200.0, 0, 128, 0], [0, 200, 64, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    grid = Grid(pcr=(0.0, -6.4, -2.0, 25.6, 6.4, 2.0), pillar_size=(0.4, 0.4), bev_stride=2, z_bins=4,
                depth_bins=depth_bins, max_depth=30.0)
    return HandRig(cam_T_radar=cam_T_radar, K=k, img_T_radar=(k @ cam_T_radar)[None, None], image_hw=(128, 256),
                   grid=grid)


def plugin_config(name: str, cfg: DictConfig | None = None, **overrides) -> dict:
    """The resolved ``view_transform`` node of ``conf/view_transform/<name>.yaml`` (with ``name``), overrides applied.

    Interpolations (e.g. ``point_features: ${dataset.features}``) resolve against ``cfg`` (a composed config);
    without one, such a key must be among the overrides.
    """
    from lxl.api import config_dir
    from lxl.errors import ConfigError

    path = config_dir() / "view_transform" / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError("view_transform.name", "a built-in plugin with a conf/view_transform/<name>.yaml",
                          got=name, hint=f"{path} does not exist")
    root = OmegaConf.create() if cfg is None else copy.deepcopy(cfg)
    OmegaConf.set_struct(root, False)
    root.view_transform = OmegaConf.load(path)  # the YAML, not cfg's own view_transform node
    for key, value in overrides.items():
        OmegaConf.update(root, f"view_transform.{key}", value, merge=False)
    try:
        return OmegaConf.to_container(root.view_transform, resolve=True)
    except Exception as e:  # an interpolation without a cfg to resolve it
        raise ConfigError(f"view_transform ({path.name})", "resolvable values: pass cfg= or override the key",
                          hint=str(e).splitlines()[0]) from e


def plugin_from_yaml(name: str, grid: Grid, in_channels: int, strides, cfg: DictConfig | None = None, **overrides):
    """The plugin ``name`` built from its YAML (:func:`plugin_config`) by ``build_view_transform``.

    Args:
        name: a built-in plugin.
        grid, in_channels, strides: the wiring.
        cfg: a composed config the YAML's interpolations resolve against.
        **overrides: YAML keys to replace, and ``out_channels`` (default ``in_channels``, as the detector's) and
            ``radar_channels`` (C_P, for a plugin that takes it; default :data:`RADAR_BEV_CHANNELS`).
    """
    from lxl.view_transform import build_view_transform

    wiring = {"out_channels": overrides.pop("out_channels")} if "out_channels" in overrides else {}
    radar = overrides.pop("radar_channels", RADAR_BEV_CHANNELS)
    return build_view_transform(plugin_config(name, cfg, **overrides), grid, in_channels, strides,
                                radar_channels=radar, **wiring)


def config_image_size(cfg: DictConfig) -> tuple[int, int]:
    """(W, H) of the images the model sees for ``cfg`` (on-disk size times ``dataset.image_scale``)."""
    w, h = cfg.dataset.image_size
    s = float(cfg.dataset.get("image_scale", 1.0))
    return int(round(w * s)), int(round(h * s))


SIZE_SPREAD = 0.08  # make_sample's box sizes: normal around the generator's class means, this coefficient of variation


def dataset_calibration(kind: str, image_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(img_T_cam (3, 4), cam_T_radar (4, 4)): the synthetic generator's calibration of dataset ``kind`` (the real
    VoD / TJ4DRadSet one) with the intrinsics scaled to ``image_size = (W, H)`` (any size, as ``ResizeImage`` scales
    them; the generator's own default image size is the one it validates)."""
    synth = SynthConfig(frames=1, seed=0, format=kind)
    img_T_cam, cam_T_radar = synth.calibration()
    (w0, h0), (w, h) = synth.image_size, image_size
    img_T_cam[0] *= w / w0
    img_T_cam[1] *= h / h0
    return img_T_cam, cam_T_radar


MAP_DOWNSAMPLE = 2  # make_sample's depth maps: the image size divided by this (rounded down)
MAX_SCENE_DEPTH = 80.0  # metres: farther ground is "no depth" in make_sample's depth maps (as sky)


def scene_depth_map(img_T_cam: np.ndarray, cam_T_radar: np.ndarray, image_size: tuple[int, int],
                    map_size: tuple[int, int], ground: float, boxes: np.ndarray) -> np.ndarray:
    """A depth map (H', W') float32 of a flat world seen by the camera: the ground plane ``z = ground`` (radar frame)
    up to :data:`MAX_SCENE_DEPTH` (0 beyond it and above the horizon), and in front of it each box's projected
    bounding rectangle at the camera depth of its centre (the nearer surface wins). Pixel (i, j) is the depth at
    the centre ``((j + 0.5) W / W', (i + 0.5) H / H')`` of the image block it stands for (``Sample.depth_map``).

    Args:
        img_T_cam, cam_T_radar: the calibration; image_size: (W, H); map_size: (W', H').
        ground: the ground's z in the radar frame; boxes: (K, 7) radar-frame boxes.
    """
    (w, h), (wd, hd) = image_size, map_size
    u = (np.arange(wd) + 0.5) * w / wd
    v = (np.arange(hd) + 0.5) * h / hd
    uv1 = np.stack(np.broadcast_arrays(u[None, :], v[:, None], 1.0), -1)  # (H', W', 3)
    k_inv = np.linalg.inv(img_T_cam[:, :3])
    a = uv1 @ k_inv.T  # camera point = depth * a - b: pixel * depth = K X + p
    b = k_inv @ img_T_cam[:, 3]
    n = cam_T_radar[:3, 2]  # the radar z axis in the camera: the plane n . X = n . t + ground
    c = n @ cam_T_radar[:3, 3] + ground
    denom = a @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = (c + n @ b) / denom
    depth = np.where((denom != 0) & (depth > 0) & (depth < MAX_SCENE_DEPTH), depth, np.inf)
    for box in boxes:
        corners = box_corners(box)[0]  # (8, 3)
        uv, d = project_to_image(corners, img_T_cam, cam_T_radar)
        if (d <= 0).any():
            continue
        (u0, v0), (u1, v1) = uv.min(0), uv.max(0)
        _, dc = project_to_image(box[None, :3], img_T_cam, cam_T_radar)
        inside = (u[None, :] >= u0) & (u[None, :] < u1) & (v[:, None] >= v0) & (v[:, None] < v1)
        depth = np.where(inside, np.minimum(depth, dc[0]), depth)
    return np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)


def make_sample(cfg: DictConfig, rng: np.random.Generator, num_points: int = 300, num_boxes: int = 4,
                frame_id: str = "00000", depth_map: bool | None = None) -> Sample:
    """One random valid frame for ``cfg`` (features named as ``cfg.dataset.features``), with a depth map of its scene
    (:func:`scene_depth_map`) if ``depth_map``; None: where the data pipeline would load one (``dataset.depth_maps``
    or a view transform needing ``true_depth``)."""
    from lxl.data.pipeline import needs_true_depth

    kind = cfg.dataset.kind
    w, h = config_image_size(cfg)
    img_T_cam, cam_T_radar = dataset_calibration(kind, (w, h))
    x0, y0, z0, x1, y1, z1 = cfg.grid.pcr
    feats = tuple(cfg.dataset.features)
    pts = np.zeros((num_points, len(feats)), np.float32)
    pts[:, 0] = rng.uniform(x0 + 0.5, x1 - 0.5, num_points)
    pts[:, 1] = rng.uniform(-0.6, 0.6, num_points) * pts[:, 0]
    pts[:, 1] = np.clip(pts[:, 1], y0 + 0.1, y1 - 0.1)
    pts[:, 2] = rng.uniform(z0 + 0.1, z1 - 0.1, num_points)
    for i, name in enumerate(feats[3:], start=3):
        pts[:, i] = -rng.integers(0, 5, num_points) if name == "time" else rng.normal(0, 1, num_points)
    classes = tuple(cfg.dataset.classes)
    names, boxes = [], []
    ground = z0 + 2.6 if kind == "vod" else z0 + 2.2
    while len(boxes) < num_boxes:
        name = classes[len(boxes) % len(classes)]  # every class appears once num_boxes >= len(classes)
        model = CLASSES.get(name, BICYCLE)
        mean = np.asarray(model.lwh_mean)
        l, wd, ht = np.maximum(rng.normal(mean, SIZE_SPREAD * mean), 0.3)
        x = rng.uniform(x0 + 4.0, min(x1 - 2.0, 45.0))
        y = rng.uniform(-0.4, 0.4) * x
        box = np.array([x, y, ground + ht / 2, l, wd, ht, rng.uniform(-np.pi, np.pi)])
        uv, d = project_to_image(box[None, :3], img_T_cam, cam_T_radar)
        if d[0] > 0 and 0 <= uv[0, 0] < w and 0 <= uv[0, 1] < h:
            names.append(name)
            boxes.append(box)
    image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    boxes = np.asarray(boxes).reshape(-1, 7)
    if depth_map is None:
        depth_map = needs_true_depth(cfg) or bool(cfg.dataset.get("depth_maps", False))
    dmap = None
    if depth_map:
        size = (max(1, w // MAP_DOWNSAMPLE), max(1, h // MAP_DOWNSAMPLE))
        dmap = scene_depth_map(img_T_cam, cam_T_radar, (w, h), size, ground, boxes)
    return Sample(
        frame_id=frame_id, dataset=kind, points=pts, point_features=feats, image=image, image_size=(w, h),
        cam_T_radar=cam_T_radar, img_T_cam=img_T_cam, boxes=boxes, names=tuple(names),
        tags={"lighting": "standard"}, depth_map=dmap,
    )


def make_batch(cfg: DictConfig, batch_size: int = 1, seed: int = 0, num_points: int = 300,
               num_boxes: int = 4, depth_maps: bool | None = None) -> Batch:
    """A random but valid batch for ``cfg``, collated exactly as the data pipeline collates real frames (depth maps:
    as :func:`make_sample`)."""
    rng = np.random.default_rng(seed)
    samples = [make_sample(cfg, rng, num_points, num_boxes, frame_id=str(i).zfill(5), depth_map=depth_maps)
               for i in range(batch_size)]
    with_images = "camera" in cfg.model.modalities
    return Collate(tuple(cfg.dataset.classes), with_images=with_images)(samples)


#: C_P of the random radar BEV of :func:`make_view_transform_input`
RADAR_BEV_CHANNELS = 6


def make_view_transform_input(cfg: DictConfig, in_channels: int = 8, strides=(8, 16, 32), batch_size: int = 2,
                              seed: int = 0, dtype=torch.float32, device="cpu"):
    """Random inputs for a view transform on ``cfg``'s grid: every field filled (features, depth, occupancy,
    radar points, a radar BEV of :data:`RADAR_BEV_CHANNELS` channels and the true depth of the scene's depth maps
    from :func:`make_batch`), leaf tensors with ``requires_grad`` (not the true depth: it is data)."""
    from lxl.build import build_grid
    from lxl.model import true_depth_levels
    from lxl.view_transform.base import ViewTransformInput

    grid = build_grid(cfg)
    batch = make_batch(cfg, batch_size=batch_size, seed=seed, num_points=400, depth_maps=True)
    h, w = batch.images.shape[-2:] if batch.images is not None else _padded(config_image_size(cfg))
    g = torch.Generator().manual_seed(seed)
    feats, depth = [], []
    for s in strides:
        hl, wl = -(-h // s), -(-w // s)
        feats.append(torch.randn(batch_size, 1, in_channels, hl, wl, generator=g, dtype=torch.float64))
        depth.append(torch.randn(batch_size, 1, grid.depth_bins, hl, wl, generator=g, dtype=torch.float64))
    occ = torch.rand(batch_size, grid.nz, grid.ny, grid.nx, generator=g, dtype=torch.float64)
    radar_bev = torch.randn(batch_size, RADAR_BEV_CHANNELS, grid.ny, grid.nx, generator=g, dtype=torch.float64)

    def leaf(t):
        return t.to(device=device, dtype=dtype).requires_grad_(True)

    feats = [leaf(f) for f in feats]
    logits = [leaf(d) for d in depth]
    return ViewTransformInput(
        image_feats=tuple(feats), image_shape=(int(h), int(w)),
        img_T_radar=batch.img_T_radar.to(device=device, dtype=dtype),
        depth=tuple(torch.softmax(lg, dim=2) for lg in logits), depth_logits=tuple(logits),
        radar_occupancy=leaf(occ), radar_points=batch.points.to(device=device, dtype=dtype),
        radar_points_mask=batch.points_mask.to(device), point_features=batch.point_features,
        radar_bev=leaf(radar_bev),
        true_depth=tuple(t.to(device=device, dtype=dtype) for t in true_depth_levels(
            batch.depth_maps, batch.depth_map_sizes, batch.image_sizes, (int(h), int(w)),
            [tuple(f.shape[-2:]) for f in feats], grid)),
    ), grid


def _padded(size, d=32):
    w, h = size
    return -(-h // d) * d, -(-w // d) * d


def _total(out) -> torch.Tensor:
    return out.bev.sum() + sum((v for v in out.aux_losses.values()), torch.zeros((), dtype=out.bev.dtype))


def check_view_transform(plugin_cls, cfg: DictConfig | None = None, plugin_kwargs=None,
                         in_channels: int = 8, out_channels: int = 6, strides=(8, 16, 32)) -> dict:
    """Check a view-transform plugin against the contract; raises ``AssertionError`` naming the broken rule.

    Builds ``plugin_cls(grid, in_channels, out_channels, strides, **plugin_kwargs)`` on ``cfg``'s grid (default: the
    ``smoke`` experiment) and checks, on random inputs where only the declared ``needs`` are given:
    the keyword arguments against the constructor; the declared ``compress`` (a :class:`HeightCompression` with
    ``out_channels``, or None) and ``impls`` (``impl`` is one of them, and every other implementation gives the
    same numbers in float64); output shape ``(B, out_channels, Y, X)`` and channels; finiteness; gradients reaching
    every declared differentiable input (image features, depth, radar occupancy) and radar points and the true depth
    changing the result when declared; independence across batch items (eval mode); a frame with zero radar points;
    dtype and device following the inputs (float64 here; CUDA too when available).

    Args:
        plugin_kwargs: the plugin's options: a dict or a ``view_transform`` config node (its ``name`` is dropped).

    Returns:
        A small report: ``{"out_shape": ..., "needs": ..., "aux_losses": [...]}``.
    """
    from lxl.view_transform.base import (
        DEPTH,
        IMAGE_FEATS,
        RADAR_BEV,
        RADAR_OCCUPANCY,
        RADAR_POINTS,
        TRUE_DEPTH,
        HeightCompression,
        ViewTransform,
        plugin_options,
    )

    if cfg is None:
        from lxl.api import compose

        cfg = compose(["experiment=smoke"])
    assert isinstance(plugin_cls, type) and issubclass(plugin_cls, ViewTransform), (
        f"{plugin_cls!r} must subclass lxl.view_transform.ViewTransform")
    name = getattr(plugin_cls, "name", plugin_cls.__name__) or plugin_cls.__name__
    if isinstance(plugin_kwargs, DictConfig):
        plugin_kwargs = OmegaConf.to_container(plugin_kwargs, resolve=True)
    kwargs = {k: v for k, v in dict(plugin_kwargs or {}).items() if k != "name"}
    accepted, required, open_ = plugin_options(plugin_cls)
    unknown = sorted(set(kwargs) - set(accepted)) if not open_ else []
    missing = sorted(set(required) - set(kwargs))
    assert not unknown and not missing, (
        f"{name}: options {unknown} are not constructor arguments and {missing} are missing (accepted: {accepted})")
    inp, grid = make_view_transform_input(cfg, in_channels, strides)
    if "radar_channels" in inspect.signature(plugin_cls.__init__).parameters:
        kwargs["radar_channels"] = RADAR_BEV_CHANNELS
    torch.manual_seed(0)
    vt = plugin_cls(grid=grid, in_channels=in_channels, out_channels=out_channels, strides=tuple(strides), **kwargs)
    needs = vt.needs  # the class's, widened by an assistance
    assert needs >= plugin_cls.needs, f"{name}: the instance's needs {sorted(needs)} drop the class's"
    assert vt.out_channels == out_channels, f"out_channels attribute {vt.out_channels} != {out_channels}"
    compress = getattr(vt, "compress", "absent")
    assert compress is None or isinstance(compress, HeightCompression), (
        f"{name}: `compress` must be a HeightCompression or None (a plugin that outputs the BEV directly), "
        f"got {type(compress).__name__}")
    if compress is not None:
        assert compress.out_channels == out_channels and isinstance(compress.convs, torch.nn.Module), (
            f"{name}: compress.out_channels {compress.out_channels} != out_channels {out_channels}")
    if plugin_cls.impls:
        assert getattr(vt, "impl", None) in plugin_cls.impls, (
            f"{name}: `impl` attribute {getattr(vt, 'impl', None)!r} is not one of impls {plugin_cls.impls}")
    vt.train()
    x = inp.restrict(needs)
    out = vt(x)
    b = inp.img_T_radar.shape[0]
    assert tuple(out.bev.shape) == (b, out_channels, grid.ny, grid.nx), (
        f"{name}: BEV shape {tuple(out.bev.shape)}, expected {(b, out_channels, grid.ny, grid.nx)}")
    assert torch.isfinite(out.bev).all(), f"{name}: non-finite BEV values"
    for k, v in out.aux_losses.items():
        assert v.dim() == 0 and torch.isfinite(v), f"{name}: aux loss {k!r} must be a finite scalar, got {v}"
    _total(out).backward()
    declared = {IMAGE_FEATS: list(x.image_feats)}
    if DEPTH in needs:
        declared[DEPTH] = list(x.depth_logits)
    if RADAR_OCCUPANCY in needs:
        declared[RADAR_OCCUPANCY] = [x.radar_occupancy]
    if RADAR_BEV in needs:
        declared[RADAR_BEV] = [x.radar_bev]
    for key, tensors in declared.items():
        ok = any(t.grad is not None and bool(t.grad.abs().sum() > 0) for t in tensors)
        assert ok, f"{name}: declares {key!r} but no gradient reaches it"
    vt.eval()
    with torch.no_grad():
        ref = vt(x)
        if RADAR_POINTS in needs:
            moved = dataclasses.replace(x, radar_points=x.radar_points + torch.tensor([1.5, 0.7, 0.3] + [0.0] * (
                x.radar_points.shape[-1] - 3), dtype=x.radar_points.dtype))
            changed = vt(moved)
            diff = (changed.bev - ref.bev).abs().max() + sum(
                (changed.aux_losses[k] - ref.aux_losses[k]).abs() for k in ref.aux_losses)
            assert diff > 0, f"{name}: declares 'radar_points' but moving the points changes nothing"
        if TRUE_DEPTH in needs:  # every true depth one bin farther
            farther = vt(dataclasses.replace(x, true_depth=tuple(t.roll(1, dims=2) for t in x.true_depth)))
            assert (farther.bev - ref.bev).abs().max() > 0, (
                f"{name}: declares 'true_depth' but changing the true depth changes nothing")
        # batch independence: perturb frame 1 everywhere, frame 0 must not change
        def perturb(t):
            if t is None or not torch.is_floating_point(t):
                return t
            t = t.detach().clone()
            t[1:] = t[1:] * 1.7 + 0.3
            return t

        p = dataclasses.replace(
            x, image_feats=tuple(perturb(f) for f in x.image_feats),
            depth=None if x.depth is None else tuple(torch.softmax(perturb(lg), 2) for lg in x.depth_logits),
            radar_occupancy=None if x.radar_occupancy is None else perturb(x.radar_occupancy).clamp(0, 1),
            radar_points=None if x.radar_points is None else perturb(x.radar_points),
            radar_bev=None if x.radar_bev is None else perturb(x.radar_bev),
            true_depth=None if x.true_depth is None else tuple(
                torch.cat([t[:1], t[1:].roll(3, dims=2)]) for t in x.true_depth))
        torch.testing.assert_close(vt(p).bev[0], ref.bev[0], msg=f"{name}: frame 0 depends on frame 1")
        # a frame with zero radar points
        if x.radar_points_mask is not None:
            mask = x.radar_points_mask.clone()
            mask[0] = False
            empty = vt(dataclasses.replace(x, radar_points_mask=mask))
            assert torch.isfinite(empty.bev).all(), f"{name}: non-finite output for a frame with no radar points"
        # dtype follows the inputs
        vt64 = copy.deepcopy(vt).double()
        out64 = vt64(_cast(inp, torch.float64).restrict(needs))
        assert out64.bev.dtype == torch.float64, f"{name}: output dtype {out64.bev.dtype} for float64 inputs"
        # every declared implementation gives the same numbers (float64, same weights)
        for impl in plugin_cls.impls:
            if impl == vt.impl:
                continue
            other = plugin_cls(grid=grid, in_channels=in_channels, out_channels=out_channels, strides=tuple(strides),
                               **{**kwargs, "impl": impl}).double().eval()
            other.load_state_dict(vt64.state_dict())
            got = other(_cast(inp, torch.float64).restrict(needs)).bev
            err = float((got - out64.bev).abs().max() / out64.bev.abs().max().clamp_min(1e-30))
            assert err <= 1e-9, f"{name}: impl {impl!r} differs from {vt.impl!r} (max relative error {err:.2e})"
        if torch.cuda.is_available():
            vtc = copy.deepcopy(vt).cuda()
            outc = vtc(_cast(inp, torch.float32, "cuda").restrict(needs))
            assert outc.bev.is_cuda, f"{name}: output not on the inputs' CUDA device"
    return {"out_shape": tuple(out.bev.shape), "needs": sorted(needs), "aux_losses": sorted(out.aux_losses)}


def _cast(inp, dtype, device=None):
    def c(t):
        if t is None:
            return None
        t = t.detach()
        return t.to(device=device or t.device, dtype=dtype) if torch.is_floating_point(t) else t.to(device or t.device)

    return dataclasses.replace(
        inp, image_feats=tuple(c(f) for f in inp.image_feats), img_T_radar=c(inp.img_T_radar),
        depth=None if inp.depth is None else tuple(c(d) for d in inp.depth),
        depth_logits=None if inp.depth_logits is None else tuple(c(d) for d in inp.depth_logits),
        radar_occupancy=c(inp.radar_occupancy), radar_points=c(inp.radar_points),
        radar_points_mask=c(inp.radar_points_mask), radar_bev=c(inp.radar_bev),
        true_depth=None if inp.true_depth is None else tuple(c(t) for t in inp.true_depth))


def _rel_err(got: torch.Tensor, ref: torch.Tensor) -> float:
    """||got - ref|| / ||ref|| in float64 (0 when both are 0)."""
    got, ref = got.detach().double().cpu(), ref.detach().double().cpu()
    den = float(ref.norm())
    return float((got - ref).norm()) / den if den > 0 else float((got - ref).norm())


def compare_devices(overrides, device: str | torch.device, batch_size: int = 2, seed: int = 0,
                    train: bool = False, perturb=None) -> dict:
    """The detector of ``overrides`` (e.g. ``["experiment=smoke", "view_transform=sampling"]``) on the CPU and on
    ``device`` with the same weights and the same batch: every loss term and every parameter's gradient of one
    backward pass, compared.

    Args:
        train: training mode (BatchNorm on batch statistics; dropout off, since its masks come from each device's
            own generator); eval mode by default, where the two devices compute the same function and differ by
            float rounding only.
        perturb: called with the ``device`` copy before it runs (tests of this comparison).

    Returns:
        ``{"loss": largest relative error of a loss term, "grad": largest relative error (L2) of a parameter's
        gradient among those with a non-negligible gradient (norm > 1e-3 of the largest), "grad_total": relative
        error of all gradients as one vector, "terms": loss terms compared, "params": gradients compared,
        "worst_param": the name of the parameter with the largest error}``.
    """
    from lxl.api import build_model, compose

    cfg = compose(list(overrides))
    torch.manual_seed(seed)
    ref = build_model(cfg).train(train)
    for m in ref.modules():
        if isinstance(m, torch.nn.Dropout):
            m.p = 0.0
    other = copy.deepcopy(ref).to(device)
    if perturb is not None:
        perturb(other)
    batch = make_batch(cfg, batch_size=batch_size, seed=seed)
    results = []
    for model, b in ((ref, batch), (other, batch.to(device))):
        torch.manual_seed(seed)  # the model's BEV flip (training) is drawn from the CPU generator on both
        losses = model.loss(b)
        losses["loss"].backward()
        grads = {n: p.grad.detach().double().cpu() for n, p in model.named_parameters() if p.grad is not None}
        results.append(({k: v.detach() for k, v in losses.items()}, grads))
    (loss_a, grad_a), (loss_b, grad_b) = results
    if set(loss_a) != set(loss_b) or set(grad_a) != set(grad_b):
        raise AssertionError(f"the devices computed different terms: {sorted(set(loss_a) ^ set(loss_b))} / "
                             f"{sorted(set(grad_a) ^ set(grad_b))}")
    loss_err = max(_rel_err(loss_b[k], loss_a[k]) for k in loss_a)
    biggest = max(float(g.norm()) for g in grad_a.values())
    errs = {n: _rel_err(grad_b[n], g) for n, g in grad_a.items() if float(g.norm()) > 1e-3 * biggest}
    worst = max(errs, key=errs.get)
    total = _rel_err(torch.cat([grad_b[n].flatten() for n in grad_a]),
                     torch.cat([g.flatten() for g in grad_a.values()]))
    return {"loss": loss_err, "grad": errs[worst], "grad_total": total, "terms": len(loss_a), "params": len(errs),
            "worst_param": worst}


def import_graph(package: str = "lxl") -> dict[str, set[str]]:
    """``{module: modules of ``package`` it imports}`` for every module of an installed package, read from the
    source (AST) with every import statement counted, function-local ones included (a lazy import that closes a
    circle is still a circle for a reader). ``from pkg import name`` counts as importing ``pkg.name`` when that is a
    module, else ``pkg`` itself; relative imports are resolved against the importing module.
    """
    import ast
    import importlib.util
    from pathlib import Path

    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        raise ValueError(f"import_graph: {package!r} is not an importable package")
    root = Path(next(iter(spec.submodule_search_locations)))
    files = {}
    for path in root.rglob("*.py"):
        parts = (package, *path.relative_to(root).with_suffix("").parts)
        files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path

    def owner(name: str) -> str | None:  # the module a dotted name lives in
        while name and name not in files:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for module, path in files.items():
        here = module if path.name == "__init__.py" else module.rpartition(".")[0]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # from . import x / from ..y import z
                    up = here.split(".")[: len(here.split(".")) - (node.level - 1)]
                    base = ".".join(up + ([node.module] if node.module else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names]
            else:
                continue
            deps |= {o for t in targets if (t == package or t.startswith(package + ".")) and (o := owner(t))}
        graph[module] = deps - {module}
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The circles of an import graph: its strongly connected components of more than one module (Tarjan),
    each sorted, in sorted order."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


__all__ = ["HandRig", "check_view_transform", "compare_devices", "config_image_size", "dataset_calibration",
           "hand_rig", "import_cycles", "import_graph", "make_batch", "make_sample", "make_view_transform_input",
           "plugin_config", "plugin_from_yaml"]


def kill_at_step(proc, last_checkpoint, step: int, timeout: float = 300) -> int:
    """SIGKILL the training process ``proc`` once its ``last_checkpoint`` holds ``global_step >= step`` (for tests of
    exact resume); returns the step the checkpoint holds after the kill. Raises ``AssertionError`` when the run ends
    first or the step is not reached within ``timeout`` seconds."""
    import signal
    import time
    from pathlib import Path

    from lxl.harness import checkpoint as ckpt

    last, deadline = Path(last_checkpoint), time.time() + timeout
    while True:
        if last.exists():
            try:
                if ckpt.load(last)["global_step"] >= step:
                    break
            except (ValueError, FileNotFoundError, RuntimeError, EOFError):  # being replaced at this moment
                pass
        if proc.poll() is not None:
            raise AssertionError("the run finished before it could be killed")
        if time.time() > deadline:
            proc.kill()
            raise AssertionError(f"{last}: step {step} not reached within {timeout:.0f} s")
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return int(ckpt.load(last)["global_step"])
