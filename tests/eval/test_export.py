"""KITTI prediction export: file names, columns, clipping, LXL's validity filter, in-memory == on disk."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest

from lxl.data.kitti import parse_label_file
from lxl.eval import (
    FramePredictions,
    evaluate,
    evaluate_labels,
    export_predictions,
    filter_valid_predictions,
    frame_filename,
    prediction_lines,
    predictions_to_labels,
    valid_box_mask,
    write_predictions,
)
from lxl.eval.export import image_boxes_unclipped
from lxl.eval.speed import CAM_T_RADAR, IMAGE_SIZE, VOD_P2, make_vod_like_set, write_label_dir
from lxl.geometry import radar_to_camera_boxes, wrap_angle


def frame(boxes, scores=None, names=None, image_size=IMAGE_SIZE) -> FramePredictions:
    boxes = np.asarray(boxes, float).reshape(-1, 7)
    k = len(boxes)
    return FramePredictions(boxes, np.linspace(0.9, 0.1, k) if scores is None else scores,
                            names or ["Car"] * k, VOD_P2, CAM_T_RADAR, image_size)


def test_file_names():
    assert frame_filename(42, "vod") == "00042.txt"
    assert frame_filename("42", "tj4d") == "000042.txt"
    assert frame_filename("070070", "tj4d") == "070070.txt"
    with pytest.raises(ValueError):
        frame_filename("abc")
    with pytest.raises(ValueError):
        frame_filename(1, "kitti")


def test_columns_follow_the_submission_format(tmp_path):
    box = [10.0, 1.0, -0.25, 4.0, 1.8, 1.5, 0.3]  # x, y, z_centre, l, w, h, yaw (radar)
    path = write_predictions(tmp_path, 7, frame([box], scores=np.array([0.75])))
    assert path.name == "00007.txt"
    fields = path.read_text().split()
    assert len(fields) == 16 and fields[:3] == ["Car", "-1", "-1"]
    lab = parse_label_file(path, require_score=True)
    loc, hwl, ry = radar_to_camera_boxes(np.array([box]), CAM_T_RADAR)
    np.testing.assert_allclose(lab.location, loc, atol=1e-6)  # the bottom centre, camera frame
    np.testing.assert_allclose(lab.dims_hwl, [[1.5, 1.8, 4.0]], atol=1e-6)
    np.testing.assert_allclose(lab.rotation_y, wrap_angle(-0.3 - math.pi / 2), atol=1e-6)
    want_alpha = wrap_angle(ry[0] - math.atan2(loc[0, 0], loc[0, 2]))
    assert lab.alpha[0] == pytest.approx(want_alpha, abs=1e-6)
    assert lab.score[0] == 0.75
    x1, y1, x2, y2 = lab.bbox[0]
    assert 0 <= x1 < x2 <= IMAGE_SIZE[0] and 0 <= y1 < y2 <= IMAGE_SIZE[1]


def test_2d_box_is_clipped_to_the_image(tmp_path):
    near_edge = [4.0, 2.6, -0.25, 4.0, 1.8, 1.5, 0.0]  # sticks out on the left of the image
    lab = parse_label_file(write_predictions(tmp_path, 1, frame([near_edge])), require_score=True)
    assert lab.bbox[0, 0] == 0.0 and lab.bbox[0, 2] > 0
    unclipped = prediction_lines(frame([near_edge], image_size=None))[0].split()
    assert float(unclipped[4]) < 0


def test_in_memory_labels_equal_the_parsed_file(tmp_path):
    rng = np.random.default_rng(3)
    boxes = np.column_stack([rng.uniform(3, 50, 30), rng.uniform(-20, 20, 30), rng.uniform(-1, 1, 30),
                             rng.uniform(0.5, 5, (30, 3)), rng.uniform(-4, 4, 30)])
    p = frame(boxes, scores=rng.uniform(0, 1, 30), names=["Car", "Pedestrian", "Cyclist"] * 10)
    mem = predictions_to_labels(p)
    disk = parse_label_file(write_predictions(tmp_path, 3, p), require_score=True)
    for f in dataclasses.fields(mem):
        a, b = getattr(mem, f.name), getattr(disk, f.name)
        assert (a == b) if isinstance(a, tuple) else np.array_equal(a, b), f.name


def test_every_frame_gets_a_file(tmp_path):
    preds = {"3": frame([[10.0, 0.0, -0.25, 4.0, 1.8, 1.5, 0.0]]), "5": frame(np.zeros((0, 7)))}
    paths = export_predictions(tmp_path / "vod", preds, "vod", frame_ids=["1", "3", "5"])
    assert [p.name for p in paths] == ["00001.txt", "00003.txt", "00005.txt"]
    assert [p.read_text().count("\n") for p in paths] == [0, 1, 0]
    paths = export_predictions(tmp_path / "tj4d", {70070: preds["3"]}, "tj4d")
    assert [p.name for p in paths] == ["070070.txt"]


def test_lxl_valid_box_filter():
    boxes = np.array([
        [10.0, 0.0, -0.25, 4.0, 1.8, 1.5, 0.0],  # fine
        [-5.0, 0.0, -0.25, 4.0, 1.8, 1.5, 0.0],  # behind the radar (x < 0)
        [5.0, 30.0, -0.25, 4.0, 1.8, 1.5, 0.0],  # outside the range (y > 25.6) and the image
        [5.0, 8.0, -0.25, 1.0, 1.0, 1.5, 0.0],  # in range, but left of the image
        [10.0, 0.0, -2.8, 4.0, 1.8, 0.6, 0.0],  # bottom at z = -3.1 < -3, centre inside
        [10.0, 0.0, 2.1, 4.0, 1.8, 0.4, 0.0],  # centre z = 2.1 > 2, bottom 1.9 inside
    ])
    bottom = valid_box_mask(boxes, VOD_P2, CAM_T_RADAR, IMAGE_SIZE)
    gravity = valid_box_mask(boxes, VOD_P2, CAM_T_RADAR, IMAGE_SIZE, center="gravity")
    assert bottom.tolist() == [True, False, False, False, False, True]
    assert gravity.tolist() == [True, False, False, False, True, False]
    kept = prediction_lines(frame(boxes), valid_only=True)
    assert len(kept) == 2


def test_exported_files_and_in_memory_labels_evaluate_identically(tmp_path):
    gt, _ = make_vod_like_set(n_frames=30, n_gt=12, n_dets=25, seed=5)
    rng = np.random.default_rng(5)
    preds, mem = {}, {}
    for fid in gt:
        k = int(rng.integers(0, 25))
        boxes = np.column_stack([rng.uniform(3, 50, k), rng.uniform(-20, 20, k), rng.uniform(-1, 0, k),
                                 rng.uniform(0.5, 5, (k, 3)), rng.uniform(-4, 4, k)])
        names = list(rng.choice(["Car", "Pedestrian", "Cyclist"], k))
        preds[fid] = frame(boxes, scores=rng.uniform(0, 1, k), names=names)
        mem[fid] = predictions_to_labels(preds[fid], valid_only=True)
    export_predictions(tmp_path / "pred", preds, "vod", valid_only=True)
    write_label_dir(tmp_path / "gt", gt)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a = evaluate(tmp_path / "gt", tmp_path / "pred", "vod", with_2d=True)
        b = evaluate_labels(gt, mem, "vod", with_2d=True)
    assert a == b


# A hand-checkable camera: u = 50 - 100 y / x, v = 50 - 100 z / x for a radar point (x, y, z); image 100 x 100.
P_SIMPLE = np.array([[100.0, 0.0, 50.0, 0.0], [0.0, 100.0, 50.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
T_SIMPLE = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def test_valid_box_filter_hand_computed_cases():
    """LXL's convert_valid_bboxes: bottom centre strictly inside the range, unclipped 2-D box overlapping the
    image (x1 < W, y1 < H, x2 > 0, y2 > 0), corners divided by their depth whatever its sign."""
    rng_ = (0.0, -5.0, -3.0, 51.2, 5.0, 2.0)
    boxes = np.array([
        # x,   y,    z,   l,   w,   h, yaw
        [10.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0],  # 0: u in [38.9, 61.1]: kept
        [10.0, 5.0, 0.0, 2.0, 1.0, 2.0, 0.0],  # 1: y = 5 on the range edge: dropped
        [10.0, 4.99, 0.0, 2.0, 1.0, 2.0, 0.0],  # 2: u in [-16.6, 13.7]: kept
        [51.2, 0.0, 0.0, 2.0, 1.0, 2.0, 0.0],  # 3: x = 51.2 on the edge: dropped
        [10.0, 0.0, 2.5, 2.0, 1.0, 2.0, 0.0],  # 4: bottom z = 1.5 inside (gravity 2.5 outside)
        [10.0, 0.0, -2.0, 2.0, 1.0, 2.0, 0.0],  # 5: bottom z = -3 on the edge (gravity -2 inside)
        [0.5, 3.0, 0.0, 2.0, 1.0, 2.0, 0.0],  # 6: rear corners behind the camera (depth -0.5)
        [-5.0, 0.0, 0.0, 2.0, 1.0, 2.0, 0.0],  # 7: behind the radar
    ])
    bottom = valid_box_mask(boxes, P_SIMPLE, T_SIMPLE, (100, 100), rng_)
    gravity = valid_box_mask(boxes, P_SIMPLE, T_SIMPLE, (100, 100), rng_, center="gravity")
    assert bottom.tolist() == [True, False, True, False, True, False, True, False]
    assert gravity.tolist() == [True, False, True, False, False, True, True, False]
    bb = image_boxes_unclipped(boxes[[0, 6]], P_SIMPLE, T_SIMPLE)
    np.testing.assert_allclose(bb[0], [50 - 100 / 9, 50 - 100 / 9, 50 + 100 / 9, 50 + 100 / 9], rtol=1e-12)
    # box 6: corners at depth 1.5 give u in [-183.3, -116.7]; at depth -0.5 (mirrored) u in [550, 750]
    np.testing.assert_allclose(bb[1], [50 - 350 / 1.5, 50 - 100 / 0.5, 50 + 350 / 0.5, 50 + 100 / 0.5], rtol=1e-12)


def test_valid_box_filter_image_edges_are_strict():
    # corners y in {5.5, 6.5}, x in {9, 11}: the largest u is 50 - 100 * 5.5 / 11 = 0 exactly -> x2 = 0, dropped
    on_edge = [10.0, 6.0, 0.0, 2.0, 1.0, 2.0, 0.0]
    inside = [10.0, 5.99, 0.0, 2.0, 1.0, 2.0, 0.0]  # x2 = 1 / 11 > 0
    assert image_boxes_unclipped(np.array([on_edge]), P_SIMPLE, T_SIMPLE)[0, 2] == 0.0
    assert valid_box_mask(np.array([on_edge, inside]), P_SIMPLE, T_SIMPLE, (100, 100)).tolist() == [False, True]
    # and on the far side: x1 = W is not < W (y in {-5.5, -6.5}: smallest u = 50 + 50 = 100)
    far = [10.0, -6.0, 0.0, 2.0, 1.0, 2.0, 0.0]
    assert image_boxes_unclipped(np.array([far]), P_SIMPLE, T_SIMPLE)[0, 0] == 100.0
    assert not valid_box_mask(np.array([far]), P_SIMPLE, T_SIMPLE, (100, 100))[0]
    assert valid_box_mask(np.array([far]), P_SIMPLE, T_SIMPLE, (101, 100))[0]


def test_filter_valid_predictions_keeps_boxes_scores_names_together():
    boxes = np.array([[10.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0], [-5.0, 0.0, 0.0, 2.0, 1.0, 2.0, 0.0],
                      [0.5, 3.0, 0.0, 2.0, 1.0, 2.0, 0.0]])
    p = FramePredictions(boxes, np.array([0.9, 0.8, 0.7]), ["Car", "Pedestrian", "Cyclist"], P_SIMPLE, T_SIMPLE,
                         (100, 100))
    kept = filter_valid_predictions(p, (0.0, -5.0, -3.0, 51.2, 5.0, 2.0))
    assert kept.names == ["Car", "Cyclist"] and kept.scores.tolist() == [0.9, 0.7]
    np.testing.assert_array_equal(kept.boxes, boxes[[0, 2]])
    assert kept.img_T_cam is P_SIMPLE and kept.image_size == (100, 100)
    empty = FramePredictions(np.zeros((0, 7)), np.zeros(0), [], np.eye(3, 4), np.eye(4), None)
    assert filter_valid_predictions(empty) is empty
    with pytest.raises(ValueError, match="image size"):
        filter_valid_predictions(dataclasses.replace(p, image_size=None))
    # the written 2-D box of the half-behind box is the mirrored projection, clipped: the whole image
    lab = predictions_to_labels(dataclasses.replace(p, boxes=boxes[[2]], scores=np.ones(1), names=["Car"]))
    np.testing.assert_array_equal(lab.bbox, [[0.0, 0.0, 100.0, 100.0]])
