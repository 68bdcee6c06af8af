"""The structured schema of ``conf/``: one dataclass per config group, stored in Hydra's ConfigStore.

Types only, no values: every field is ``MISSING`` here and gets its value from the YAML files (a value lives once,
in ``conf/``). The group YAMLs extend their group's schema through their defaults list (Hydra's "Extending
configs" pattern, e.g. ``conf/grid/vod.yaml`` starts with ``defaults: [grid_schema, _self_]``) and ``train.yaml``
extends :class:`TrainConfig`, so a misspelt key anywhere (a group file, an experiment, a ``+``-less command-line
override) fails at compose time with Hydra's error naming the key, and a value of the wrong type (``trainer.epochs
=four``) fails there too.

The keys of ``view_transform`` and ``fusion`` depend on the option (each plugin's constructor), so their nodes are
open here; :func:`lxl.harness.config.check_option_config` checks them against the chosen plugin's constructor.

:func:`register` is idempotent and runs on import of :mod:`lxl.harness.config`, which every path that composes a
config imports first: ``lxl-train`` / ``lxl-eval`` (``@hydra.main``, also when a joblib / submitit worker
re-imports the task), ``lxl.api.compose`` and ``lxl-sweep``. This module imports nothing but Hydra and OmegaConf.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

# Numbers that may be int or float are typed Any: a Union field trips OmegaConf 2.3 when a MISSING node is expanded,
# and list[float] would turn the ints written in conf/ into floats (another resolved config, another config hash).

@dataclass
class GridConfig:
    """``conf/grid``: :class:`lxl.geometry.grid.Grid`."""

    pcr: list[float] = MISSING
    pillar_size: list[float] = MISSING
    bev_stride: int = MISSING
    z_bins: int = MISSING
    depth_bins: int = MISSING
    max_depth: float = MISSING


@dataclass
class SynthConfig:
    """``dataset.synth``: what ``lxl-data synth`` generates for a synthetic dataset (``frames``, ``seed``,
    ``image_size`` in ``conf/dataset/<kind>_synth.yaml``, the world's knobs in ``conf/dataset/base/synth.yaml``, where
    each is explained; :class:`lxl.data.synthetic.SynthConfig` takes the same keys)."""

    frames: int = MISSING
    seed: int = MISSING
    image_size: list[int] = MISSING
    val_fraction: float = MISSING
    jpeg_quality: int = MISSING
    depth_downsample: int = MISSING
    sequence_frames: int = MISSING
    frame_interval: float = MISSING
    pitch_jitter: float = MISSING
    roll_jitter: float = MISSING
    road_grade: float = MISSING
    grade_break: list[float] = MISSING
    size_spread: float = MISSING
    class_lateral_positions: bool = MISSING
    rcs_separation: float = MISSING
    rcs_object_sd: float = MISSING
    moving_clutter_clusters: float = MISSING
    moving_clutter_points: float = MISSING
    moving_clutter_speed: float = MISSING
    signs: float = MISSING
    canopies: float = MISSING
    bridge_prob: float = MISSING
    human_depictions: float = MISSING
    human_depiction_radar: float = MISSING
    glare: float = MISSING
    max_range: float = MISSING  # m (dataset/vod_synth.yaml, tj4d_synth.yaml)


@dataclass
class DatasetConfig:
    """``conf/dataset``: a real dataset (``synth: null``) or a synthetic one in its layout."""

    kind: str = MISSING
    synth: SynthConfig | None = MISSING
    root: str = MISSING
    image_size: list[int] = MISSING
    image_scale: float = MISSING
    radar: str = MISSING
    classes: list[str] = MISSING
    features: list[str] = MISSING
    image_mean: list[float] = MISSING
    image_std: list[float] = MISSING
    train_split: str = MISSING
    val_split: str = MISSING
    images: bool = MISSING
    depth_maps: bool = MISSING  # read the dense depth maps (synthetic data only: real datasets have none)


@dataclass
class ModelConfig:
    """``conf/model``."""

    name: str = MISSING
    modalities: list[str] = MISSING
    bev_flip_prob: float = MISSING
    point_flip_prob: float = MISSING
    compress_kernel: int = MISSING  # first conv of every lift's height compression (3 in LXL)


@dataclass
class PillarConfig:
    """``radar.pillar``: :class:`lxl.radar.PillarEncoder` arguments."""

    max_points_per_pillar: int = MISSING
    max_pillars: list[int] = MISSING  # (train, eval)
    feat_channels: list[int] = MISSING


@dataclass
class SecondConfig:
    """``radar.second``: :class:`lxl.radar.SECOND` arguments (``in_channels`` is wired)."""

    out_channels: list[int] = MISSING
    layer_nums: list[int] = MISSING
    layer_strides: list[int] = MISSING


@dataclass
class FPNConfig:
    """``radar.fpn``: :class:`lxl.radar.SECONDFPN` arguments (``in_channels`` is wired)."""

    out_channels: list[int] = MISSING
    upsample_strides: list[Any] = MISSING  # numbers (0.5 down-samples)


@dataclass
class RadarConfig:
    """``conf/radar``: :class:`lxl.radar.RadarBranch` arguments (``in_features`` and ``grid`` are wired)."""

    pillar: PillarConfig = MISSING
    second: SecondConfig = MISSING
    fpn: FPNConfig = MISSING


@dataclass
class ImageConfig:
    """``conf/image``: :class:`lxl.image.ImageEncoder` arguments."""

    deepen_factor: float = MISSING
    widen_factor: float = MISSING
    neck_channels: int = MISSING
    num_csp_blocks: int | None = MISSING
    channels: int | None = MISSING
    checkpoint: str | None = MISSING  # a file, or "pretrain" (the lxl-pretrain file of this config)
    freeze: Any = MISSING  # true, false or auto
    norm_eval: bool = MISSING


@dataclass
class HeadConfig:
    """``conf/head``: :class:`lxl.head.CenterHead` arguments (``post_center_margin`` becomes its
    ``post_center_range`` around ``grid.pcr``)."""

    share_conv_channel: int = MISSING
    head_conv: int = MISSING
    num_heatmap_convs: int = MISSING
    final_kernel: int = MISSING
    init: str = MISSING  # mmdet3d | prior: the heatmap branch's last conv
    init_bias: float = MISSING
    gaussian_overlap: float = MISSING
    min_radius: int = MISSING
    max_objs: int = MISSING
    loss_bbox_weight: float = MISSING
    score_threshold: float = MISSING
    post_center_margin: list[float] = MISSING
    max_num: int = MISSING
    pre_max_size: int = MISSING
    post_max_size: int = MISSING
    nms_sq_dist_thresholds: dict[str, float] = MISSING


@dataclass
class MomentumCycleConfig:
    """``optim.momentum_cycle``: :class:`lxl.harness.trainer.CyclicBeta1` (``enabled: false`` = off)."""

    enabled: bool = MISSING
    target_ratio: list[float] = MISSING
    step_ratio_up: float = MISSING


@dataclass
class OptimConfig:
    """``conf/optim``. ``optimizer`` and ``scheduler`` are Hydra ``_target_`` nodes (``_partial_: true``): their keys
    are the target's arguments, checked against its signature by ``check_run_config``."""

    optimizer: dict[str, Any] = MISSING
    scheduler: dict[str, Any] = MISSING
    momentum_cycle: MomentumCycleConfig | None = MISSING


