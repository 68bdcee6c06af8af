"""bf16 and fp16 autocast on CUDA keep the AP: ``lxl-bench``'s precision check (the same trained weights evaluated
in fp32 and under autocast with the official AP, judged against ``conf/bench.yaml``'s tolerance), on the GPU."""

import pytest
import torch

from lxl.bench.precision import (
    PRECISION_CHECK_STEPS,
    compare_precisions,
    precision_check_config,
    train_for_precision_check,
)
from lxl.bench.targets import default_thresholds_path, load_thresholds

pytestmark = pytest.mark.gpu


@pytest.fixture(scope="module")
def trained(tmp_path_factory, device):
    """The check's model: PRECISION_CHECK_STEPS fp32 steps on its synthetic set, on the device (trained once)."""
    cfg = precision_check_config(tmp_path_factory.mktemp("precision_check"))
    model, evalset, _ = train_for_precision_check(cfg, PRECISION_CHECK_STEPS, device=device)
    return model, cfg, evalset


@pytest.mark.xdist_group("precision_check")  # both on one worker (gpu_check: --dist loadgroup): trained once
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16], ids=["bf16", "fp16"])
def test_autocast_keeps_the_ap_within_the_bench_tolerance(trained, dtype, device):
    if device == "cpu" and dtype == torch.float16:
        pytest.skip("fp16 autocast is a CUDA precision")
    model, cfg, evalset = trained
    tolerance = load_thresholds(default_thresholds_path()).precision
    out = compare_precisions(model, cfg, evalset, tolerance, dtype, device)
    failed = {k: c for k, c in out["checks"].items() if not c["met"]}
    # a failure names the checks; read the per-class APs and the detection agreement before concluding that the
    # precision costs AP (lxl.bench.precision: a weak model's boxes sit at the IoU threshold, where rounding flips
    # matches)
    assert out["passed"], f"{out['compared']} vs fp32 on {device}: {failed}"
