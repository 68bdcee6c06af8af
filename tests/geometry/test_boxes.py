"""The coordinate convention: hand-computed projections, corners and exact round trips."""

import numpy as np
import pytest

from lxl.data.kitti import parse_calib_file, parse_label_file
from lxl.geometry import (
    FLIP_Y,
    bev_corners,
    box_corners,
    boxes_to_image_2d,
    camera_to_radar_boxes,
    flip_boxes_y,
    observation_angle,
    points_in_boxes,
    project_to_image,
    radar_to_camera_boxes,
    wrap_angle,
)
from lxl.testing import hand_rig

# The hand rig's camera (lxl.testing.HandRig), looking along radar +x, 1 m above the radar, no rotation error:
# x_cam = -y_radar, y_cam = -(z_radar - 1), z_cam = x_radar; here with its own intrinsics P2 (1280 x 720, f = 1000).
CAM_T_RADAR = hand_rig().cam_T_radar.double().numpy()
P2 = np.array([[1000.0, 0, 640, 0], [0, 1000, 360, 0], [0, 0, 1, 0]])


def test_project_known_point_by_hand():
    # radar (20, 2, 0.5) -> camera (-2, 0.5, 20) -> u = 640 + 1000 * -2/20 = 540, v = 360 + 1000 * 0.5/20 = 385
    uv, d = project_to_image(np.array([[20.0, 2.0, 0.5]]), P2, CAM_T_RADAR)
    np.testing.assert_allclose(uv, [[540.0, 385.0]])
    np.testing.assert_allclose(d, [20.0])