@dataclass
class TrainerConfig:
    """``conf/trainer``: the schedule and the run-time settings of :class:`lxl.harness.trainer.Trainer`."""

    epochs: int = MISSING
    batch_size: int = MISSING
    eval_batch_size: int = MISSING
    num_workers: int = MISSING
    grad_clip: float = MISSING
    val_every: int = MISSING
    max_steps: int | None = MISSING
    ema: float | None = MISSING  # horizon as a fraction of the run's steps
    precise_bn: int = MISSING
    limit_val_frames: int | None = MISSING
    log_every: int = MISSING
    checkpoint_every: int = MISSING
    precision: str = MISSING
    feature_cache: str | None = MISSING
    device: str = MISSING
    deterministic: bool = MISSING
    fast_step: bool = MISSING
    final_checkpoint: str = MISSING
    progress: bool = MISSING
    visualise_frames: int = MISSING
    distance_bins: list[Any] | None = MISSING  # metres
    tag_key: str | None = MISSING


@dataclass
class TrackingConfig:
    """``conf/tracking``: the MLflow store and how a run is grouped in it."""

    enabled: bool = MISSING
    uri: str = MISSING
    artifact_location: str = MISSING
    experiment: str = MISSING
    parent_run_id: str | None = MISSING
    sweep: str | None = MISSING
    skip_finished: bool = MISSING


@dataclass
class PathsConfig:
    """``paths`` of ``train.yaml``."""

    data_dir: str = MISSING
    root: str = MISSING
    output_dir: str = MISSING
    cache_dir: str | None = MISSING


