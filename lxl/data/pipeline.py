"""Config -> data: make sure the dataset exists, open a split, build its transforms and DataLoader."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig
from torch.utils.data import DataLoader, Sampler

from lxl.data.readers import KittiLayoutDataset, open_dataset
from lxl.data.stats import load_or_compute_stats
from lxl.data.synthetic import SynthConfig, generate_dataset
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


def ensure_dataset(cfg: DictConfig, progress: bool = True) -> Path:
    """The dataset root. A synthetic dataset (``dataset.synth`` set) is generated when missing and completed when
    an earlier generation was cut short (the generator skips finished frames); a real one must exist."""
    root = Path(cfg.dataset.root)
    synth = cfg.dataset.get("synth")
    if synth is not None:
        fresh = not (root / "synth_manifest.json").exists()
        generate_dataset(root, SynthConfig(frames=int(synth.frames), seed=int(synth.seed), format=cfg.dataset.kind,
                                           image_size=tuple(synth.image_size)), progress=progress and fresh)
    elif not root.exists():
        raise FileNotFoundError(f"dataset.root {root}: no such folder (set dataset.root=/path/to/the/dataset)")
    return root


def open_split(cfg: DictConfig, split: str) -> KittiLayoutDataset:
    return open_dataset(cfg.dataset.root, dataset=cfg.dataset.kind, split=split, radar=cfg.dataset.radar,
                        images=bool(cfg.dataset.images) and "camera" in cfg.model.modalities)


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
