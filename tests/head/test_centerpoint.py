"""CenterHead structure, initialisation, gradients, loss names and configuration checks."""

import dataclasses
import inspect

import pytest
import torch
from torch import nn

from lxl.api import compose
from lxl.build import head_kwargs
from lxl.head import CenterHead, TaskOutput, loss_key
from lxl.testing import grid_from_yaml, head_from_yaml

CFG = compose(["experiment=lxl_vod"])  # the paper's head (conf/head/centerpoint.yaml)

VOD = grid_from_yaml(pcr=(0.0, -25.6, -3.0, 51.2, 25.6, 2.0))
TJ4D = grid_from_yaml(pcr=(0.0, -39.68, -4.0, 69.12, 39.68, 2.0))
SMALL = grid_from_yaml(pcr=(0.0, -6.4, -3.0, 12.8, 6.4, 2.0))  # 40 x 40 cells of 0.32 m
CLASSES = ("Car", "Pedestrian", "Cyclist")


def small_head(**kw):
    torch.manual_seed(0)
    return head_from_yaml(8, CLASSES, SMALL, CFG, **kw)


def small_gt():
    boxes = [torch.tensor([[4.0, 0.0, -1.0, 3.9, 1.6, 1.5, 0.2], [8.0, 2.0, -1.0, 0.8, 0.6, 1.7, 0.0],
                           [10.0, -3.0, -0.8, 1.9, 0.8, 1.5, 2.0]]), torch.zeros(0, 7)]
    labels = [torch.tensor([0, 1, 2]), torch.zeros(0, dtype=torch.long)]
    return boxes, labels


def test_structure_matches_centerpoint():
    head = head_from_yaml(384, CLASSES, VOD, CFG)
    assert len(head.task_heads) == 3 and head.tasks == (("Car",), ("Pedestrian",), ("Cyclist",))
    sc = head.shared_conv
    assert (sc.conv.in_channels, sc.conv.out_channels, sc.conv.kernel_size, sc.conv.bias) == (384, 64, (3, 3), None)
    assert isinstance(sc.bn, nn.BatchNorm2d) and isinstance(sc.activate, nn.ReLU)
    task = head.task_heads[0]
    for name, width in (("heatmap", 1), ("reg", 2), ("height", 1), ("dim", 3), ("rot", 2)):
        branch = getattr(task, name)
        assert len(branch) == 2  # num_conv 2: one ConvBNReLU + the output conv
        hidden, last = branch
        assert (hidden.conv.in_channels, hidden.conv.out_channels, hidden.conv.bias) == (64, 64, None)
        assert (last.in_channels, last.out_channels, last.kernel_size) == (64, width, (3, 3))
        assert last.bias is not None
        expected_bias = -2.19 if name == "heatmap" else 0.0
        torch.testing.assert_close(last.bias.data, torch.full((width,), expected_bias))
    keys = set(head.state_dict())
    assert {"shared_conv.conv.weight", "shared_conv.bn.running_mean", "task_heads.0.heatmap.0.conv.weight",
            "task_heads.2.rot.1.bias", "task_heads.1.dim.0.bn.weight"} <= keys


def test_kaiming_fan_out_init():
    head = head_from_yaml(384, CLASSES, VOD, CFG)
    w = head.task_heads[0].reg[0].conv.weight  # fan_out = 64 * 3 * 3
    assert w.std().item() == pytest.approx((2.0 / (64 * 9)) ** 0.5, rel=0.05)


def test_common_heads_num_conv_and_channels():
    head = head_from_yaml(8, CLASSES, SMALL, CFG, common_heads={"reg": (2, 3), "height": 1, "dim": [3, 1],
                                                             "rot": (2, 2)}, num_heatmap_convs=1)
    t = head.task_heads[0]
    assert (len(t.reg), len(t.height), len(t.dim), len(t.rot), len(t.heatmap)) == (3, 2, 1, 2, 1)
    with pytest.raises(ValueError, match=r"common_heads\['dim'\]"):
        head_from_yaml(8, CLASSES, SMALL, CFG, common_heads={"reg": 2, "height": 1, "dim": 4, "rot": 2})
    with pytest.raises(ValueError, match="keys"):
        head_from_yaml(8, CLASSES, SMALL, CFG, common_heads={"reg": 2, "height": 1, "dim": 3, "rot": 2, "vel": 2})


def test_forward_shapes_and_frozen_outputs():
    head = small_head()
    outputs = head(torch.randn(2, 8, 40, 40))
    assert len(outputs) == 3
    out = outputs[0]
    assert out.heatmap.shape == (2, 1, 40, 40) and out.reg.shape == (2, 2, 40, 40)
    assert out.height.shape == (2, 1, 40, 40) and out.dim.shape == (2, 3, 40, 40) and out.rot.shape == (2, 2, 40, 40)
    assert out.regression().shape == (2, 8, 40, 40)
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.heatmap = out.reg
    with pytest.raises(ValueError, match=r"expected \(B, C, 40, 40\)"):
        head(torch.randn(2, 8, 40, 41))


