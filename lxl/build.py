"""Config -> objects. The builder wires channels between modules (OpenPCDet ``model_info_dict`` idea, with
explicit arguments) and creates only what the chosen view transform needs."""

from __future__ import annotations

from collections.abc import Sequence

from omegaconf import DictConfig, OmegaConf

from lxl.fusion import FUSERS
from lxl.geometry.grid import Grid
from lxl.head import CenterHead
from lxl.image import DepthHead, ImageEncoder
from lxl.model import CameraBranch, Detector, OccupancyNet
from lxl.radar import RadarBranch
from lxl.view_transform import DEPTH, RADAR_OCCUPANCY, VIEW_TRANSFORMS, build_view_transform

MODALITIES = ("radar", "camera")


def build_grid(cfg: DictConfig) -> Grid:
    g = cfg.grid
    return Grid(
        pcr=tuple(float(v) for v in g.pcr), pillar_size=tuple(float(v) for v in g.pillar_size),
        bev_stride=int(g.bev_stride), z_bins=int(g.z_bins), depth_bins=int(g.depth_bins),
        max_depth=float(g.max_depth),
    )


def _plain(node) -> dict:
    return OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else dict(node)


def build_radar(cfg: DictConfig, grid: Grid) -> RadarBranch:
    """``radar.pillar`` / ``radar.second`` / ``radar.fpn`` are :class:`RadarBranch`'s arguments, passed as they are."""
    return RadarBranch(in_features=len(cfg.dataset.features), grid=grid, **_plain(cfg.radar))


def head_kwargs(cfg: DictConfig, grid: Grid, classes: Sequence[str]) -> dict:
    """:class:`~lxl.head.CenterHead`'s keyword arguments from ``cfg.head`` for ``grid`` and ``classes`` (the in
    channels, classes and grid themselves excluded): ``post_center_margin`` becomes ``post_center_range``
    (``grid.pcr`` grown by the margin), ``nms_sq_dist_thresholds`` keeps the thresholds of ``classes``; every other
    key passes as it is."""
    h = _plain(cfg.head)
    margin = h.pop("post_center_margin")
    p = grid.pcr
    h["post_center_range"] = (p[0] - margin[0], p[1] - margin[1], p[2] - margin[2],
                              p[3] + margin[0], p[4] + margin[1], p[5] + margin[2])
    thresholds = h.pop("nms_sq_dist_thresholds")
    missing = [c for c in classes if c not in thresholds]
    if missing:
        raise ValueError(f"head.nms_sq_dist_thresholds: no threshold for classes {missing}")
    h["nms_sq_dist_thresholds"] = {c: float(thresholds[c]) for c in classes}
    return h


def build_head(cfg: DictConfig, grid: Grid, in_channels: int) -> CenterHead:
    """The detection head for ``cfg.dataset.classes`` on ``grid`` (values: :func:`head_kwargs`)."""
    classes = tuple(cfg.dataset.classes)
    return CenterHead(in_channels=in_channels, class_names=classes, grid=grid, **head_kwargs(cfg, grid, classes))


def build_camera(cfg: DictConfig, grid: Grid, radar_channels: int) -> tuple[CameraBranch, bool]:
    """The camera branch; also says whether the view transform needs the radar occupancy (its instance's ``needs``:
    an assistance may add it)."""
    VIEW_TRANSFORMS.get(cfg.view_transform.name)  # an unknown name: the KeyError lists the available ones
    encoder = ImageEncoder(**_plain(cfg.image))
    vt = build_view_transform(cfg.view_transform, grid, encoder.out_channels, encoder.strides,
                              radar_channels=radar_channels, compress_kernel=int(cfg.model.compress_kernel))
    depth_head = None
    if DEPTH in vt.needs:
        depth_head = DepthHead(encoder.out_channels, depth_bins=grid.depth_bins, num_levels=len(encoder.strides))
    cam = CameraBranch(encoder, vt, depth_head, image_mean=tuple(cfg.dataset.image_mean),
                       image_std=tuple(cfg.dataset.image_std))
    return cam, RADAR_OCCUPANCY in vt.needs


def build_model(cfg: DictConfig) -> Detector:
    """A :class:`~lxl.model.Detector` for a composed config (see ``lxl.api.compose``)."""
    modalities = tuple(cfg.model.modalities)
    unknown = [m for m in modalities if m not in MODALITIES]
    if unknown or "radar" not in modalities:
        raise ValueError(f"model.modalities {list(modalities)}: expected 'radar' plus optionally 'camera'")
    grid = build_grid(cfg)
    radar = build_radar(cfg, grid)
    camera = fusion = occupancy = None
    head_in = radar.out_channels
    if "camera" in modalities:
        camera, needs_occupancy = build_camera(cfg, grid, radar.out_channels)
        if needs_occupancy:
            occupancy = OccupancyNet(radar.out_channels, grid.nz)
        f = _plain(cfg.fusion)
        fusion = FUSERS.get(f.pop("name"))(image_channels=camera.view_transform.out_channels,
                                           radar_channels=radar.out_channels, **f)
        head_in = fusion.out_channels
    if cfg.model.bev_flip_prob > 0 and abs(grid.pcr[1] + grid.pcr[4]) > 1e-6:
        raise ValueError(f"model.bev_flip_prob > 0 needs a y range symmetric about 0; grid.pcr is {grid.pcr}")
    head = build_head(cfg, grid, head_in)
    return Detector(radar=radar, head=head, class_names=tuple(cfg.dataset.classes), camera=camera, fusion=fusion,
                    occupancy=occupancy, bev_flip_prob=float(cfg.model.bev_flip_prob))
