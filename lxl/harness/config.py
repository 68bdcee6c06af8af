"""OmegaConf resolvers, the config schema's registration and config helpers shared by the apps (imported before any
composition)."""

from __future__ import annotations

import hashlib
import inspect
import json
import math
import os
import time
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from lxl.errors import ConfigError  # noqa: F401  (re-exported: the harness raises it)
from lxl.harness import schema
from lxl.image.pretrained import PRETRAIN

# Keys that do not change what a run computes: excluded from the config hash used to skip finished runs.
NON_SEMANTIC_KEYS = ("paths", "hydra", "resume", "tracking", "run_name")
NON_SEMANTIC_TRAINER_KEYS = ("num_workers", "log_every", "checkpoint_every", "progress", "device")


def _run_id() -> str:
    """One id for every rank of a ``torchrun`` job (its rendezvous id), else a timestamp."""
    rid = os.environ.get("TORCHELASTIC_RUN_ID", "")
    if rid and rid != "none":
        return rid
    return time.strftime("%Y-%m-%d_%H-%M-%S")


def default_tracking_uri(root: str | Path = "outputs") -> str:
    """``$LXL_TRACKING_URI``, else the sqlite store ``<root>/mlflow.db`` (absolute)."""
    env = os.environ.get("LXL_TRACKING_URI", "").strip()
    return env or f"sqlite:///{Path(root).expanduser().resolve()}/mlflow.db"


def register_resolvers() -> None:
    if not OmegaConf.has_resolver("lxl.abspath"):
        OmegaConf.register_new_resolver("lxl.abspath", lambda p: str(Path(p).expanduser().resolve()))
    if not OmegaConf.has_resolver("lxl.tracking_uri"):
        OmegaConf.register_new_resolver("lxl.tracking_uri", lambda root: default_tracking_uri(root))
    if not OmegaConf.has_resolver("lxl.version"):
        from lxl import __version__

        OmegaConf.register_new_resolver("lxl.version", lambda: __version__)
    if not OmegaConf.has_resolver("lxl.run_id"):
        OmegaConf.register_new_resolver("lxl.run_id", _run_id, use_cache=True)
    if not OmegaConf.has_resolver("lxl.world_suffix"):
        OmegaConf.register_new_resolver("lxl.world_suffix", world_suffix)


def world_suffix(synth) -> str:
    """The part of a synthetic pretraining set's folder name that tells worlds with other images apart: ``""`` for
    a real dataset (``dataset.synth`` null) or a world without glare (the folders made before the knob keep their
    names), else ``_glare<g>``."""
    if synth is None:
        return ""
    glare = float(synth.get("glare", 0.0) or 0.0)
    return f"_glare{glare}" if glare > 0 else ""


def resolved_container(cfg: DictConfig) -> dict:
    """The resolved config as plain Python, without Hydra's own node."""
    c = OmegaConf.to_container(cfg, resolve=True)
    c.pop("hydra", None)
    return c


#: view-transform options added after runs of the plugin existed, with the value that is the plugin's behaviour
#: before the option: a stored config without the key gets it (:func:`upgrade_stored_config`), and the key at this
#: value leaves the config hash as it was (:func:`config_hash`), so earlier checkpoints load, finished runs are
#: still recognised and interrupted ones resume
LATER_VIEW_TRANSFORM_OPTIONS = {
    "sampling": {"assist": "none"},
    "depth_sampling": {"assist": "none", "depth_loss_weight": 3.0},
}


#: ``trainer.final_checkpoint``: what the final evaluation evaluates. ``best``: the checkpoint of the validation with
#: the best primary score (mmdet3d's save_best); ``last``: the model at the last validation, the run's end (no choice
#: among validations of the set that is reported: the per-epoch validations are then a learning curve only)
FINAL_CHECKPOINTS = ("best", "last")

#: options added after runs existed (dotted key -> the value that is the earlier behaviour): filled in on load
#: (:func:`upgrade_stored_config`) and, at that value, left out of the config hash (:func:`config_hash`)
LATER_OPTIONS = {"trainer.ema": None, "trainer.precise_bn": 0, "head.init": "mmdet3d", "trainer.deterministic": False,
                 "trainer.fast_step": False, "trainer.final_checkpoint": "best"}


