"""Frozen image features computed once: the neck outputs of every frame, stored on disk and read by every epoch
and every run of a sweep.

With the image backbone and neck frozen (``image.freeze: true``, BatchNorm statistics frozen too:
``image.norm_eval: true``) and no pixel augmentation (the flip acts on points and calibration, the image stays
as it is), the neck output of a frame is a constant of the (checkpoint, dataset, image scale). The trainable
part of the image branch (LXL's 1x1 projection to C_I, the depth head, the view transform) starts from it.

Layout of one cache entry, ``<cache_dir>/features/<key>/``::

    meta.json           what the key hashes (checkpoint sha256, encoder sizes, dataset, image scale, ...), the
                        storage dtype, the frame ids in row order, and each level's (C, h, w)
    level<l>.npy        (N_frames, C, h_l, w_l) float16, or bfloat16 stored as int16 bits

An entry is written into ``<key>.tmp-<pid>/`` and renamed into place once complete (a rename of a folder is
atomic), under an ``flock`` on ``<key>.lock``: when parallel jobs ask for the same entry at once, one computes
it and the others wait for the lock, then read it. A killed writer leaves only its temporary folder (removed by
the next writer); a reader never sees a half-written entry.

Precision: fp16 keeps 11 significant bits (relative rounding error <= 2^-11 ~ 4.9e-4), bf16 8 (2^-8 ~ 3.9e-3);
the neck outputs are SiLU activations of BatchNorm'd convolutions, far inside fp16's range.

    cache = FeatureCache.ensure(cfg, model.camera.encoder, frame_sets, cache_dir)
    batch = cache.attach(batch)          # batch.neck_feats: the frames' neck outputs (float32)
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from lxl.errors import ConfigError
from lxl.image.normalize import normalize_images
from lxl.io import write_json_atomic
from lxl.types import Batch

FORMAT_VERSION = 1
STORAGES = ("fp16", "bf16")
SIZE_DIVISOR = 32  # the collate's padding (lxl.data.torch_data.Collate.size_divisor)


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def check_cacheable(cfg: DictConfig, encoder: torch.nn.Module | None) -> None:
    """The run may use the feature cache: a camera model whose backbone and neck are loaded from a checkpoint
    and frozen with their BatchNorm statistics (otherwise the neck outputs change while training).

    Args:
        cfg: the run's config with ``image.checkpoint`` resolved to a file.
        encoder: the built :class:`lxl.image.ImageEncoder` (None: the model has no camera branch).

    Raises:
        ConfigError: naming the key that makes the features change.
    """
    if encoder is None or "camera" not in cfg.model.modalities:
        raise ConfigError("trainer.feature_cache", "null for a radar-only model (it has no image features)",
                          cfg.trainer.feature_cache)
    img = cfg.image
    if img.checkpoint is None or not Path(str(img.checkpoint)).is_file():
        raise ConfigError("image.checkpoint", "a checkpoint file when trainer.feature_cache is set (a randomly "
                          "initialised frozen encoder differs from seed to seed)", img.checkpoint)
    if not encoder.frozen:
        raise ConfigError("image.freeze", "true (or auto with a checkpoint) when trainer.feature_cache is set (a "
                          "trained encoder's features change every step)", img.freeze)
    if img.norm_eval is not True:
        raise ConfigError("image.norm_eval", "true when trainer.feature_cache is set (BatchNorm running statistics "
                          "updated in training change the features)", img.norm_eval)


def _dataset_identity(cfg: DictConfig) -> dict:
    """What identifies the images: the resolved root and, for a synthetic dataset, its manifest (its generation
    parameters, which fix every byte); for real data the root alone (a real release does not change)."""
    root = Path(cfg.dataset.root).resolve()
    ident = {"kind": str(cfg.dataset.kind), "root": str(root)}
    manifest = root / "synth_manifest.json"
    if manifest.is_file():
        ident["manifest"] = json.loads(manifest.read_text())
    return ident


def cache_description(cfg: DictConfig, storage: str, frame_ids: Sequence[str]) -> dict:
    """Everything the neck outputs depend on, and the storage: hashed into the entry's key."""
    if storage not in STORAGES:
        raise ConfigError("trainer.feature_cache", f"one of {list(STORAGES)} or null", storage)
    img = OmegaConf.to_container(cfg.image, resolve=True)
    return {
        "format": FORMAT_VERSION,
        "storage": storage,
        "checkpoint_sha256": file_sha256(img["checkpoint"]),
        "encoder": {k: img[k] for k in ("deepen_factor", "widen_factor", "neck_channels", "num_csp_blocks")},
        "dataset": _dataset_identity(cfg),
        "image_scale": float(cfg.dataset.get("image_scale", 1.0)),
        "image_mean": [float(v) for v in cfg.dataset.image_mean],
        "image_std": [float(v) for v in cfg.dataset.image_std],
        "size_divisor": SIZE_DIVISOR,
        "frames": list(frame_ids),
    }


