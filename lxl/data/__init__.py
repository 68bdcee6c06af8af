"""Data layer: readers for the real VoD / TJ4DRadSet layouts, the synthetic generator, transforms, loading."""

from lxl.data.readers import (
    TJ4D_CLASSES,
    TJ4D_POINT_FEATURES,
    VOD_CLASSES,
    VOD_POINT_FEATURES,
    TJ4DDataset,
    VoDDataset,
    open_dataset,
)

__all__ = [
    "TJ4D_CLASSES",
    "TJ4D_POINT_FEATURES",
    "VOD_CLASSES",
    "VOD_POINT_FEATURES",
    "TJ4DDataset",
    "VoDDataset",
    "open_dataset",
]
