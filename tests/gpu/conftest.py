"""The GPU checks (``make gpu-check``): every test here is marked ``gpu`` (``pytestmark`` in each file) and skipped,
with that reason, where torch sees no CUDA device. Matmuls and convolutions run without TF32 (which keeps 10
mantissa bits), so that CPU-vs-CUDA comparisons hold to fp32 rounding.

``LXL_GPU_TEST_DEVICE=cpu`` runs the same tests with the CPU in the GPU's place: a dry run of their code paths on a
machine without a GPU (every comparison then holds trivially, so it checks the plumbing, not the GPU)."""

from __future__ import annotations

import os

import pytest
import torch

DEVICE = os.environ.get("LXL_GPU_TEST_DEVICE", "cuda")


@pytest.fixture(scope="session", autouse=True)
def _cuda_or_skip():
    if DEVICE == "cuda" and not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    old = torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = False
    yield
    torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = old


@pytest.fixture(scope="session")
def device() -> str:
    """The device the GPU checks run on: ``cuda`` (or ``LXL_GPU_TEST_DEVICE``)."""
    return DEVICE