def cache_key(desc: dict) -> str:
    return hashlib.sha256(json.dumps(desc, sort_keys=True).encode()).hexdigest()[:24]


def _to_storage(x: torch.Tensor, storage: str) -> np.ndarray:
    """(..., ) float tensor -> the numpy array stored (fp16, or bf16 bits as int16)."""
    if storage == "fp16":
        return x.to(torch.float16).numpy()
    return x.to(torch.bfloat16).view(torch.int16).numpy()


def _from_storage(a: np.ndarray, storage: str) -> torch.Tensor:
    """The stored array -> float32 tensor."""
    t = torch.from_numpy(np.ascontiguousarray(a))
    if storage == "bf16":
        t = t.view(torch.bfloat16)
    return t.float()


@torch.no_grad()
def neck_outputs(encoder: torch.nn.Module, batch: Batch, image_mean, image_std) -> list[torch.Tensor]:
    """The frozen encoder's neck outputs of a batch, per level (B, C_neck, h_l, w_l), as the model computes them
    (``normalize_images`` then backbone and neck; the projection to C_I is not applied), computed on the encoder's
    device and returned on the CPU, where the cache stores them."""
    b, n = batch.images.shape[:2]
    if n != 1:
        raise ValueError(f"feature cache: expected one camera per frame, got {n}")
    device = next(encoder.parameters()).device
    x = normalize_images(batch.images.to(device), batch.image_sizes.to(device), image_mean, image_std)
    x = x.flatten(0, 1)  # (B, 1, 3, H, W) -> (B, 3, H, W)
    was_training = encoder.training
    encoder.eval()
    try:
        return [f.float().cpu() for f in encoder.neck(encoder.backbone(x))]
    finally:
        encoder.train(was_training)