@dataclass
class EvaluationConfig:
    """``evaluation`` of ``train.yaml``."""

    valid_box_filter: bool = MISSING
    exact_iou: bool = MISSING


@dataclass
class TrainConfig:
    """``conf/train.yaml`` (``lxl-train``, ``lxl.api.compose``): the groups in the order of its defaults list,
    then its own keys. ``view_transform`` and ``fusion`` are open (their keys are the chosen plugin's)."""

    grid: GridConfig = MISSING
    dataset: DatasetConfig = MISSING
    model: ModelConfig = MISSING
    radar: RadarConfig = MISSING
    image: ImageConfig = MISSING
    view_transform: Any = MISSING
    fusion: Any = MISSING
    head: HeadConfig = MISSING
    optim: OptimConfig = MISSING
    trainer: TrainerConfig = MISSING
    tracking: TrackingConfig = MISSING
    seed: int = MISSING
    resume: bool = MISSING
    run_name: str | None = MISSING
    paths: PathsConfig = MISSING
    evaluation: EvaluationConfig = MISSING


@dataclass
class EvalConfig(TrainConfig):
    """``conf/eval.yaml`` (``lxl-eval``): ``train.yaml`` plus what to evaluate."""

    checkpoint: str = MISSING
    split: str = MISSING
    dataset_root: str | None = MISSING


@dataclass
class PretrainDataConfig:
    """``pretrain.data``: the synthetic pretraining set (:class:`lxl.data.synthetic.SynthConfig` and where it lives)."""

    format: str = MISSING
    seed: int = MISSING
    frames: int = MISSING
    val_fraction: float = MISSING
    image_size: list[int] = MISSING
    image_scale: float = MISSING
    root: str = MISSING


@dataclass
class PretrainHeadConfig:
    """``pretrain.head``: :class:`lxl.image.pretrain_head.CenterNet2DHead` arguments (channels and strides wired)."""

    feat_channels: int = MISSING
    min_overlap: float = MISSING


@dataclass
class PretrainDecodeConfig:
    """``pretrain.decode``: :meth:`lxl.image.pretrain_head.CenterNet2DHead.decode` arguments."""

    top_k: int = MISSING
    nms_iou: float = MISSING
    max_per_image: int = MISSING
    score_threshold: float = MISSING


@dataclass
class PretrainConfig:
    """``pretrain`` of ``conf/pretrain.yaml``: the recipe of :mod:`lxl.harness.pretrain`."""

    data: PretrainDataConfig = MISSING
    classes: list[str] = MISSING
    image_mean: list[float] = MISSING
    image_std: list[float] = MISSING
    seed: int = MISSING
    epochs: int = MISSING
    batch_size: int = MISSING
    lr: float = MISSING
    weight_decay: float = MISSING
    warmup_steps: int = MISSING
    grad_clip: float = MISSING
    flip_prob: float = MISSING
    cache_images: bool = MISSING
    checkpoint_every: int = MISSING
    progress: bool = MISSING
    head: PretrainHeadConfig = MISSING
    decode: PretrainDecodeConfig = MISSING


@dataclass
class PretrainAppConfig(TrainConfig):
    """``conf/pretrain.yaml`` (``lxl-pretrain``): ``train.yaml`` (the presets' image and dataset) plus the recipe."""

    pretrain: PretrainConfig = MISSING


#: group -> schema; each is stored as ``<group>/<group>_schema`` (what the group's YAMLs list in their defaults)
GROUPS: dict[str, type] = {
    "grid": GridConfig,
    "dataset": DatasetConfig,
    "model": ModelConfig,
    "radar": RadarConfig,
    "image": ImageConfig,
    "head": HeadConfig,
    "optim": OptimConfig,
    "trainer": TrainerConfig,
    "tracking": TrackingConfig,
}
#: primary config -> schema, stored as ``<name>_schema``
PRIMARY: dict[str, type] = {"train": TrainConfig, "eval": EvalConfig, "pretrain": PretrainAppConfig}


def schema_name(group: str) -> str:
    return f"{group}_schema"


def register() -> None:
    """Store the schemas in Hydra's ConfigStore (idempotent)."""
    cs = ConfigStore.instance()
    for group, node in GROUPS.items():
        cs.store(group=group, name=schema_name(group), node=node)
    for name, node in PRIMARY.items():
        cs.store(name=schema_name(name), node=node)
