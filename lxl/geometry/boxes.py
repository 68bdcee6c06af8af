"""The one coordinate convention of lxl, defined here and tested in ``tests/geometry``.

Frames
------
* **radar (ego) frame**: x forward, y left, z up (metres). All 3-D data inside lxl lives here.
* **camera frame** (KITTI): x right, y down, z forward. Labels on disk live here.
* **image**: pixel u to the right, v down.

Transforms are homogeneous matrices named ``dst_T_src``: ``cam_T_radar`` (4x4) maps radar points to the
camera, ``img_T_cam`` (3x4, KITTI ``P2``) maps camera points to homogeneous pixels, and they compose
right-to-left: ``img_T_radar = img_T_cam @ cam_T_radar``.

Boxes
-----
* radar boxes ``(K, 7)`` = ``(x, y, z, l, w, h, yaw)``: the *gravity centre* ``(x, y, z)``, the length
  ``l`` along the heading, the width ``w`` across it, the height ``h`` along z, and the heading ``yaw``
  about +z measured from +x towards +y.
* camera (KITTI) boxes: bottom-centre ``location`` ``(x, y, z)``, ``dimensions`` in KITTI order
  ``(h, w, l)`` and ``rotation_y`` about the camera y axis.

The yaw conversion is the View-of-Delft devkit's and mmdet3d's ``Box3DMode`` one:
``yaw = -rotation_y - pi/2`` (and back), applied regardless of the small rotation between the radar and
the camera; the centre goes through the full ``cam_T_radar``. Both directions are exact inverses of each
other (tested to 1e-9 in float64).
"""

from __future__ import annotations

import numpy as np
import torch

BOX_FIELDS = ("x", "y", "z", "l", "w", "h", "yaw")

# Corner order of ``box_corners`` (unit box, radar frame, before rotation): bottom face counter-
# clockwise seen from above starting at front-left, then the top face in the same order.
#   0 (+l/2,+w/2,-h/2) 1 (-l/2,+w/2,-h/2) 2 (-l/2,-w/2,-h/2) 3 (+l/2,-w/2,-h/2), 4..7 = same at +h/2
_UNIT_CORNERS = np.array(
    [
        [0.5, 0.5, -0.5],
        [-0.5, 0.5, -0.5],
        [-0.5, -0.5, -0.5],
        [0.5, -0.5, -0.5],
        [0.5, 0.5, 0.5],
        [-0.5, 0.5, 0.5],
        [-0.5, -0.5, 0.5],
        [0.5, -0.5, 0.5],
    ]
)


def wrap_angle(angle, offset: float = 0.5, period: float = 2 * np.pi):
    """Wrap ``angle`` (array, tensor or float) into ``[-offset*period, (1-offset)*period)`` (``limit_period``)."""
    if isinstance(angle, torch.Tensor):
        return angle - torch.floor(angle / period + offset) * period
    return angle - np.floor(angle / period + offset) * period


def to_homogeneous(points: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N, 4) with a trailing 1."""
    return np.concatenate([points, np.ones((*points.shape[:-1], 1), dtype=points.dtype)], axis=-1)


def transform_points(dst_T_src: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid (or affine) transform to (N, 3) points; returns (N, 3)."""
    return points @ dst_T_src[:3, :3].T + dst_T_src[:3, 3]


def radar_to_camera_boxes(boxes: np.ndarray, cam_T_radar: np.ndarray):
    """Radar-frame boxes -> KITTI camera boxes.

    Args:
        boxes: (K, 7) radar boxes ``(x, y, z_centre, l, w, h, yaw)``.
        cam_T_radar: (4, 4).

    Returns:
        ``(location (K, 3) bottom centre in the camera frame, dims_hwl (K, 3), rotation_y (K,))``.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    bottom = boxes[:, :3].copy()
    bottom[:, 2] -= boxes[:, 5] / 2.0
    loc = transform_points(cam_T_radar, bottom)
    dims_hwl = boxes[:, [5, 4, 3]].copy()
    ry = wrap_angle(-boxes[:, 6] - np.pi / 2)
    return loc, dims_hwl, ry


def camera_to_radar_boxes(
    location: np.ndarray, dims_hwl: np.ndarray, rotation_y: np.ndarray, cam_T_radar: np.ndarray
) -> np.ndarray:
    """KITTI camera boxes -> radar boxes ``(K, 7)``; exact inverse of :func:`radar_to_camera_boxes`."""
    location = np.asarray(location, dtype=np.float64).reshape(-1, 3)
    dims_hwl = np.asarray(dims_hwl, dtype=np.float64).reshape(-1, 3)
    rotation_y = np.asarray(rotation_y, dtype=np.float64).reshape(-1)
    radar_T_cam = np.linalg.inv(cam_T_radar)
    bottom = transform_points(radar_T_cam, location)
    h, w, l = dims_hwl[:, 0], dims_hwl[:, 1], dims_hwl[:, 2]
    centre = bottom.copy()
    centre[:, 2] += h / 2.0
    yaw = wrap_angle(-rotation_y - np.pi / 2)
    return np.column_stack([centre, l, w, h, yaw])


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """(K, 7) radar boxes -> (K, 8, 3) corners in the radar frame (order: see ``_UNIT_CORNERS``)."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    local = _UNIT_CORNERS[None] * boxes[:, None, 3:6]  # (K, 8, 3) scaled by (l, w, h)
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (K, 2, 2) about +z
    xy = np.einsum("kij,knj->kni", rot, local[..., :2])
    return np.concatenate([xy, local[..., 2:]], axis=-1) + boxes[:, None, :3]


