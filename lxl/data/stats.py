"""Train-split mean/std of the radar point features, cached outside the (possibly read-only) dataset folder.

The cache key hashes the dataset's real path, the dataset kind, the radar variant, the split's frame ids and
the size and modification time of every point file, so a changed dataset is recomputed, never misread.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lxl.data.readers import KittiLayoutDataset, read_points
from lxl.io import write_json_atomic

NEVER_NORMALISED = ("x", "y", "z", "time")


def default_cache_dir() -> Path:
    """``$LXL_CACHE_DIR`` or ``~/.cache/lxl``."""
    env = os.environ.get("LXL_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "lxl"


def _cache_key(ds: KittiLayoutDataset) -> str:
    h = hashlib.sha1()
    h.update(f"{ds.spec.name}|{ds.root.resolve()}|{ds.radar}|{ds.split}".encode())
    for fid in ds.frame_ids:
        p = ds.points_path(fid)
        st = p.stat() if p.exists() else None
        h.update(f"{fid}:{st.st_size if st else -1}:{st.st_mtime_ns if st else -1};".encode())
    return h.hexdigest()[:20]


def compute_feature_stats(ds: KittiLayoutDataset, progress: bool = True) -> dict:
    """Mean and std (population) of every point feature over all points of ``ds`` (float64 accumulation).

    Returns:
        ``{"mean": {name: float}, "std": {name: float}, "points": int, "frames": int, ...}``; the features in
        ``NEVER_NORMALISED`` get mean 0 and std 1 so that applying the stats leaves them unchanged.
    """
    nf = len(ds.spec.point_features)
    s1, s2, n = np.zeros(nf), np.zeros(nf), 0
    for fid in tqdm(ds.frame_ids, desc=f"stats {ds.spec.name}/{ds.split}", disable=not progress, unit="frame"):
        pts = read_points(ds.points_path(fid), ds.spec).astype(np.float64)
        s1 += pts.sum(0)
        s2 += (pts * pts).sum(0)
        n += len(pts)
    mean = s1 / max(n, 1)
    std = np.sqrt(np.maximum(s2 / max(n, 1) - mean * mean, 0.0))
    out_mean, out_std = {}, {}
    for i, name in enumerate(ds.spec.point_features):
        if name in NEVER_NORMALISED:
            out_mean[name], out_std[name] = 0.0, 1.0
        else:
            out_mean[name] = float(mean[i])
            out_std[name] = float(std[i]) if std[i] > 1e-6 else 1.0
    return {
        "dataset": ds.spec.name, "root": str(ds.root.resolve()), "radar": ds.radar, "split": ds.split,
        "frames": len(ds.frame_ids), "points": int(n), "mean": out_mean, "std": out_std,
    }


def load_or_compute_stats(
    ds: KittiLayoutDataset, cache_dir: str | Path | None = None, recompute: bool = False, progress: bool = True
) -> tuple[dict, Path]:
    """Stats of ``ds`` from the cache, computing and caching them (atomically) when absent or stale."""
    cache_dir = Path(cache_dir) if cache_dir else default_cache_dir()
    path = cache_dir / "stats" / f"{ds.spec.name}-{ds.split}-{_cache_key(ds)}.json"
    if path.is_file() and not recompute:
        try:
            cached = json.loads(path.read_text())
        except (OSError, ValueError):  # an unreadable cache entry is recomputed (and replaced)
            cached = None
        if isinstance(cached, dict) and {"mean", "std"} <= set(cached):
            return cached, path
    stats = compute_feature_stats(ds, progress=progress)
    write_json_atomic(path, stats)
    return stats, path
