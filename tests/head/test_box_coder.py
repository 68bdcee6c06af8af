"""Encode -> decode round trips and the inference filters (top-K, score threshold, range, NMS, labels)."""

import math

import pytest
import torch

from lxl.api import compose
from lxl.head import TaskOutput, decode
from lxl.head.coder import cells_to_metres, metres_to_cells
from lxl.testing import grid_from_yaml, head_from_yaml

CFG = compose(["experiment=lxl_vod"])  # the paper's head (conf/head/centerpoint.yaml)

VOD = grid_from_yaml(pcr=(0.0, -25.6, -3.0, 51.2, 25.6, 2.0))
CLASSES = ("Car", "Pedestrian", "Cyclist")
BIG = 30.0  # a logit whose sigmoid is 1 in fp32


def perfect_outputs(head, gt_boxes, gt_labels):
    """Head outputs that encode the GT exactly: +BIG at the object cells, the exact code there."""
    outputs = []
    for tgt in head.get_targets(gt_boxes, gt_labels):
        b, _, h, w = tgt.heatmap.shape
        heat = torch.where(tgt.heatmap == 1, BIG, -BIG)
        code = torch.zeros(b, 8, h * w)  # (B, 8, Y*X), flat cell y * X + x
        for i in range(b):
            slots = tgt.mask[i].nonzero().flatten()  # (S, 1) -> (S,) used slots
            code[i][:, tgt.ind[i, slots]] = tgt.anno_box[i, slots].T  # (S, 8) -> (8, S) into the (8, Y*X) map
        code = code.reshape(b, 8, h, w)  # (B, 8, Y*X) -> (B, 8, Y, X)
        outputs.append(TaskOutput(heat, code[:, 0:2], code[:, 2:3], code[:, 3:6], code[:, 6:8]))
    return outputs


def sort_rows(boxes, labels):
    key = labels.double() * 1e4 + boxes[:, 0].double()
    order = torch.argsort(key)
    return boxes[order], labels[order]


def test_cells_metres_round_trip_and_axes():
    xy = torch.tensor([[0.0, -25.6], [10.0, 1.0], [51.1, 25.5]], dtype=torch.float64)
    uv = metres_to_cells(xy, VOD)
    torch.testing.assert_close(uv[1], torch.tensor([31.25, 83.125], dtype=torch.float64))
    torch.testing.assert_close(cells_to_metres(uv, VOD), xy)
    assert uv[2, 0] > uv[1, 0] > uv[0, 0]  # +x is a larger X (column) index


def test_encode_decode_round_trip():
    head = head_from_yaml(8, CLASSES, VOD, CFG)
    frame0 = torch.tensor([
        [10.03, 1.17, -0.71, 3.9, 1.6, 1.5, 0.3],  # Car
        [30.55, -12.3, -1.2, 4.4, 1.8, 1.6, -2.9],  # Car
        [20.11, 5.21, -0.9, 0.8, 0.6, 1.7, 1.4],  # Pedestrian
        [21.45, 5.22, -0.9, 0.6, 0.5, 1.6, -0.7],  # Pedestrian 1.34 m away (NMS radius 0.55 m)
        [45.0, 20.0, 0.4, 1.9, 0.8, 1.4, 3.1],  # Cyclist
        [-0.1, -20.0, -1.0, 4.0, 1.7, 1.5, 0.0],  # Car just behind x_min (kept by int() truncation)
    ])
    labels0 = torch.tensor([0, 0, 1, 1, 2, 0])
    frame1 = torch.tensor([[5.5, -3.3, -1.5, 1.8, 0.7, 1.2, -1.0]])
    labels1 = torch.tensor([2])
    gt_boxes, gt_labels = [frame0, torch.zeros(0, 7), frame1], [labels0, torch.zeros(0, dtype=torch.long), labels1]
    dets = head.predict(perfect_outputs(head, gt_boxes, gt_labels))
    assert [len(d) for d in dets] == [6, 0, 1]
    for d, boxes, labels in zip(dets, gt_boxes, gt_labels):
        assert d.boxes.dtype == torch.float32 and d.labels.dtype == torch.long and d.class_names == CLASSES
        got_boxes, got_labels = sort_rows(d.boxes, d.labels)
        exp_boxes, exp_labels = sort_rows(boxes, labels)
        assert got_labels.tolist() == exp_labels.tolist()
        torch.testing.assert_close(got_boxes, exp_boxes, atol=1e-5, rtol=1e-5)
        assert torch.all(d.scores > 0.99)
    assert dets[2].names == ("Cyclist",)


def test_round_trip_with_multi_class_tasks():
    head = head_from_yaml(8, CLASSES, VOD, CFG, tasks=(("Cyclist", "Car"), ("Pedestrian",)),
                          nms_sq_dist_thresholds=(4.0, 0.3))
    boxes = torch.tensor([[10.0, 1.0, -1.0, 3.9, 1.6, 1.5, 0.0], [20.0, 1.0, -1.0, 1.9, 0.8, 1.5, 0.0],
                          [30.0, 1.0, -1.0, 0.8, 0.6, 1.7, 0.0]])
    labels = torch.tensor([0, 2, 1])
    (d,) = head.predict(perfect_outputs(head, [boxes], [labels]))
    got_boxes, got_labels = sort_rows(d.boxes, d.labels)
    exp_boxes, exp_labels = sort_rows(boxes, labels)
    assert got_labels.tolist() == exp_labels.tolist()
    torch.testing.assert_close(got_boxes, exp_boxes, atol=1e-5, rtol=1e-5)