def bev_corners(boxes: np.ndarray) -> np.ndarray:
    """(K, 7) radar boxes -> (K, 4, 2) BEV footprint corners (x, y), counter-clockwise."""
    return box_corners(boxes)[:, :4, :2]


def project_to_image(
    points: np.ndarray, img_T_cam: np.ndarray, cam_T_radar: np.ndarray, eps: float = 1e-5
) -> tuple[np.ndarray, np.ndarray]:
    """Project radar-frame points to pixels.

    Args:
        points: (..., 3) radar-frame points.
        img_T_cam: (3, 4) P2. cam_T_radar: (4, 4).

    Returns:
        ``uv (..., 2)`` pixels and ``depth (...,)`` (camera z). Points with ``depth <= eps`` are divided by
        ``eps`` (so they land far outside the image); callers mask them with ``depth > eps``.
    """
    img_T_radar = img_T_cam @ cam_T_radar  # (3, 4)
    pts = np.asarray(points, dtype=np.float64)
    uvd = pts @ img_T_radar[:, :3].T + img_T_radar[:, 3]
    depth = uvd[..., 2]
    uv = uvd[..., :2] / np.maximum(depth, eps)[..., None]
    return uv, depth


def boxes_to_image_2d(
    boxes: np.ndarray,
    img_T_cam: np.ndarray,
    cam_T_radar: np.ndarray,
    image_size: tuple[int, int] | None,
) -> np.ndarray:
    """2-D boxes ``(K, 4) = (x1, y1, x2, y2)``: min/max of the 8 projected corners, clipped to the image.

    ``image_size`` is ``(W, H)``; ``None`` leaves the boxes unclipped (as TJ4DRadSet's labels are).
    Clipping is to ``[0, W] x [0, H]`` as mmdet3d's ``bbox2result_kitti`` does.
    """
    corners = box_corners(boxes)
    uv, _ = project_to_image(corners, img_T_cam, cam_T_radar)
    out = np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=-1) if len(uv) else np.zeros((0, 4))
    if image_size is not None:
        w, h = image_size
        out[:, [0, 2]] = np.clip(out[:, [0, 2]], 0, w)
        out[:, [1, 3]] = np.clip(out[:, [1, 3]], 0, h)
    return out


def observation_angle(location: np.ndarray, rotation_y: np.ndarray) -> np.ndarray:
    """KITTI ``alpha = rotation_y - atan2(x, z)`` of camera-frame locations, wrapped to [-pi, pi)."""
    location = np.asarray(location, dtype=np.float64).reshape(-1, 3)
    return wrap_angle(np.asarray(rotation_y) - np.arctan2(location[:, 0], location[:, 2]))


def points_in_boxes(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(N, 3) points, (K, 7) boxes -> (N, K) bool: point inside the (closed) box."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    d = points[:, None, :3] - boxes[None, :, :3]  # (N, K, 3)
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    lx = d[..., 0] * c + d[..., 1] * s  # rotate into the box frame
    ly = -d[..., 0] * s + d[..., 1] * c
    return (
        (np.abs(lx) <= boxes[:, 3] / 2) & (np.abs(ly) <= boxes[:, 4] / 2) & (np.abs(d[..., 2]) <= boxes[:, 5] / 2)
    )


# A reflection of the radar frame across its x-z plane (y -> -y); its own inverse.
FLIP_Y = np.diag([1.0, -1.0, 1.0, 1.0])


def flip_boxes_y(boxes: np.ndarray) -> np.ndarray:
    """Mirror radar boxes across the x axis (y -> -y, yaw -> -yaw)."""
    out = np.array(boxes, dtype=np.float64, copy=True).reshape(-1, 7)
    out[:, 1] = -out[:, 1]
    out[:, 6] = wrap_angle(-out[:, 6])
    return out
