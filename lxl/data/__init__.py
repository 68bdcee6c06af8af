"""Data layer: readers for the real VoD / TJ4DRadSet layouts, the synthetic generator, transforms, loading.

The names below are loaded on first access (module ``__getattr__``), so that ``import lxl.data.kitti`` -- the
label parser the evaluation uses -- does not import the readers and, through them, torch and OpenCV.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_LAZY = {
    "TJ4D_CLASSES": "lxl.data.readers",
    "TJ4D_POINT_FEATURES": "lxl.data.readers",
    "VOD_CLASSES": "lxl.data.readers",
    "VOD_POINT_FEATURES": "lxl.data.readers",
    "TJ4DDataset": "lxl.data.readers",
    "VoDDataset": "lxl.data.readers",
    "open_dataset": "lxl.data.readers",
}

__all__ = [
    "TJ4D_CLASSES",
    "TJ4D_POINT_FEATURES",
    "VOD_CLASSES",
    "VOD_POINT_FEATURES",
    "TJ4DDataset",
    "VoDDataset",
    "open_dataset",
]

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from lxl.data.readers import (
        TJ4D_CLASSES,
        TJ4D_POINT_FEATURES,
        VOD_CLASSES,
        VOD_POINT_FEATURES,
        TJ4DDataset,
        VoDDataset,
        open_dataset,
    )


def __getattr__(name: str) -> Any:
    try:
        module = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