def test_loss_keys_and_every_parameter_gets_a_gradient():
    head = small_head()
    boxes, labels = small_gt()
    outputs = head(torch.randn(2, 8, 40, 40))
    losses = head.loss(outputs, boxes, labels)
    assert list(losses) == [loss_key(c, k) for c in CLASSES for k in ("heatmap", "bbox")]
    assert list(losses)[:2] == ["head/Car.heatmap", "head/Car.bbox"]
    assert all(v.ndim == 0 and torch.isfinite(v) and v > 0 for v in losses.values())
    sum(losses.values()).backward()
    missing = [n for n, p in head.named_parameters() if p.grad is None or not torch.any(p.grad != 0)]
    assert missing == []


def test_batch_without_any_gt():
    head = small_head()
    outputs = head(torch.randn(2, 8, 40, 40))
    losses = head.loss(outputs, [torch.zeros(0, 7)] * 2, [torch.zeros(0, dtype=torch.long)] * 2)
    assert all(losses[loss_key(c, "bbox")].item() == 0.0 for c in CLASSES)
    assert all(torch.isfinite(losses[loss_key(c, "heatmap")]) for c in CLASSES)
    sum(losses.values()).backward()
    dets = head.predict(outputs)
    assert len(dets) == 2 and all(d.boxes.shape[1] == 7 for d in dets)


def test_predict_is_gradient_free_and_respects_post_max_size():
    head = small_head(post_max_size=5, score_threshold=0.0)
    outputs = head(torch.randn(1, 8, 40, 40))
    (d,) = head.predict(outputs)
    assert not d.boxes.requires_grad
    assert len(d) <= 5 * 3
    for c in range(3):
        assert int((d.labels == c).sum()) <= 5


def test_lxl_values_from_the_config():
    head = head_from_yaml(384, CLASSES, VOD, CFG)
    assert head.post_center_range == pytest.approx((-5.0, -30.6, -6.0, 56.2, 30.6, 5.0))
    assert head.nms_sq_dist_thresholds == (4.0, 0.3, 0.85)
    assert (head.max_num, head.pre_max_size, head.post_max_size, head.score_threshold) == (350, 1000, 83, 0.1)
    assert (head.min_radius, head.gaussian_overlap, head.max_objs) == (2, 0.1, 500)
    assert head.code_weights == (1.0,) * 8 and head.loss_bbox_weight == 0.25
    tj4d = head_from_yaml(8, ("Car", "Pedestrian", "Cyclist", "Truck"), TJ4D, CFG)
    assert tj4d.nms_sq_dist_thresholds == (4.0, 0.3, 0.85, 12.0)
    assert (TJ4D.ny, TJ4D.nx) == (248, 216)
    assert CFG.head.nms_sq_dist_thresholds["Truck"] == 12.0


def test_configuration_errors_are_specific():
    with pytest.raises(ValueError, match="partition"):
        head_from_yaml(8, CLASSES, SMALL, CFG, tasks=(("Car",), ("Pedestrian",)))
    with pytest.raises(ValueError, match="partition"):
        head_from_yaml(8, CLASSES, SMALL, CFG, tasks=(("Car", "Pedestrian"), ("Pedestrian", "Cyclist")))
    with pytest.raises(ValueError, match="code_weights"):
        head_from_yaml(8, CLASSES, SMALL, CFG, code_weights=(1.0,) * 10)
    with pytest.raises(ValueError, match=r"no threshold for \['Van'\]"):
        CenterHead(8, ("Car", "Van"), SMALL, **head_kwargs(CFG, SMALL, CLASSES))  # thresholds of the paper's classes
    with pytest.raises(ValueError, match="mixes thresholds"):
        head_from_yaml(8, CLASSES, SMALL, CFG, tasks=(("Car", "Cyclist"), ("Pedestrian",)))
    with pytest.raises(ValueError, match="one value per task"):
        head_from_yaml(8, CLASSES, SMALL, CFG, nms_sq_dist_thresholds=(4.0, 0.3))
    with pytest.raises(ValueError, match="post_center_range"):
        head_from_yaml(8, CLASSES, SMALL, CFG, post_center_range=(0.0, 1.0))
    with pytest.raises(ValueError, match="post_center_range: None"):
        head_from_yaml(8, CLASSES, SMALL, CFG, post_center_range=None)
    with pytest.raises(ValueError, match="nms_sq_dist_thresholds: None"):
        head_from_yaml(8, CLASSES, SMALL, CFG, nms_sq_dist_thresholds=None)


def test_the_config_values_have_no_code_defaults():
    params = inspect.signature(CenterHead).parameters
    keys = head_kwargs(CFG, SMALL, CLASSES)
    assert {"post_center_range", "nms_sq_dist_thresholds", "max_num", "pre_max_size"} <= set(keys)
    assert [k for k in keys if params[k].default is not inspect.Parameter.empty] == []


def test_task_output_is_a_plain_dataclass():
    fields = [f.name for f in dataclasses.fields(TaskOutput)]
    assert fields == ["heatmap", "reg", "height", "dim", "rot"]