def _pop_later_options(c: dict) -> None:
    for key, default in LATER_OPTIONS.items():
        section, _, leaf = key.rpartition(".")
        node = c.get(section)
        if isinstance(node, dict) and leaf in node and node[leaf] == default:
            node.pop(leaf)


def config_hash(cfg: DictConfig) -> str:
    """A short hash of everything that determines a run's results (data, model, optimisation, seed)."""
    c = resolved_container(cfg)
    for k in NON_SEMANTIC_KEYS:
        c.pop(k, None)
    for k in NON_SEMANTIC_TRAINER_KEYS:
        c.get("trainer", {}).pop(k, None)
    vt = c.get("view_transform")
    if isinstance(vt, dict):
        for k, v in LATER_VIEW_TRANSFORM_OPTIONS.get(vt.get("name"), {}).items():
            if k in vt and vt[k] == v:
                vt.pop(k)
    _pop_later_options(c)
    return hashlib.sha1(json.dumps(c, sort_keys=True, default=str).encode()).hexdigest()[:16]


def flatten(d: dict, prefix: str = "") -> dict[str, object]:
    """``{"a": {"b": 1}} -> {"a.b": 1}`` (lists kept as values)."""
    out: dict[str, object] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


register_resolvers()
schema.register()


def resume_mismatch(checkpoint: str | Path, stored_hash, current_hash: str) -> ConfigError:
    """``resume=true`` over a checkpoint that another configuration wrote."""
    return ConfigError("resume=true", f"the configuration that wrote {checkpoint} (config hash {stored_hash})",
                       f"config hash {current_hash}",
                       hint="resume with the same overrides, or start a new run in another paths.output_dir")


HEAD_INITS = ("mmdet3d", "prior")  # lxl.head.centerpoint.SeparateHead
PRECISION_NAMES = ("fp32", "bf16", "fp16", "auto")  # auto: bf16 where native, else fp32
# trainer key -> smallest allowed value (None: may be null = off)
_TRAINER_INTS = {"epochs": 1, "batch_size": 1, "eval_batch_size": 1, "num_workers": 0, "val_every": 0,
                 "log_every": 1, "checkpoint_every": 0, "visualise_frames": 0, "precise_bn": 0}
_TRAINER_OPTIONAL_INTS = {"max_steps": 1, "limit_val_frames": 1}


def _int(key: str, v, lo: int) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ConfigError(key, f"an integer >= {lo}", v)


# Hydra's own keys of a ``_target_`` node (not arguments of the target)
_HYDRA_KEYS = ("_target_", "_partial_", "_recursive_", "_convert_", "_args_")


def _check_arguments(prefix: str, fn, keys: list[str], wired: tuple[str, ...], what: str) -> None:
    """The keys of a config node against the arguments of ``fn`` (a class or a function), less those the caller
    wires; a key it does not take, or an argument without a default and without a key, is a :class:`ConfigError`."""
    target = fn.__init__ if inspect.isclass(fn) else fn
    params = [q for q in inspect.signature(target).parameters.values() if q.name not in ("self", *wired)]
    named = [q for q in params if q.kind in (q.POSITIONAL_OR_KEYWORD, q.KEYWORD_ONLY)]
    accepted = [q.name for q in named]
    if not any(q.kind is q.VAR_KEYWORD for q in params):
        for key in keys:
            if key not in accepted:
                raise ConfigError(f"{prefix}.{key}", f"an argument of {what}: {', '.join(accepted)}", got=key)
    for q in named:
        if q.default is q.empty and q.name not in keys:
            raise ConfigError(f"{prefix}.{q.name}", f"a value ({what} needs it)", got="nothing")


#: radar keys of configs stored before the radar keys became RadarBranch's arguments -> (section, key) today
LEGACY_RADAR_KEYS = {
    "max_points_per_pillar": ("pillar", "max_points_per_pillar"), "max_pillars": ("pillar", "max_pillars"),
    "pfn_channels": ("pillar", "feat_channels"), "second_channels": ("second", "out_channels"),
    "second_layers": ("second", "layer_nums"), "second_strides": ("second", "layer_strides"),
    "fpn_channels": ("fpn", "out_channels"), "fpn_strides": ("fpn", "upsample_strides"),
}


