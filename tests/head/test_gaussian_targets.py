"""Gaussian radius, heatmap splatting and target assignment against hand-computed values."""

import math

import pytest
import torch

from lxl.api import compose
from lxl.head import build_targets, draw_heatmap_gaussian, gaussian_radius
from lxl.head.coder import CODE_FIELDS
from lxl.testing import grid_from_yaml, head_from_yaml

CFG = compose(["experiment=lxl_vod"])  # the paper's head (conf/head/centerpoint.yaml)

VOD = grid_from_yaml(pcr=(0.0, -25.6, -3.0, 51.2, 25.6, 2.0))
CLASSES = ("Car", "Pedestrian", "Cyclist")


def box(x, y, z=-1.0, l=3.9, w=1.6, h=1.5, yaw=0.0):
    return [x, y, z, l, w, h, yaw]


def targets(boxes, labels, grid=VOD, tasks=((0,), (1,), (2,)), **kw):
    return build_targets([torch.tensor(boxes, dtype=torch.float32).reshape(-1, 7)],  # list -> (K, 7), K may be 0
                         [torch.tensor(labels, dtype=torch.long)], task_labels=tasks, grid=grid, **kw)


# --- gaussian_radius ----------------------------------------------------------------------------------------
def test_radius_unit_square_half_overlap():
    # o = 0.5, h = w = 1:
    #   r1 = (2 + sqrt(4 - 4/3)) / 2 = 1.8165, r2 = (4 + sqrt(16 - 8)) / 2 = 3.4142,
    #   r3 = (-2 + sqrt(4 + 4)) / 2 = sqrt(2) - 1 = 0.41421 (the smallest)
    assert gaussian_radius((1.0, 1.0), 0.5) == pytest.approx(math.sqrt(2) - 1, abs=1e-12)


def test_radius_ten_cells_lxl_overlap():
    # o = 0.1, h = w = 10: r3 = (-4 + sqrt(16 + 144)) / 2 = 2 sqrt(10) - 2 = 4.3246 < r1 = 14.26 < r2 = 26.32
    assert gaussian_radius((10.0, 10.0), 0.1) == pytest.approx(2 * math.sqrt(10) - 2, abs=1e-12)


def test_radius_vod_car_is_three():
    # 3.9 x 1.6 m at 0.32 m cells: w = 12.1875, l = 5 cells.
    # r3: a = 0.4, b = -3.4375, c = -54.84375 -> (-3.4375 + sqrt(11.8164 + 87.75)) / 2 = 3.2704
    r = gaussian_radius((1.6 / 0.32, 3.9 / 0.32), 0.1)
    assert r == pytest.approx(3.2704, abs=1e-4)
    assert gaussian_radius((3.9 / 0.32, 1.6 / 0.32), 0.1) == pytest.approx(r)  # symmetric
    assert max(2, int(r)) == 3


@pytest.mark.parametrize("l_w", [(0.8, 0.6), (1.9, 0.8)])  # VoD-sized pedestrian and cyclist
def test_radius_small_objects_fall_back_to_min_radius(l_w):
    l, w = l_w
    r = gaussian_radius((w / 0.32, l / 0.32), 0.1)
    assert r < 2  # pedestrian 0.93, cyclist 1.62
    assert max(2, int(r)) == 2


def test_radius_accepts_tensors_elementwise():
    h = torch.tensor([1.0, 10.0, 5.0], dtype=torch.float64)
    w = torch.tensor([1.0, 10.0, 12.1875], dtype=torch.float64)
    r = gaussian_radius((h, w), 0.1)
    expected = [gaussian_radius((float(a), float(b)), 0.1) for a, b in zip(h, w)]
    torch.testing.assert_close(r, torch.tensor(expected, dtype=torch.float64))


# --- draw_heatmap_gaussian ----------------------------------------------------------------------------------
def closed_form(dx, dy, radius):
    sigma = (2 * radius + 1) / 6
    return math.exp(-(dx * dx + dy * dy) / (2 * sigma * sigma))


def test_heatmap_peak_and_closed_form():
    hm = torch.zeros(30, 40)
    draw_heatmap_gaussian(hm, (10, 12), 3)
    assert hm[12, 10] == 1.0 and hm.max() == 1.0
    for dy in range(-3, 4):
        for dx in range(-3, 4):
            assert hm[12 + dy, 10 + dx].item() == pytest.approx(closed_form(dx, dy, 3), rel=1e-6)
    assert (hm != 0).sum() == 49  # exactly the (2r+1)^2 window
    assert hm[12, 14] == 0 and hm[16, 10] == 0


def test_heatmap_clipped_at_borders():
    hm = torch.zeros(20, 20)
    draw_heatmap_gaussian(hm, (0, 19), 2)  # bottom-left corner
    assert hm[19, 0] == 1.0
    assert (hm != 0).sum() == 9  # 3 x 3 quarter of the 5 x 5 window
    assert hm[17, 2].item() == pytest.approx(closed_form(2, 2, 2), rel=1e-6)
    assert hm[0].abs().sum() == 0 and hm[:, -1].abs().sum() == 0  # nothing wrapped around