def test_box_corners_by_hand():
    box = np.array([[10.0, 0.0, 1.0, 4.0, 2.0, 2.0, 0.0]])
    c = box_corners(box)[0]
    expected = [[12, 1, 0], [8, 1, 0], [8, -1, 0], [12, -1, 0], [12, 1, 2], [8, 1, 2], [8, -1, 2], [12, -1, 2]]
    np.testing.assert_allclose(c, expected)
    # heading +y (yaw = pi/2): the length now runs along y
    c90 = box_corners(np.array([[10.0, 0.0, 1.0, 4.0, 2.0, 2.0, np.pi / 2]]))[0]
    np.testing.assert_allclose(c90[0], [9.0, 2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(c90[2], [11.0, -2.0, 0.0], atol=1e-12)


def test_projected_box_corners_by_hand():
    box = np.array([[10.0, 0.0, 1.0, 4.0, 2.0, 2.0, 0.0]])
    uv, _ = project_to_image(box_corners(box)[0], P2, CAM_T_RADAR)
    # corner 0 (12, 1, 0): camera (-1, 1, 12) -> (640 - 83.333, 360 + 83.333)
    np.testing.assert_allclose(uv[0], [640 - 1000 / 12, 360 + 1000 / 12])
    # corner 5 (8, 1, 2): camera (-1, -1, 8) -> (515, 235)
    np.testing.assert_allclose(uv[5], [515.0, 235.0])
    b2d = boxes_to_image_2d(box, P2, CAM_T_RADAR, (1280, 720))[0]
    np.testing.assert_allclose(b2d, [515.0, 235.0, 765.0, 485.0])


def test_2d_boxes_are_clipped_to_the_image():
    box = np.array([[3.0, 0.0, 1.0, 4.0, 2.0, 2.0, 0.0]])  # near: its corners project off-image
    b = boxes_to_image_2d(box, P2, CAM_T_RADAR, (1280, 720))[0]
    assert b[0] == 0 and b[1] == 0 and b[2] == 1280 and b[3] == 720
    raw = boxes_to_image_2d(box, P2, CAM_T_RADAR, None)[0]
    assert raw[0] < 0 and raw[2] > 1280


def test_camera_box_of_a_forward_facing_car():
    box = np.array([[20.0, 2.0, 1.0, 4.0, 2.0, 1.6, 0.0]])
    loc, hwl, ry = radar_to_camera_boxes(box, CAM_T_RADAR)
    # bottom centre (20, 2, 0.2) -> camera (-2, 0.8, 20); heading +z_cam is KITTI ry = -pi/2
    np.testing.assert_allclose(loc, [[-2.0, 0.8, 20.0]])
    np.testing.assert_allclose(hwl, [[1.6, 2.0, 4.0]])
    np.testing.assert_allclose(ry, [-np.pi / 2])
    np.testing.assert_allclose(observation_angle(loc, ry), [-np.pi / 2 - np.arctan2(-2.0, 20.0)])


@pytest.mark.parametrize("seed", [0, 1])
def test_round_trip_radar_camera_radar_is_exact(real_vod, seed):
    calib = parse_calib_file(real_vod / "radar" / "training" / "calib" / "00549.txt")
    rng = np.random.default_rng(seed)
    boxes = np.column_stack([
        rng.uniform(0, 50, 200), rng.uniform(-25, 25, 200), rng.uniform(-3, 2, 200),
        rng.uniform(0.3, 6, 200), rng.uniform(0.3, 3, 200), rng.uniform(0.5, 3, 200), rng.uniform(-np.pi, np.pi, 200),
    ])
    back = camera_to_radar_boxes(*radar_to_camera_boxes(boxes, calib.cam_T_radar), calib.cam_T_radar)
    np.testing.assert_allclose(back[:, :6], boxes[:, :6], rtol=0, atol=1e-9)
    np.testing.assert_allclose(wrap_angle(back[:, 6] - boxes[:, 6]), 0, atol=1e-9)


def test_round_trip_camera_radar_camera_on_real_labels(real_vod):
    for fid in ("00549", "01047", "01201"):
        calib = parse_calib_file(real_vod / "radar" / "training" / "calib" / f"{fid}.txt")
        lab = parse_label_file(real_vod / "lidar" / "training" / "label_2" / f"{fid}.txt")
        radar = camera_to_radar_boxes(lab.location, lab.dims_hwl, lab.rotation_y, calib.cam_T_radar)
        loc, hwl, ry = radar_to_camera_boxes(radar, calib.cam_T_radar)
        np.testing.assert_allclose(loc, lab.location, atol=1e-9)
        np.testing.assert_allclose(hwl, lab.dims_hwl, atol=1e-12)
        np.testing.assert_allclose(wrap_angle(ry - lab.rotation_y), 0, atol=1e-9)


def test_bev_corners_are_counter_clockwise():
    boxes = np.array([[5.0, 1.0, 0.0, 4.0, 2.0, 1.0, 0.7], [1.0, -3.0, 0.0, 1.0, 0.5, 1.0, -2.0]])
    c = bev_corners(boxes)
    x, y = c[..., 0], c[..., 1]
    area2 = (x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y).sum(1)
    np.testing.assert_allclose(area2 / 2, boxes[:, 3] * boxes[:, 4])


def test_points_in_boxes_respects_yaw():
    box = np.array([[0.0, 0.0, 0.0, 4.0, 1.0, 2.0, np.pi / 2]])  # long along y
    pts = np.array([[0.0, 1.9, 0.0], [1.9, 0.0, 0.0], [0.0, 0.0, 1.1]])
    np.testing.assert_array_equal(points_in_boxes(pts, box)[:, 0], [True, False, False])


def test_flip_keeps_projection_with_flipped_calibration():
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(5, 40, 50), rng.uniform(-10, 10, 50), rng.uniform(-1, 2, 50)])
    uv, _ = project_to_image(pts, P2, CAM_T_RADAR)
    flipped = pts * np.array([1, -1, 1])
    uv_f, _ = project_to_image(flipped, P2, CAM_T_RADAR @ FLIP_Y)
    np.testing.assert_allclose(uv_f, uv, atol=1e-9)
    boxes = np.array([[10.0, 3.0, 0.5, 4.0, 2.0, 1.5, 0.4]])
    fb = flip_boxes_y(boxes)
    np.testing.assert_allclose(fb[0], [10.0, -3.0, 0.5, 4.0, 2.0, 1.5, -0.4])
