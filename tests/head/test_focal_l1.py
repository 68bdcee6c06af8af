"""Gaussian focal loss and L1 box loss against hand-computed examples."""

import math

import pytest
import torch

from lxl.api import compose
from lxl.head import bbox_l1_loss, clip_sigmoid, gaussian_focal_loss, heatmap_loss
from lxl.testing import grid_from_yaml, head_from_yaml

CFG = compose(["experiment=lxl_vod"])  # the paper's head (conf/head/centerpoint.yaml)

SMALL = grid_from_yaml(pcr=(0.0, -6.4, -3.0, 12.8, 6.4, 2.0))  # 40 x 40 cells of 0.32 m


def logit(p: float) -> float:
    return math.log(p / (1 - p))


def test_focal_loss_by_hand():
    # one positive (gt 1, p 0.8), a Gaussian shoulder (gt 0.5, p 0.3) and a background cell (gt 0, p 0.1)
    logits = torch.tensor([logit(0.8), logit(0.3), logit(0.1)]).reshape(1, 1, 1, 3)  # (3,) -> (B, C, Y, X)
    target = torch.tensor([1.0, 0.5, 0.0]).reshape(1, 1, 1, 3)  # (3,) -> (B, C, Y, X)
    pos = -math.log(0.8) * 0.2**2
    shoulder = -math.log(1 - 0.3) * 0.3**2 * (1 - 0.5) ** 4
    background = -math.log(1 - 0.1) * 0.1**2 * 1.0
    assert heatmap_loss(logits, target).item() == pytest.approx(pos + shoulder + background, rel=1e-5)
    elementwise = gaussian_focal_loss(clip_sigmoid(logits), target).flatten().tolist()  # (1, 1, 1, 3) -> (3,)
    assert elementwise == pytest.approx([pos, shoulder, background], rel=1e-5)


def test_focal_loss_divides_by_positives_over_the_batch():
    target = torch.zeros(2, 1, 4, 4)
    target[0, 0, 1, 1] = 1.0
    target[1, 0, 2, 3] = 1.0
    logits = torch.zeros(2, 1, 4, 4)
    total = gaussian_focal_loss(clip_sigmoid(logits), target).sum()
    assert heatmap_loss(logits, target).item() == pytest.approx(total.item() / 2, rel=1e-6)
    empty = torch.zeros(2, 1, 4, 4)  # no positives: avg_factor max(0, 1) = 1
    assert heatmap_loss(logits, empty).item() == pytest.approx(
        gaussian_focal_loss(clip_sigmoid(logits), empty).sum().item(), rel=1e-6)


def test_clip_sigmoid_bounds():
    p = clip_sigmoid(torch.tensor([-100.0, 0.0, 100.0]))
    assert p.tolist() == pytest.approx([1e-4, 0.5, 1 - 1e-4])
    logits = torch.tensor([100.0, -100.0]).reshape(1, 1, 1, 2)  # (2,) -> (B, C, Y, X)
    loss = heatmap_loss(logits, torch.tensor([0.0, 1.0]).reshape(1, 1, 1, 2))  # same layout
    assert torch.isfinite(loss)


def test_l1_normalised_by_number_of_objects():
    regression = torch.zeros(2, 8, 3, 3)
    regression[0, :, 1, 2] = 0.5  # cell 1 * 3 + 2 = 5 of frame 0
    anno = torch.zeros(2, 4, 8)
    anno[0, 0] = 1.0
    anno[1, 1] = -2.0
    anno[1, 2] = 100.0  # an unused slot: masked out
    ind = torch.tensor([[5, 0, 0, 0], [0, 8, 4, 0]])
    mask = torch.tensor([[True, False, False, False], [False, True, False, False]])
    cw = (1.0, 1.0, 2.0, 1.0, 1.0, 1.0, 0.5, 0.5)
    # frame 0 slot 0: |0.5 - 1| per channel; frame 1 slot 1: |0 - (-2)| per channel; weighted by cw
    expected = 0.25 * (0.5 * sum(cw) + 2.0 * sum(cw)) / (2 + 1e-4)
    assert bbox_l1_loss(regression, anno, ind, mask, cw, 0.25).item() == pytest.approx(expected, rel=1e-6)


def test_l1_without_objects_is_zero_and_ignores_nan_targets():
    regression = torch.randn(1, 8, 3, 3, requires_grad=True)
    anno = torch.full((1, 2, 8), float("nan"))
    loss = bbox_l1_loss(regression, anno, torch.zeros(1, 2, dtype=torch.long), torch.tensor([[True, False]]),
                        (1.0,) * 8)
    assert loss.item() == 0.0
    loss.backward()
    assert torch.isfinite(regression.grad).all()
    none = bbox_l1_loss(regression, torch.zeros(1, 2, 8), torch.zeros(1, 2, dtype=torch.long),
                        torch.zeros(1, 2, dtype=torch.bool), (1.0,) * 8)
    assert none.item() == 0.0


def test_losses_stay_fp32_under_autocast():
    torch.manual_seed(0)
    head = head_from_yaml(8, ("Car", "Pedestrian"), SMALL, CFG)
    gt = [torch.tensor([[4.0, 0.0, -1.0, 3.9, 1.6, 1.5, 0.2], [8.0, 2.0, -1.0, 0.8, 0.6, 1.7, 0.0]])]
    labels = [torch.tensor([0, 1])]
    with torch.autocast("cpu", dtype=torch.bfloat16):
        outputs = head(torch.randn(1, 8, 40, 40))
        assert outputs[0].heatmap.dtype == torch.bfloat16
        losses = head.loss(outputs, gt, labels)
    assert all(v.dtype == torch.float32 and torch.isfinite(v) for v in losses.values())
