"""OmegaConf resolvers and config helpers shared by the apps (imported before any composition)."""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

# Keys that do not change what a run computes: excluded from the config hash used to skip finished runs.
NON_SEMANTIC_KEYS = ("paths", "hydra", "resume", "tracking", "run_name")
NON_SEMANTIC_TRAINER_KEYS = ("num_workers", "log_every", "checkpoint_every", "progress", "device")


def _run_id() -> str:
    """One id for every rank of a ``torchrun`` job (its rendezvous id), else a timestamp."""
    rid = os.environ.get("TORCHELASTIC_RUN_ID", "")
    if rid and rid != "none":
        return rid
    return time.strftime("%Y-%m-%d_%H-%M-%S")


def register_resolvers() -> None:
    if not OmegaConf.has_resolver("lxl.abspath"):
        OmegaConf.register_new_resolver("lxl.abspath", lambda p: str(Path(p).expanduser().resolve()))
    if not OmegaConf.has_resolver("lxl.run_id"):
        OmegaConf.register_new_resolver("lxl.run_id", _run_id, use_cache=True)


def resolved_container(cfg: DictConfig) -> dict:
    """The resolved config as plain Python, without Hydra's own node."""
    c = OmegaConf.to_container(cfg, resolve=True)
    c.pop("hydra", None)
    return c


def config_hash(cfg: DictConfig) -> str:
    """A short hash of everything that determines a run's results (data, model, optimisation, seed)."""
    c = resolved_container(cfg)
    for k in NON_SEMANTIC_KEYS:
        c.pop(k, None)
    for k in NON_SEMANTIC_TRAINER_KEYS:
        c.get("trainer", {}).pop(k, None)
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