class FeatureCache:
    """A complete cache entry, memory-mapped: the neck outputs of its frames. Pickles as its folder (a DataLoader
    worker re-opens the memory maps instead of receiving a copy of the arrays)."""

    def __init__(self, folder: Path) -> None:
        self._open(folder)

    def __getstate__(self) -> dict:
        return {"folder": str(self.folder)}

    def __setstate__(self, state: dict) -> None:
        self._open(state["folder"])

    def _open(self, folder) -> None:
        self.folder = Path(folder)
        self.meta = json.loads((self.folder / "meta.json").read_text())
        self.storage: str = self.meta["storage"]
        self.row = {fid: i for i, fid in enumerate(self.meta["frames"])}
        self.levels = [np.load(self.folder / f"level{i}.npy", mmap_mode="r") for i in range(len(self.meta["shapes"]))]

    def __len__(self) -> int:
        return len(self.row)

    def get(self, frame_ids: Sequence[str]) -> tuple[torch.Tensor, ...]:
        """Per level (B, C, h_l, w_l) float32 neck outputs of ``frame_ids``.

        Raises:
            KeyError: a frame the entry does not hold.
        """
        missing = [f for f in frame_ids if f not in self.row]
        if missing:
            raise KeyError(f"feature cache {self.folder}: frames {missing[:5]} are not cached")
        rows = [self.row[f] for f in frame_ids]
        return tuple(_from_storage(lv[rows], self.storage) for lv in self.levels)

    def attach(self, batch: Batch) -> Batch:
        """``batch`` with ``neck_feats`` set to its frames' cached neck outputs, per level (B, 1, C, h_l, w_l)."""
        return replace(batch, neck_feats=tuple(f.unsqueeze(1) for f in self.get(batch.frame_ids)))  # one camera

    @classmethod
    def ensure(cls, cfg: DictConfig, encoder: torch.nn.Module, batches_of: Callable[[], Iterable[Batch]],
               frame_ids: Sequence[str], cache_dir: str | Path, storage: str, progress: bool = False,
               log=None) -> FeatureCache:
        """The cache entry of ``frame_ids`` for this config, computed first if absent.

        Args:
            cfg: the run's config, ``image.checkpoint`` resolved to a file.
            encoder: the frozen :class:`lxl.image.ImageEncoder` (loaded from ``cfg.image.checkpoint``).
            batches_of: a callable returning an iterable of :class:`Batch` covering exactly ``frame_ids`` (in any
                order, each frame once, images as the training loader gives them); called only when computing.
            frame_ids: the frames to hold (e.g. the train and val splits).
            cache_dir: ``<cache_dir>/features/`` holds the entries.
            storage: ``fp16`` or ``bf16``.
        """
        check_cacheable(cfg, encoder)
        desc = cache_description(cfg, storage, sorted(frame_ids))
        key = cache_key(desc)
        root = Path(cache_dir) / "features"
        root.mkdir(parents=True, exist_ok=True)
        final = root / key
        lock_path = root / f"{key}.lock"
        with open(lock_path, "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # one writer; the others wait here, then find the entry complete
            if not (final / "meta.json").is_file():
                if log:
                    log(f"feature cache: computing the neck outputs of {len(desc['frames'])} frames into {final}")
                _write_entry(final, desc, encoder, batches_of(), tuple(cfg.dataset.image_mean),
                             tuple(cfg.dataset.image_std), progress)
            elif log:
                log(f"feature cache: reading {final}")
        return cls(final)


def _write_entry(final: Path, desc: dict, encoder, batches: Iterable[Batch], image_mean, image_std,
                 progress: bool) -> None:
    for stale in final.parent.glob(f"{final.name}.tmp-*"):  # a killed writer's leftovers (we hold the lock)
        shutil.rmtree(stale, ignore_errors=True)
    tmp = final.parent / f"{final.name}.tmp-{os.getpid()}"
    tmp.mkdir()
    storage = desc["storage"]
    row = {fid: i for i, fid in enumerate(desc["frames"])}
    n = len(row)
    arrays: list[np.lib.format.open_memmap] = []
    filled = np.zeros(n, dtype=bool)
    try:
        with tqdm(total=n, desc="feature cache", unit="frame", disable=not progress) as bar:
            for batch in batches:
                feats = neck_outputs(encoder, batch, image_mean, image_std)
                if not arrays:
                    dtype = np.float16 if storage == "fp16" else np.int16
                    for i, f in enumerate(feats):
                        arrays.append(np.lib.format.open_memmap(tmp / f"level{i}.npy", mode="w+", dtype=dtype,
                                                                shape=(n, *f.shape[1:])))
                for j, fid in enumerate(batch.frame_ids):
                    r = row[fid]
                    for a, f in zip(arrays, feats):
                        if tuple(f.shape[1:]) != a.shape[1:]:
                            raise ValueError(f"feature cache: frame {fid}: neck output {tuple(f.shape[1:])} differs "
                                             f"from {a.shape[1:]} (frames of different image sizes)")
                        a[r] = _to_storage(f[j], storage)
                    filled[r] = True
                bar.update(len(batch.frame_ids))
        if not filled.all():
            raise ValueError(f"feature cache: {int((~filled).sum())} frames were not computed")
        for a in arrays:
            a.flush()
        meta = dict(desc, shapes=[list(a.shape[1:]) for a in arrays])
        write_json_atomic(tmp / "meta.json", meta)
        os.rename(tmp, final)  # files and folder were made with open()/mkdir(): the user's umask applies
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


class AttachedLoader:
    """A loader of :class:`Batch` whose batches get their cached neck outputs (``FeatureCache.attach``)."""

    def __init__(self, loader, cache: FeatureCache) -> None:
        self.loader, self.cache = loader, cache

    def __len__(self) -> int:
        return len(self.loader)

    def __iter__(self):
        for batch in self.loader:
            yield self.cache.attach(batch)
