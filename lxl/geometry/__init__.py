"""Coordinate frames, boxes and projections: the single definition used everywhere in lxl."""

from lxl.geometry.boxes import (
    BOX_FIELDS,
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
    to_homogeneous,
    transform_points,
    wrap_angle,
)

__all__ = [
    "BOX_FIELDS",
    "FLIP_Y",
    "bev_corners",
    "box_corners",
    "boxes_to_image_2d",
    "camera_to_radar_boxes",
    "flip_boxes_y",
    "observation_angle",
    "points_in_boxes",
    "project_to_image",
    "radar_to_camera_boxes",
    "to_homogeneous",
    "transform_points",
    "wrap_angle",
]