def single_peak_outputs(n_cells=((80, 31),), logits=(BIG,), height=0.0, du=0.0, grid=VOD):
    """One-class outputs with given peak cells (row, column) and logits; zero code elsewhere."""
    heat = torch.full((1, 1, grid.ny, grid.nx), -BIG)
    code = torch.zeros(1, 8, grid.ny, grid.nx)
    code[:, 7] = 1.0  # cos yaw = 1
    code[:, 2] = height
    code[:, 0] = du
    for (r, c), v in zip(n_cells, logits):
        heat[0, 0, r, c] = v
    return heat, code


def test_decode_score_threshold_is_strict():
    cells = ((10, 10), (10, 40), (10, 70))
    heat, code = single_peak_outputs(cells, (logit(0.09), logit(0.11), logit(0.5)))
    (dec,) = decode(heat, code, grid=VOD, max_num=350, score_threshold=0.1)
    assert dec.scores.tolist() == pytest.approx([0.5, 0.11], rel=1e-5)  # best first, 0.09 dropped
    torch.testing.assert_close(dec.boxes[:, 0], torch.tensor([70 * 0.32, 40 * 0.32]))


def test_decode_post_center_range():
    heat, code = single_peak_outputs(((10, 10), (10, 40)), (BIG, BIG))
    code[0, 2, 10, 40] = 6.0  # z = 6 m > z_max 5 -> dropped
    code[0, 0, 10, 10] = -20.0  # x = (10 - 20) * 0.32 = -3.2 m: still inside x_min -5
    pcr = (-5.0, -30.6, -6.0, 56.2, 30.6, 5.0)
    (dec,) = decode(heat, code, grid=VOD, post_center_range=pcr)
    assert dec.boxes[:, 0].tolist() == pytest.approx([-3.2])
    code[0, 0, 10, 10] = -30.0  # x = -6.4 m < -5 -> dropped
    (dec,) = decode(heat, code, grid=VOD, post_center_range=pcr)
    assert len(dec.scores) == 0
    (dec,) = decode(heat, code, grid=VOD, post_center_range=None)
    assert len(dec.scores) == 2


def test_decode_top_k_over_classes_and_cells():
    heat = torch.full((1, 2, 8, 8), -BIG)
    heat[0, 0, 1, 1], heat[0, 1, 2, 2], heat[0, 1, 3, 3] = 3.0, 2.0, 1.0
    code = torch.zeros(1, 8, 8, 8)
    grid = grid_from_yaml(pcr=(0.0, 0.0, -3.0, 2.56, 2.56, 2.0))  # 8 x 8 cells
    (dec,) = decode(heat, code, grid=grid, max_num=2, score_threshold=0.0)
    assert dec.classes.tolist() == [0, 1]
    torch.testing.assert_close(dec.boxes[:, :2], torch.tensor([[0.32, 0.32], [0.64, 0.64]]))
    torch.testing.assert_close(dec.boxes[:, 3:6], torch.ones(2, 3))  # exp(log dims = 0)


def test_predict_applies_per_task_nms_and_thresholds():
    head = head_from_yaml(8, ("Car", "Pedestrian"), VOD, CFG)
    # two peaks 3 cells = 0.96 m apart in each task: cars merge (0.92 <= 4), pedestrians stay (0.92 > 0.3)
    car = single_peak_outputs(((80, 30), (80, 33)), (2.0, 1.0))
    ped = single_peak_outputs(((80, 30), (80, 33)), (2.0, 1.0))
    outputs = [TaskOutput(h, c[:, 0:2], c[:, 2:3], c[:, 3:6], c[:, 6:8]) for h, c in (car, ped)]
    (d,) = head.predict(outputs)
    assert d.labels.tolist() == [0, 1, 1]
    assert d.scores.tolist() == pytest.approx([torch.sigmoid(torch.tensor(2.0)).item()] * 2
                                              + [torch.sigmoid(torch.tensor(1.0)).item()])


def test_predict_post_max_size_and_score_threshold():
    head = head_from_yaml(8, ("Car",), VOD, CFG, post_max_size=3, score_threshold=0.5)
    cells = tuple((10 + 20 * i, 10) for i in range(6))
    heat, code = single_peak_outputs(cells, (5.0, 4.0, 3.0, 2.0, 1.0, -1.0))
    (d,) = head.predict([TaskOutput(heat, code[:, 0:2], code[:, 2:3], code[:, 3:6], code[:, 6:8])])
    assert len(d) == 3 and torch.all(d.scores[:-1] >= d.scores[1:])


def logit(p: float) -> float:
    return math.log(p / (1 - p))
