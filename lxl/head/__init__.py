"""Detection head: CenterPoint as used by LXL (head module, targets, losses, box coder, circle NMS)."""

from lxl.head.centerpoint import (
    CenterHead,
    SeparateHead,
    TaskOutput,
    loss_key,
)
from lxl.head.coder import CODE_FIELDS, CODE_SIZE, DecodedTask, decode, encode
from lxl.head.losses import bbox_l1_loss, clip_sigmoid, gaussian_focal_loss, heatmap_loss
from lxl.head.nms import circle_nms
from lxl.head.targets import TaskTargets, build_targets, draw_heatmap_gaussian, gaussian_radius

__all__ = [
    "CODE_FIELDS",
    "CODE_SIZE",
    "CenterHead",
    "DecodedTask",
    "SeparateHead",
    "TaskOutput",
    "TaskTargets",
    "bbox_l1_loss",
    "build_targets",
    "circle_nms",
    "clip_sigmoid",
    "decode",
    "draw_heatmap_gaussian",
    "encode",
    "gaussian_focal_loss",
    "gaussian_radius",
    "heatmap_loss",
    "loss_key",
]
