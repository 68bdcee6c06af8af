"""``lxl.testing.compare_devices``, the comparison the GPU checks rest on: a device copy that computes the same
gives zero errors over every loss term and gradient, and a perturbed copy is caught."""

import torch

from lxl.testing import compare_devices


def test_the_same_computation_compares_equal_over_every_term_and_gradient():
    r = compare_devices(["experiment=smoke", "view_transform=sampling"], "cpu")
    assert r["loss"] == r["grad"] == r["grad_total"] == 0.0
    assert r["terms"] == 7 and r["params"] > 100  # the loss, 3 classes x (heatmap, bbox), all trainable weights


def test_a_perturbed_copy_is_caught():
    name = "head.shared_conv.conv.weight"

    def perturb(model):
        p = dict(model.named_parameters())[name]
        with torch.no_grad():
            p.mul_(1.01)

    r = compare_devices(["experiment=smoke", "model=lxl_r"], "cpu", perturb=perturb)
    assert r["loss"] > 1e-4 and r["grad"] > 1e-3
    assert r["grad_total"] > 0 and r["grad_total"] <= r["grad"]