def upgrade_stored_config(stored: DictConfig) -> DictConfig:
    """A configuration stored in a checkpoint by an earlier lxl, in today's key layout (a copy): the flat radar
    keys (``radar.pfn_channels``, ...) move to ``radar.pillar`` / ``radar.second`` / ``radar.fpn``, and a view
    transform's options added since get the value of its earlier behaviour (:data:`LATER_VIEW_TRANSFORM_OPTIONS`).
    The values, and so the model, are unchanged; a config already in today's layout is returned as a copy."""
    out = OmegaConf.create(OmegaConf.to_container(stored, resolve=True))
    vt = out.get("view_transform")
    if vt is not None:  # options added to a plugin since: the value that is its earlier behaviour
        for k, v in LATER_VIEW_TRANSFORM_OPTIONS.get(vt.get("name"), {}).items():
            if k not in vt:
                vt[k] = v
    for key, default in LATER_OPTIONS.items():
        section, _, leaf = key.rpartition(".")
        if out.get(section) is not None and leaf not in out[section]:
            out[section][leaf] = default
    radar = out.get("radar")
    if radar is None or not any(k in radar for k in LEGACY_RADAR_KEYS):
        return out
    flat = OmegaConf.to_container(radar)
    nested: dict = {}
    for key, value in flat.items():
        section, new = LEGACY_RADAR_KEYS.get(key, (None, key))
        if section is None:
            nested[key] = value  # already a section (or a key nobody renamed): kept as it is
        else:
            nested.setdefault(section, {})[new] = value
    out.radar = nested
    return out


def check_schema(cfg: DictConfig) -> None:
    """The composed config against its schema (``lxl.harness.schema``): Hydra checks every config file and plain
    override while composing, this also catches a key added with ``+key=value`` (which Hydra lets past the schema)
    and a config that did not come from ``conf/`` (a checkpoint's). Raises :class:`ConfigError` naming the key."""
    from omegaconf.errors import OmegaConfBaseException

    c = OmegaConf.to_container(cfg, resolve=False)
    c.pop("hydra", None)
    node = schema.EvalConfig if "checkpoint" in c else schema.TrainConfig
    try:
        OmegaConf.merge(OmegaConf.structured(node), c)
    except OmegaConfBaseException as e:
        raise ConfigError(e.full_key or "<root>", "a key of the config schema (lxl/harness/schema.py) with a value of "
                          "its type", got=str(e).splitlines()[0]) from None


def check_option_config(cfg: DictConfig) -> None:
    """The composed config against its schema (:func:`check_schema`), then the groups whose keys depend on the
    option against the chosen class's constructor (the schema leaves them open): ``view_transform`` (its plugin),
    ``fusion`` (its fuser) and the ``_target_`` nodes ``optim.optimizer`` / ``optim.scheduler``. Raises
    :class:`ConfigError` naming the key.

    Run by ``lxl.api.compose`` and :func:`check_run_config`, so a misspelt key fails before anything is built."""
    from hydra.utils import get_object

    from lxl.fusion import FUSERS
    from lxl.view_transform.base import check_view_transform_config

    check_schema(cfg)
    check_view_transform_config(cfg.view_transform)
    keys = [str(k) for k in cfg.fusion.keys()]
    name = cfg.fusion.get("name")
    if name not in FUSERS:
        raise ConfigError("fusion.name", f"one of {', '.join(FUSERS.names())}",
                          got=name if "name" in keys else "nothing")
    _check_arguments("fusion", FUSERS.get(name), [k for k in keys if k != "name"],
                     ("image_channels", "radar_channels"), f"fusion {name!r}")
    # the trainer wires a scheduler's total_steps (the run's budget) where it takes one
    for key, wired in (("optimizer", ("params",)), ("scheduler", ("optimizer", "total_steps", "last_epoch"))):
        node = cfg.optim[key]
        target = node.get("_target_")
        try:
            fn = get_object(str(target))
        except Exception:  # noqa: BLE001  (any import failure: the key names what to fix)
            raise ConfigError(f"optim.{key}._target_", "an importable callable, e.g. torch.optim.AdamW",
                              got=target) from None
        _check_arguments(f"optim.{key}", fn, [str(k) for k in node.keys() if k not in _HYDRA_KEYS], wired, target)