def test_heatmap_elementwise_max():
    hm = torch.zeros(20, 20)
    hm[5, 7] = 0.99  # a larger existing value survives
    draw_heatmap_gaussian(hm, (5, 5), 2)
    draw_heatmap_gaussian(hm, (7, 5), 2)
    assert hm[5, 5] == 1.0 and hm[5, 7] == 1.0
    assert hm[5, 6].item() == pytest.approx(closed_form(1, 0, 2), rel=1e-6)  # max, not sum
    hm2 = torch.zeros(20, 20)
    hm2[6, 6] = 0.99
    draw_heatmap_gaussian(hm2, (5, 5), 2)
    assert hm2[6, 6].item() == pytest.approx(0.99)


def test_heatmap_centre_outside_is_an_error():
    with pytest.raises(ValueError, match="outside"):
        draw_heatmap_gaussian(torch.zeros(5, 5), (5, 0), 2)


# --- build_targets ------------------------------------------------------------------------------------------
def test_targets_of_one_car_by_hand():
    # x = 10 -> u = 10 / 0.32 = 31.25; y = 1 -> v = 26.6 / 0.32 = 83.125
    (t_car, t_ped, _) = targets([box(10.0, 1.0, z=-0.7, l=3.9, w=1.6, h=1.5, yaw=0.3)], [0])
    assert t_car.heatmap.shape == (1, 1, 160, 160) and t_car.anno_box.shape == (1, 500, len(CODE_FIELDS))
    assert t_car.heatmap[0, 0, 83, 31] == 1.0 and int(t_car.heatmap.eq(1).sum()) == 1
    assert int((t_car.heatmap[0, 0] > 0).sum()) == 49  # car radius 3
    assert t_car.mask[0].tolist()[:2] == [True, False] and int(t_car.mask.sum()) == 1
    assert int(t_car.ind[0, 0]) == 83 * 160 + 31
    expected = [0.25, 0.125, -0.7, math.log(3.9), math.log(1.6), math.log(1.5), math.sin(0.3), math.cos(0.3)]
    torch.testing.assert_close(t_car.anno_box[0, 0], torch.tensor(expected), atol=1e-5, rtol=1e-5)
    assert t_ped.heatmap.abs().sum() == 0 and not t_ped.mask.any()


def test_targets_small_objects_use_min_radius():
    _, t_ped, t_cyc = targets([box(20.0, 0.0, l=0.8, w=0.6, h=1.7), box(30.0, 5.0, l=1.9, w=0.8)], [1, 2])
    for t in (t_ped, t_cyc):
        assert int((t.heatmap[0, 0] > 0).sum()) == 25  # radius 2 -> 5 x 5


def test_targets_outside_map_are_skipped():
    boxes = [box(60.0, 0.0), box(10.0, 30.0), box(-0.5, 0.0), box(10.0, 0.0, l=0.0)]
    (t_car, *_) = targets(boxes, [0, 0, 0, 0])
    assert not t_car.mask.any() and t_car.heatmap.abs().sum() == 0


def test_targets_truncate_toward_zero_like_mmdet3d():
    # x = -0.1 m -> u = -0.3125 -> int() = 0: kept at column 0 with a negative offset (decodes back to -0.1 m)
    (t_car, *_) = targets([box(-0.1, 0.0)], [0])
    assert bool(t_car.mask[0, 0]) and int(t_car.ind[0, 0]) == 80 * 160 + 0
    assert t_car.anno_box[0, 0, 0].item() == pytest.approx(-0.3125, abs=1e-6)


def test_targets_regroup_per_task_and_ignore_unknown_labels():
    boxes = [box(5.0, 0.0), box(10.0, 0.0, l=0.8, w=0.6), box(15.0, 0.0), box(20.0, 0.0), box(25.0, 0.0)]
    labels = [0, 1, 2, 0, -1]
    (t_two, t_one) = targets(boxes, labels, tasks=((2, 0), (1,)))
    # task (Cyclist, Car): slots are class-major in task order: the cyclist first, then the two cars
    assert t_two.heatmap.shape[1] == 2 and int(t_two.mask.sum()) == 3
    us = (t_two.ind[0, :3] % 160).tolist()
    assert us == [int(15 / 0.32), int(5 / 0.32), int(20 / 0.32)]
    assert t_two.heatmap[0, 0].eq(1).sum() == 1 and t_two.heatmap[0, 1].eq(1).sum() == 2
    assert int(t_one.mask.sum()) == 1


def test_targets_max_objs_truncates():
    boxes = [box(5.0 + 4 * i, 0.0) for i in range(5)]
    (t_car, *_) = targets(boxes, [0] * 5, max_objs=3)
    assert t_car.mask.shape == (1, 3) and bool(t_car.mask.all())
    assert int(t_car.heatmap.eq(1).sum()) == 3


def test_targets_batch_with_an_empty_frame():
    head = head_from_yaml(8, CLASSES, VOD, CFG)
    gt_boxes = [torch.tensor([box(10.0, 1.0)]), torch.zeros(0, 7)]
    gt_labels = [torch.tensor([0]), torch.zeros(0, dtype=torch.long)]
    t_car, t_ped, t_cyc = head.get_targets(gt_boxes, gt_labels)
    assert t_car.heatmap.shape == (2, 1, 160, 160)
    assert t_car.heatmap[1].abs().sum() == 0 and not t_car.mask[1].any() and t_car.anno_box[1].abs().sum() == 0
    assert bool(t_car.mask[0, 0])


def test_targets_reject_bad_shapes():
    with pytest.raises(ValueError, match="frame 0"):
        build_targets([torch.zeros(2, 6)], [torch.zeros(2)], task_labels=((0,),), grid=VOD)
