"""Atomic, ``weights_only``-loadable training checkpoints (model, optimiser, scheduler, RNG states, position).

Everything stored is a tensor, a number, a string or a container of those, so
``torch.load(path, weights_only=True)`` loads it without executing arbitrary pickle code.
"""

from __future__ import annotations

import os
import random
import tempfile
from pathlib import Path

import numpy as np
import torch

from lxl.errors import NoSpaceError, is_disk_full
from lxl.io import fix_mode

CHECKPOINT_DIR = "checkpoints"
LAST = "last.pt"
BEST = "best.pt"


def rng_state() -> dict:
    """Python, numpy and torch RNG states as weights-only-safe values."""
    py = random.getstate()
    kind, keys, pos, has_gauss, cached = np.random.get_state()  # noqa: NPY002 (the legacy global state)
    state = {
        "python": [py[0], list(py[1]), py[2]],
        "numpy": {"kind": kind, "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "cached": float(cached)},
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = state["numpy"]
    keys = n["keys"].cpu().numpy().astype(np.uint32)
    np.random.set_state((n["kind"], keys, n["pos"], n["has_gauss"], n["cached"]))  # noqa: NPY002
    # a checkpoint loaded with map_location=cuda holds the states on the GPU; generators take CPU byte tensors
    torch.set_rng_state(state["torch"].cpu())
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([t.cpu() for t in state["cuda"]])


def save_atomic(obj: dict, path: str | Path) -> Path:
    """``torch.save`` to a temp file in the same folder, then rename (never a half-written checkpoint)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    os.close(fd)
    try:
        torch.save(obj, tmp)
        fix_mode(tmp)
        os.replace(tmp, path)
    except (OSError, RuntimeError) as e:
        if is_disk_full(e, path.parent):
            raise NoSpaceError(path) from None
        raise
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def load(path: str | Path, map_location="cpu") -> dict:
    """Load a checkpoint with ``weights_only=True``; a missing or foreign file is a clear error."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:
        raise ValueError(f"{path}: not a loadable lxl checkpoint ({type(e).__name__}: {e})") from None


def last_path(run_dir: str | Path) -> Path:
    """A run folder's resume checkpoint, ``<run_dir>/checkpoints/last.pt`` (it may not exist yet)."""
    return Path(run_dir) / CHECKPOINT_DIR / LAST


def read_training_checkpoint(path: Path) -> dict:
    """An lxl-train checkpoint (with its model and config), for lxl-eval and lxl-export; a missing or unreadable one
    is a :class:`~lxl.errors.ConfigError` naming ``checkpoint``."""
    from lxl.errors import ConfigError

    if not path.is_file():
        raise ConfigError("checkpoint", "an existing checkpoint file", f"{path}: no such checkpoint")
    try:
        c = load(path)
    except ValueError as e:
        raise ConfigError("checkpoint", "an lxl checkpoint (written by lxl-train)", str(e)) from None
    if "config" not in c or "model" not in c:
        raise ConfigError("checkpoint", "an lxl training checkpoint (with its model and config)", str(path))
    return c
