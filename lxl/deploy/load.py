"""Loading a trained detector for deployment: an ``lxl-train`` checkpoint (``.pt``) or an ``lxl-export`` ONNX file.

Both carry what prediction needs besides the weights: the resolved model config and the radar point features'
normalisation statistics (the train split's mean / std, :mod:`lxl.data.stats`). A checkpoint written before the
statistics were stored in it gets them from its training dataset when that is still at ``dataset.root`` (cached,
as training computed them); without it the checkpoint cannot be used on other data, which is said in one line.
An ONNX file holds both in its metadata (``config``, ``feature_stats``), so it runs with nothing else.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig, OmegaConf, open_dict

from lxl.errors import ConfigError

#: the checkpoint key / ONNX metadata key of the normalisation statistics (a JSON string)
STATS_KEY = "feature_stats"
#: the ONNX metadata key of the resolved model config (YAML)
CONFIG_KEY = "config"


@dataclass
class Deployed:
    """A detector ready to predict: ``predict(batch)`` (torch or onnxruntime), its config and statistics.

    Attributes:
        model: the torch detector (for an ONNX file: built from the stored config with random weights; only its
            pillarisation and head decoding, which hold no weights, run).
        runner: what predicts (``model`` itself, or an :class:`lxl.deploy.onnx.OnnxDetector`).
        backend: ``torch`` or ``onnxruntime``.
    """

    model: object
    runner: object
    cfg: DictConfig
    stats: dict
    backend: str
    source: Path
    parts: tuple[Path, ...] = ()  # the checkpoints a gate file names (part of a prediction folder's identity)

    def predict(self, batch):
        return self.runner.predict(batch)


def training_stats(cfg: DictConfig, source: Path) -> dict:
    """The statistics of a checkpoint that has none: recomputed (or read from the cache) from its training split."""
    from lxl.data.pipeline import feature_stats
    from lxl.errors import DataFormatError

    try:
        return feature_stats(cfg)
    except DataFormatError as e:
        raise ConfigError("checkpoint", f"a checkpoint with its {STATS_KEY} (lxl-train stores them) or its training "
                          f"dataset at dataset.root={cfg.dataset.root}", f"{source}: neither ({e.path}: {e.got})"
                          ) from None


def read_config(path: str | Path) -> tuple[DictConfig, dict]:
    """(config, statistics) of an ``lxl-train`` checkpoint, without building its model."""
    from lxl.harness.checkpoint import read_training_checkpoint
    from lxl.harness.config import upgrade_stored_config

    path = Path(path).expanduser()
    c = read_training_checkpoint(path)
    cfg = upgrade_stored_config(OmegaConf.create(c["config"]))
    return cfg, json.loads(c[STATS_KEY]) if STATS_KEY in c else training_stats(cfg, path)


def load_checkpoint(path: str | Path, dataset_root: str | None = None):
    """(model in eval mode, config, statistics) of an ``lxl-train`` checkpoint."""
    from lxl.build import build_model
    from lxl.harness.checkpoint import read_training_checkpoint
    from lxl.harness.config import upgrade_stored_config

    path = Path(path).expanduser()
    c = read_training_checkpoint(path)
    cfg = upgrade_stored_config(OmegaConf.create(c["config"]))
    if dataset_root:
        with open_dict(cfg):
            cfg.dataset.root, cfg.dataset.synth = str(dataset_root), None
    model = build_model(cfg)
    try:
        model.load_state_dict(c["model"])
    except RuntimeError as e:
        raise ConfigError("checkpoint", "weights that fit the model its config builds (a checkpoint of this lxl)",
                          f"{path}: {str(e).splitlines()[0]}") from None
    stats = json.loads(c[STATS_KEY]) if STATS_KEY in c else training_stats(cfg, path)
    return model.eval(), cfg, stats


def shell_model(cfg: DictConfig):
    """The torch detector of ``cfg`` with random weights and no image checkpoint to read (an ONNX file's host)."""
    from lxl.build import build_model

    cfg = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    if "image" in cfg:
        with open_dict(cfg):
            cfg.image.checkpoint, cfg.image.freeze = None, False
            if "norm_eval" in cfg.image:
                cfg.image.norm_eval = False
    return build_model(cfg).eval()


def onnx_metadata(path: Path) -> dict[str, str]:
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    try:
        sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own exception types for a foreign or damaged file
        raise ConfigError("checkpoint", "an ONNX file written by lxl-export", f"{path}: {type(e).__name__}: "
                          f"{str(e).splitlines()[0] if str(e) else ''}") from None
    return dict(sess.get_modelmeta().custom_metadata_map)


def load_deployed(path: str | Path, device: str = "cpu", threads: int | None = None,
                  dataset_root: str | None = None) -> Deployed:
    """A checkpoint (``.pt``), an exported ONNX file (``.onnx``) or an ``lxl-gate`` gate file (``.json``: LXL and
    LXL-R behind the illumination gate, :mod:`lxl.deploy.gate`) as a :class:`Deployed` detector.

    Raises:
        ConfigError: a missing, foreign or incomplete file (one line naming it and what was expected).
    """
    import torch

    path = Path(path).expanduser()
    if not path.is_file():
        raise ConfigError("checkpoint", "an existing .pt checkpoint (lxl-train), .onnx file (lxl-export) or gate "
                          ".json (lxl-gate)",
                          f"{path}: no such file")
    if path.suffix == ".json":  # a gate file of lxl-gate: LXL and LXL-R behind the illumination gate
        if threads:
            torch.set_num_threads(int(threads))
        return load_gated(path, device)
    if path.suffix == ".onnx":
        try:
            import onnxruntime  # noqa: F401
        except ImportError:
            raise ConfigError("checkpoint", "onnxruntime installed to run an .onnx file (pip install 'lxl[deploy]')",
                              "not installed") from None
        from lxl.deploy.onnx import OnnxDetector

        if device != "cpu":
            raise ConfigError("device", "cpu for an .onnx file (lxl runs onnxruntime's CPU provider)", device)
        meta = onnx_metadata(path)
        missing = [k for k in (CONFIG_KEY, STATS_KEY) if k not in meta]
        if missing:
            raise ConfigError("checkpoint", f"an ONNX file from lxl-export with {' and '.join(missing)} in its "
                              "metadata (re-export it with this lxl)", str(path))
        cfg = OmegaConf.create(meta[CONFIG_KEY])
        model = shell_model(cfg)
        runner = OnnxDetector(path, model, threads=threads)
        return Deployed(model, runner, cfg, json.loads(meta[STATS_KEY]), "onnxruntime", path)
    if threads:
        torch.set_num_threads(int(threads))
    model, cfg, stats = load_checkpoint(path, dataset_root)
    model = model.to(device)
    return Deployed(model, model, cfg, stats, "torch", path)


def load_gated(path: Path, device: str = "cpu"):
    """A :class:`Deployed` gated detector from an ``lxl-gate`` gate file (its two checkpoints' paths)."""
    from lxl.deploy.gate import GatedDetector, Thresholds, compatible, read_gate_file

    d = read_gate_file(path)
    m1, c1, s1 = load_checkpoint(d["lxl"])
    m2, c2, s2 = load_checkpoint(d["lxl_r"])
    compatible(c1, c2, s1, s2, f"checkpoint ({path})")
    m1, m2 = m1.to(device), m2.to(device)
    runner = GatedDetector(m1, m2, Thresholds.from_dict(d["thresholds"], f"{path}: thresholds"))
    return Deployed(m1, runner, c1, s1, "torch (gated)", Path(path), parts=(Path(d["lxl"]), Path(d["lxl_r"])))