def check_run_config(cfg: DictConfig) -> None:
    """Check what a run needs before it touches anything (data, folders, MLflow); raises :class:`ConfigError`."""
    check_option_config(cfg)
    tc = cfg.trainer
    for k, lo in _TRAINER_INTS.items():
        _int(f"trainer.{k}", tc[k], lo)
    for k, lo in _TRAINER_OPTIONAL_INTS.items():
        if tc[k] is not None:
            _int(f"trainer.{k}", tc[k], lo)
    ema = tc.get("ema")
    if ema is not None and (isinstance(ema, bool) or not isinstance(ema, (int, float)) or not 0 < ema <= 1):
        raise ConfigError("trainer.ema", "null (off) or the EMA horizon as a fraction of the run's steps, in (0, 1]",
                          ema)
    if cfg.head.get("init") not in HEAD_INITS:
        raise ConfigError("head.init", f"one of {', '.join(HEAD_INITS)}", cfg.head.get("init"))
    if tc.precision not in PRECISION_NAMES:
        raise ConfigError("trainer.precision", f"one of {', '.join(PRECISION_NAMES)}", tc.precision)
    if tc.get("final_checkpoint", "best") not in FINAL_CHECKPOINTS:
        raise ConfigError("trainer.final_checkpoint", f"one of {', '.join(FINAL_CHECKPOINTS)}",
                          tc.get("final_checkpoint"))
    try:
        clip = float(tc.grad_clip)
    except (TypeError, ValueError):
        clip = -1.0
    if not clip > 0:
        raise ConfigError("trainer.grad_clip", "a positive number (the gradient-norm clip)", tc.grad_clip)
    dev = str(tc.device)
    if dev not in ("auto", "cpu") and not dev.startswith("cuda"):
        raise ConfigError("trainer.device", "auto, cpu, cuda or cuda:N", dev)
    if dev.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError("trainer.device", "auto or cpu (no CUDA device is available here)", dev)
    if tc.precision == "fp16" and dev == "cpu":
        raise ConfigError("trainer.precision", "fp32 or bf16 on the CPU (fp16 autocast is GPU-only)", "fp16")
    ckpt = cfg.image.get("checkpoint")
    # image.checkpoint=pretrain names the lxl-pretrain file, made when the run starts (lxl.harness.pretrain)
    if ckpt is not None and ckpt != PRETRAIN and not Path(str(ckpt)).expanduser().is_file():
        raise ConfigError("image.checkpoint", "a local YOLOX checkpoint file (nothing is downloaded)", str(ckpt))
    root = cfg.dataset.get("root")
    if cfg.dataset.get("synth") is None and not Path(str(root)).is_dir():
        raise ConfigError("dataset.root", f"the folder of a real {cfg.dataset.kind} dataset (no such folder)",
                          str(root))
    strides = [int(v) for v in cfg.radar.second.layer_strides]
    total = math.prod(strides) if strides else 1
    pcr, ps = list(cfg.grid.pcr), list(cfg.grid.pillar_size)
    n = [int(round((pcr[3] - pcr[0]) / ps[0])), int(round((pcr[4] - pcr[1]) / ps[1]))]
    if any(v % total for v in n):
        raise ConfigError("grid.pillar_size", f"a pillar size that divides the range grid.pcr into a multiple of "
                          f"{total} pillars in x and y (the radar backbone's total stride)",
                          f"{ps} -> {n[0]} x {n[1]} pillars")
    bins = tc.get("distance_bins")
    if bins is not None:
        b = list(bins)
        if len(b) < 2 or any(not isinstance(x, (int, float)) for x in b) or any(x >= y for x, y in zip(b, b[1:])):
            raise ConfigError("trainer.distance_bins", "null or increasing distances in metres, e.g. [0, 25, 50]",
                              b)
