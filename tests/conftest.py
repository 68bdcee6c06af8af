"""Shared fixtures: the vendored real samples and small generated synthetic datasets."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from lxl.data.synthetic import SynthConfig, generate_dataset

TESTS = Path(__file__).resolve().parent
REAL_VOD = TESTS / "data" / "real" / "vod_example" / "view_of_delft_PUBLIC"
REAL_TJ4D = TESTS / "data" / "real" / "tj4d_sample" / "TJ4DRadSet_4DRadar"


def pytest_configure(config) -> None:
    """Under pytest-xdist, split the cores between the workers: two workers each running torch's default of one
    OpenMP thread per core oversubscribe the machine, and spinning OpenMP threads then make training tests run
    up to ~10x slower (measured: the overfit test 2 min alone, 20 min beside another training test)."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if os.environ.get("PYTEST_XDIST_WORKER") and workers > 1:
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // workers))


@pytest.fixture(scope="session")
def real_vod() -> Path:
    """Three real View-of-Delft frames (devkit example set; single-scan ``radar`` variant only)."""
    return REAL_VOD


@pytest.fixture(scope="session")
def real_tj4d() -> Path:
    """41 real TJ4DRadSet frames (radar, calib, labels; no images)."""
    return REAL_TJ4D


@pytest.fixture(scope="session")
def synth_vod(tmp_path_factory) -> Path:
    """A small synthetic dataset in the VoD layout (12 frames: 9 train, 3 val)."""
    return generate_dataset(tmp_path_factory.mktemp("synth_vod") / "vod", SynthConfig(frames=12, seed=3),
                            progress=False)


@pytest.fixture(scope="session")
def synth_tj4d(tmp_path_factory) -> Path:
    """A small synthetic dataset in the TJ4DRadSet layout (8 frames)."""
    return generate_dataset(tmp_path_factory.mktemp("synth_tj4d") / "tj4d",
                            SynthConfig(frames=8, seed=5, format="tj4d", image_size=(320, 240)), progress=False)


@pytest.fixture(scope="session")
def lxl_env(tmp_path_factory) -> dict:
    """Environment for subprocess runs: a private feature-statistics cache, quiet MLflow."""
    import os

    env = dict(os.environ)
    env["LXL_CACHE_DIR"] = str(tmp_path_factory.mktemp("lxl_cache"))
    env["PYTHONWARNINGS"] = "ignore"
    env["OMP_NUM_THREADS"] = env.get("OMP_NUM_THREADS", "1")
    return env


@pytest.fixture(scope="session")
def smoke_data(tmp_path_factory, lxl_env) -> Path:
    """``paths.data_dir`` holding the smoke preset's synthetic dataset and its cached statistics."""
    import os

    from lxl.api import compose
    from lxl.data.pipeline import ensure_dataset, feature_stats

    data = tmp_path_factory.mktemp("smoke_data")
    old = os.environ.get("LXL_CACHE_DIR")
    os.environ["LXL_CACHE_DIR"] = lxl_env["LXL_CACHE_DIR"]
    try:
        cfg = compose(["experiment=smoke", f"paths.data_dir={data}"])
        ensure_dataset(cfg, progress=False)
        feature_stats(cfg)
    finally:
        if old is None:
            os.environ.pop("LXL_CACHE_DIR", None)
        else:
            os.environ["LXL_CACHE_DIR"] = old
    return data
