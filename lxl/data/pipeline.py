"""Config -> data: make sure the dataset exists, open a split, build its transforms and DataLoader."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from torch.utils.data import DataLoader, Sampler

from lxl.data.readers import KittiLayoutDataset, open_dataset
from lxl.data.stats import load_or_compute_stats
from lxl.data.synthetic import MANIFEST, SynthConfig, check_output_folder, generate_dataset
from lxl.data.torch_data import Collate, FrameDataset
from lxl.data.transforms import (
    ClassFilter,
    Compose,
    FieldOfViewFilter,
    NormalizeFeatures,
    PointRangeFilter,
    RandomFlipY,
    ResizeImage,
    SelectFeatures,
)
from lxl.errors import ConfigError, DataFormatError, ForeignFolderError

REAL_DATA_HINT = "for real data use dataset=vod (View-of-Delft) or dataset=tj4d (TJ4DRadSet) with dataset.root=DIR"


def _real_layout(root: Path) -> str | None:
    """``"View-of-Delft"`` / ``"TJ4DRadSet"`` when ``root`` (or its release folder inside) has that layout."""
    for base in (root, root / "view_of_delft_PUBLIC"):
        if (base / "lidar" / "ImageSets").is_dir() or (base / "lidar" / "training").is_dir():
            return "View-of-Delft"
    for base in (root, root / "TJ4DRadSet_4DRadar"):
        if (base / "ImageSets").is_dir() and (base / "training").is_dir():
            return "TJ4DRadSet"
    return None


def _root_is_the_synthetic_default(cfg: DictConfig) -> bool:
    """Whether ``dataset.root`` is the synthetic config's own location (an interpolation under ``paths``)."""
    raw = OmegaConf.to_container(cfg.dataset, resolve=False).get("root")
    return isinstance(raw, str) and "${" in raw


def _dataset_chosen_on_the_command_line() -> bool:
    """Whether the ``dataset`` config group was set explicitly (``dataset=vod_synth``) in this Hydra run."""
    try:
        from hydra.core.hydra_config import HydraConfig

        task = list(HydraConfig.get().overrides.task)
    except (ImportError, ValueError, AttributeError):  # not under a Hydra app (lxl.api.compose)
        return False
    return any(o.lstrip("+~").split("=", 1)[0] == "dataset" for o in task)


def ensure_dataset(cfg: DictConfig, progress: bool = True) -> Path:
    """The dataset root. A synthetic dataset (``dataset.synth`` set) is generated when missing and completed when
    an earlier generation was cut short (the generator skips finished frames); a real one must exist.

    The generator writes only into a missing or empty folder or its own dataset with the same parameters, so a
    synthetic config pointed at a user's folder (e.g. ``dataset.root=<a real dataset>`` without
    ``dataset=vod``) fails before anything is written. A missing ``dataset.root`` is created only where the
    config is explicitly synthetic: its default location under ``paths.data_dir``, or a ``dataset=..._synth``
    choice on the command line (or an empty folder the user made).

    Raises:
        ForeignFolderError: naming ``dataset.root``, for a folder the generator must not write into.
        FileNotFoundError: a real dataset's missing ``dataset.root``.
    """
    root = Path(cfg.dataset.root)
    synth = cfg.dataset.get("synth")
    if synth is None:
        if not root.exists():
            raise FileNotFoundError(f"dataset.root {root}: no such folder (set dataset.root=/path/to/the/dataset)")
        return root
    scfg = SynthConfig.from_node(synth, cfg.dataset.kind)  # every knob of dataset.synth (overrides included)
    real = _real_layout(root) if root.is_dir() and not (root / MANIFEST).exists() else None
    if real is not None:
        raise ForeignFolderError(
            root, "dataset.root", f"a folder for the synthetic {scfg.format} dataset that dataset.synth describes",
            f"a real {real} dataset; {REAL_DATA_HINT}; nothing was written",
        )
    if not root.exists() and not root.is_symlink() and not (
        _root_is_the_synthetic_default(cfg) or _dataset_chosen_on_the_command_line()
    ):
        raise ForeignFolderError(
            root, "dataset.root", "an existing folder (this config is synthetic; its own dataset.root lies under "
            "paths.data_dir)", f"a missing folder; {REAL_DATA_HINT}, or choose dataset={scfg.format}_synth "
            "explicitly (or create the empty folder) to generate synthetic data there",
        )
    try:
        resuming = check_output_folder(root, scfg)
    except ForeignFolderError as e:
        hint = "use another dataset.root or paths.data_dir" if e.field == "manifest" else REAL_DATA_HINT
        raise ForeignFolderError(e.path, "dataset.root", e.expected, f"{e.got}; {hint}") from None
    generate_dataset(root, scfg, progress=progress and not resuming)
    return root


