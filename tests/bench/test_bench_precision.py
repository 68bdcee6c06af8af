"""``lxl.bench.precision``: the detections' agreement, and the bf16-vs-fp32 AP check of a briefly trained model:
it refuses a set too small to resolve the AP, (slow) passes as it is and fails when the bf16 path is perturbed."""

import math

import numpy as np
import pytest
import torch

from lxl.bench.precision import (
    PRECISION_CHECK_STEPS,
    compare_precisions,
    detection_agreement,
    precision_check_config,
    train_for_precision_check,
)
from lxl.harness.runtime import native_bf16


def _boxes(*xy):
    b = np.zeros((len(xy), 7))
    b[:, :2] = xy
    return b


def test_detection_agreement_matches_nearest_centres_above_the_score():
    a = {"0": (_boxes((0, 0), (10, 0), (20, 0)), np.array([0.9, 0.8, 0.1]))}  # the third is below score_min
    b = {"0": (_boxes((0.1, 0), (13, 0)), np.array([0.85, 0.8])), "1": (_boxes((0, 0)), np.array([0.9]))}
    d = detection_agreement(a, b, score_min=0.3, radius=0.5)
    assert d["count_fp32"] == 2 and d["count_low"] == 2  # frame "1" is not in a: its detection is not counted
    assert d["matched_share"] == 0.5  # (0, 0) matched at 0.1 m; (10, 0) has nothing within 0.5 m
    assert d["mean_abs_score_diff"] == pytest.approx(0.05) and d["mean_centre_shift_m"] == pytest.approx(0.1)
    assert detection_agreement(a, {}, 0.3, 0.5)["matched_share"] == 0.0


def _bev_noise(scale: float, seed: int = 0):
    """Gaussian noise of ``scale`` x the features' std on the BEV map entering the head (the perturbed path)."""
    g = torch.Generator().manual_seed(seed)

    def perturb(x):
        return x + scale * x.detach().float().std() * torch.randn(x.shape, generator=g).to(x.dtype)

    return perturb


def test_precision_check_refuses_a_set_with_too_few_objects(tmp_path, thresholds):
    """What the check used to evaluate (a few frames: < 40 valid GT per class, the official R11 AP capped to a few
    quantised values) cannot pass, whatever the two precisions detect; nor can an untrained model."""
    cfg = precision_check_config(tmp_path, "smoke", frames=8, image_size=None)
    model, evalset, _ = train_for_precision_check(cfg, steps=0)
    res = compare_precisions(model, cfg, evalset, thresholds.precision)
    gt = res["num_valid_gt"]["entire_area"]
    assert max(gt.values()) < 40 and res["compared_regions"] == [] and math.isnan(res["max_ap_diff"])
    checks = {k: c["met"] for k, c in res["checks"].items()}
    assert not checks["min valid GT per class in entire_area"]
    assert not checks["max |AP diff| bf16 vs fp32 (points, no region)"]
    assert res["passed"] is False and res["tolerance"]["min_gt_per_class"] == 200


@pytest.fixture(scope="module")
def trained_for_precision(tmp_path_factory):
    """The ``small`` preset trained ``PRECISION_CHECK_STEPS`` (800) fp32 steps on the precision check's synthetic set
    (450 train frames), on one thread as the check was calibrated (``PRECISION_CHECK_STEPS``): the thread count
    changes the reductions' order, hence the trained weights and which near-threshold car boxes match (at 2 threads
    the same recipe put bf16 4.6 points off on Car 3-D AP alone, with 98.6 % of the detections matched 1.6 mm
    apart)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        cfg = precision_check_config(tmp_path_factory.mktemp("precision"))
        model, evalset, _ = train_for_precision_check(cfg, steps=PRECISION_CHECK_STEPS)
        yield model, cfg, evalset
    finally:
        torch.set_num_threads(threads)


@pytest.mark.slow
@pytest.mark.skipif(not native_bf16(torch.device("cpu")),
                    reason="this CPU has no native bf16 (AVX512-BF16 / AMX): PyTorch's reference bf16 conv kernels run "
                           "~180x slower than fp32 here, so the bf16 inference of 600 frames does not fit the CI; the "
                           "small preset runs fp32 on such a CPU (trainer.precision: auto)")
def test_bf16_check_passes_unperturbed_and_fails_perturbed(trained_for_precision, thresholds):
    """fp32 vs bf16 autocast (``predict_split(autocast_dtype=torch.bfloat16)``) of the same weights on >= 200
    valid GT objects per class: within tolerance as it is; noise injected into the bf16 path fails the check."""
    model, cfg, evalset = trained_for_precision
    tol = thresholds.precision
    res = compare_precisions(model, cfg, evalset, tol)
    gt = res["num_valid_gt"]["entire_area"]
    assert min(gt.values()) >= 200 and "entire_area" in res["compared_regions"], res
    fp32 = res["fp32"]["entire_area"]
    assert fp32["mAP_3d"] > 10, res  # a model that detects, so the comparison is not vacuous
    assert len({round(v, 2) for v in fp32.values()}) >= 5, fp32  # APs resolve: not a few quantised values
    assert res["max_ap_diff"] <= tol.max_ap_diff, res
    assert res["passed"], res["checks"]
    bad = compare_precisions(model, cfg, evalset, tol, perturb_low=_bev_noise(0.05))  # 5% of the features' std
    assert bad["perturbed"] and not bad["passed"], bad["checks"]
    assert bad["max_ap_diff"] > tol.max_ap_diff, bad
    assert bad["fp32"] == res["fp32"]  # only the low-precision pass is perturbed
