"""Shared fixtures: the vendored real samples and small generated synthetic datasets."""

from __future__ import annotations

from pathlib import Path

import pytest

from lxl.data.synthetic import SynthConfig, generate_dataset

TESTS = Path(__file__).resolve().parent
REAL_VOD = TESTS / "data" / "real" / "vod_example" / "view_of_delft_PUBLIC"
REAL_TJ4D = TESTS / "data" / "real" / "tj4d_sample" / "TJ4DRadSet_4DRadar"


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