def needs_true_depth(cfg: DictConfig) -> bool:
    """Whether the model reads the true depth: a camera model whose view transform declares ``true_depth`` in its
    ``needs`` (the one place that asks for the dataset's depth maps)."""
    from lxl.view_transform import VIEW_TRANSFORMS
    from lxl.view_transform.base import TRUE_DEPTH

    return "camera" in cfg.model.modalities and TRUE_DEPTH in VIEW_TRANSFORMS.get(cfg.view_transform.name).needs


def open_split(cfg: DictConfig, split: str) -> KittiLayoutDataset:
    """One split of the configured dataset, with images for a camera model and the depth maps when
    ``dataset.depth_maps`` asks for them or the view transform needs the true depth (:func:`needs_true_depth`).

    Raises:
        ConfigError: the view transform needs the true depth and the dataset has no depth maps (real VoD /
            TJ4DRadSet), naming the view transform and the folder.
    """
    needed = needs_true_depth(cfg)
    try:
        return open_dataset(cfg.dataset.root, dataset=cfg.dataset.kind, split=split, radar=cfg.dataset.radar,
                            images=bool(cfg.dataset.images) and "camera" in cfg.model.modalities,
                            depth_maps=needed or bool(cfg.dataset.get("depth_maps", False)))
    except DataFormatError as e:
        if not needed or e.field != "depth maps":
            raise
        raise ConfigError(f"view_transform={cfg.view_transform.name}", "a dataset with true depth maps (the plugin "
                          "needs true_depth; synthetic datasets have them: dataset=vod_synth or tj4d_synth)",
                          got=f"{e.path}: {e.got}") from None


def feature_stats(cfg: DictConfig, progress: bool = False) -> dict:
    """Train-split mean/std of the point features (cached, see ``lxl.data.stats``)."""
    train = open_dataset(cfg.dataset.root, dataset=cfg.dataset.kind, split=cfg.dataset.train_split,
                         radar=cfg.dataset.radar, images=False)
    stats, _ = load_or_compute_stats(train, cfg.get("paths", {}).get("cache_dir"), progress=progress)
    return stats


def build_transforms(cfg: DictConfig, train: bool, stats: dict) -> Compose:
    """The paper's pipeline: feature selection, resize, range and FOV filters, classes, normalisation, flip."""
    ts = [SelectFeatures(tuple(cfg.dataset.features))]
    scale = float(cfg.dataset.get("image_scale", 1.0))
    if scale != 1.0:
        ts.append(ResizeImage(scale=scale))
    ts += [PointRangeFilter(tuple(cfg.grid.pcr)), FieldOfViewFilter(), ClassFilter(tuple(cfg.dataset.classes)),
           NormalizeFeatures(stats["mean"], stats["std"])]
    if train and cfg.model.point_flip_prob > 0:
        ts.append(RandomFlipY(float(cfg.model.point_flip_prob)))
    return Compose(ts)


def build_dataset(cfg: DictConfig, split: str, train: bool, stats: dict, seed: int = 0) -> FrameDataset:
    return FrameDataset(open_split(cfg, split), build_transforms(cfg, train, stats), seed=seed)


def build_loader(cfg: DictConfig, dataset: FrameDataset, batch_size: int, shuffle: bool, num_workers: int = 0,
                 sampler: Sampler | None = None, generator=None) -> DataLoader:
    collate = Collate(tuple(cfg.dataset.classes), with_images=dataset.reader.images)
    return DataLoader(dataset, batch_size=batch_size, shuffle=shuffle and sampler is None, sampler=sampler,
                      num_workers=num_workers, collate_fn=collate, persistent_workers=num_workers > 0,
                      generator=generator, drop_last=False)
