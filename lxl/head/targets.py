"""CenterPoint training targets: Gaussian radius, heatmap splatting and per-task target assignment.

CenterPoint (Yin et al., CVPR 2021), as used by LXL (IEEE T-IV 2023, section IV-B: "the minimum Gaussian
radius for generating ground-truth heatmaps is set to 2"), with mmdet3d's ``gaussian_radius``,
``draw_heatmap_gaussian`` and ``CenterHead.get_targets_single`` semantics (``docs/model.md`` §7.2).

Each object of a task is drawn as a Gaussian peak (value 1 at its integer cell) into its class channel of
the task heatmap, and its regression code (:func:`lxl.head.coder.encode`) is stored in a fixed-size slot
list with the flat cell index ``ind = y * X + x`` and a validity mask.

Shapes: per frame boxes (K, 7) and labels (K,); per task heatmap (B, C_task, Y, X), anno_box (B, M, 8),
ind (B, M), mask (B, M) with M = ``max_objs``.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from lxl.geometry.grid import Grid
from lxl.head.coder import CODE_SIZE, encode, metres_to_cells

_EPS64 = torch.finfo(torch.float64).eps  # numpy's float64 eps, as in mmdet3d gaussian_2d


def gaussian_radius(det_size: tuple, min_overlap: float = 0.5):
    """CornerNet / mmdet3d Gaussian radius of an object footprint (in cells).

    The three "roots" are computed exactly as in mmdet3d (``(b + sqrt(b^2 - 4ac)) / 2`` for each of the
    three quadratics, i.e. without dividing by ``a``), and the smallest is returned.

    Args:
        det_size: ``(height, width)`` of the footprint in cells; floats or same-shaped tensors. CenterPoint
            passes ``(l, w)`` with ``l = box_w / voxel_y / stride`` and ``w = box_l / voxel_x / stride``
            (the formula is symmetric in the two).
        min_overlap: the IoU a box shifted by the radius must keep.

    Returns:
        The radius, a float for float inputs or a tensor of the inputs' shape.
    """
    height, width = det_size
    o = min_overlap
    a1, b1, c1 = 1.0, height + width, width * height * (1 - o) / (1 + o)
    r1 = (b1 + (b1 * b1 - 4 * a1 * c1) ** 0.5) / 2
    a2, b2, c2 = 4.0, 2 * (height + width), (1 - o) * width * height
    r2 = (b2 + (b2 * b2 - 4 * a2 * c2) ** 0.5) / 2
    a3, b3, c3 = 4 * o, -2 * o * (height + width), (o - 1) * width * height
    r3 = (b3 + (b3 * b3 - 4 * a3 * c3) ** 0.5) / 2
    if isinstance(r1, Tensor):
        return torch.minimum(torch.minimum(r1, r2), r3)
    return min(r1, r2, r3)


@functools.lru_cache(maxsize=64)
def gaussian_2d(radius: int) -> Tensor:
    """The (2r+1, 2r+1) float64 CPU Gaussian kernel of ``draw_heatmap_gaussian``.

    ``g(dx, dy) = exp(-(dx^2 + dy^2) / (2 sigma^2))`` with ``sigma = (2r+1) / 6`` and ``dx, dy in [-r, r]``;
    values below ``eps * max`` (float64 eps) are set to 0. Cached per radius: do not modify in place.
    """
    diameter = 2 * radius + 1
    sigma = diameter / 6
    d = torch.arange(-radius, radius + 1, dtype=torch.float64)
    g = torch.exp(-(d[None, :] ** 2 + d[:, None] ** 2) / (2 * sigma * sigma))  # (1, D) + (D, 1) -> (D, D), rows = dy
    g[g < _EPS64 * g.max()] = 0
    return g


def draw_heatmap_gaussian(heatmap: Tensor, center: Sequence, radius: int, k: float = 1.0) -> Tensor:
    """Paste a Gaussian peak into one heatmap channel by element-wise max, in place.

    The (2r+1)^2 kernel of :func:`gaussian_2d` (times ``k``) is centred on the integer cell
    ``(int(center[0]), int(center[1]))`` = (x, y) and clipped at the map borders. A centre outside the map
    is an error (the target assignment skips such objects before drawing).

    Args:
        heatmap: (Y, X) one channel, modified in place.
        center: ``(x, y)`` cell (column, row).
        radius: Gaussian radius in cells.
        k: peak value.

    Returns:
        ``heatmap`` itself.
    """
    radius = int(radius)
    x, y = int(center[0]), int(center[1])
    height, width = heatmap.shape
    if not (0 <= x < width and 0 <= y < height):
        raise ValueError(f"draw_heatmap_gaussian: centre (x={x}, y={y}) is outside the ({height}, {width}) map")
    left, right = min(x, radius), min(width - x, radius + 1)
    top, bottom = min(y, radius), min(height - y, radius + 1)
    g = gaussian_2d(radius)[radius - top:radius + bottom, radius - left:radius + right]  # kernel clipped like the map
    window = heatmap[y - top:y + bottom, x - left:x + right]
    heatmap[y - top:y + bottom, x - left:x + right] = torch.maximum(window, (g * k).to(heatmap))
    return heatmap


@dataclass(frozen=True)
class TaskTargets:
    """Training targets of one task for a batch.

    Attributes:
        heatmap: (B, C_task, Y, X) float32 Gaussian heatmaps (1 at object cells).
        anno_box: (B, M, 8) float32 regression codes (``lxl.head.coder.CODE_FIELDS``), 0 in unused slots.
        ind: (B, M) int64 flat cell index ``y * X + x`` of each slot (0 in unused slots).
        mask: (B, M) bool, True for slots holding an object inside the map.
    """

    heatmap: Tensor
    anno_box: Tensor
    ind: Tensor
    mask: Tensor


def _frame_task_targets(
    boxes: Tensor, classes: Tensor, num_classes: int, grid: Grid, gaussian_overlap: float, min_radius: int,
    max_objs: int, device: torch.device,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Targets of one task in one frame; ``boxes`` (K, 7) float64 and ``classes`` (K,) are in slot order."""
    ny, nx = grid.ny, grid.nx
    heatmap = torch.zeros(num_classes, ny, nx, dtype=torch.float32, device=device)
    anno_box = torch.zeros(max_objs, CODE_SIZE, dtype=torch.float32, device=device)
    ind = torch.zeros(max_objs, dtype=torch.long, device=device)
    mask = torch.zeros(max_objs, dtype=torch.bool, device=device)
    boxes, classes = boxes[:max_objs], classes[:max_objs]
    k = boxes.shape[0]
    if k == 0:
        return heatmap, anno_box, ind, mask
    vx, vy = grid.pillar_size
    stride = grid.bev_stride
    w = boxes[:, 3] / vx / stride  # footprint in cells; mmdet3d names the x extent "width"
    l = boxes[:, 4] / vy / stride
    centre = metres_to_cells(boxes[:, :2], grid)  # (K, 2) continuous (u, v)
    centre_int = centre.trunc().long()  # mmdet3d's .to(torch.int32): truncation toward zero
    valid = (w > 0) & (l > 0)
    valid &= (centre_int[:, 0] >= 0) & (centre_int[:, 0] < nx) & (centre_int[:, 1] >= 0) & (centre_int[:, 1] < ny)
    radius = gaussian_radius((l, w), gaussian_overlap).nan_to_num(0.0)
    radius = radius.trunc().long().clamp(min=int(min_radius))  # max(min_radius, int(r))
    rows = torch.stack([classes.long(), centre_int[:, 0], centre_int[:, 1], radius], dim=1)[valid].tolist()
    for cls, cx, cy, r in rows:  # one host sync per task and frame, then slot-order drawing as in mmdet3d
        draw_heatmap_gaussian(heatmap[cls], (cx, cy), r)
    code = encode(boxes, centre, centre_int)  # (K, 8) float64
    mask[:k] = valid
    ind[:k] = torch.where(valid, centre_int[:, 1] * nx + centre_int[:, 0], 0)
    anno_box[:k] = torch.where(valid[:, None], code, 0.0).to(torch.float32)  # mask (K,) -> (K, 1) over the code
    return heatmap, anno_box, ind, mask


def build_targets(
    gt_boxes: Sequence[Tensor],
    gt_labels: Sequence[Tensor],
    *,
    task_labels: Sequence[Sequence[int]],
    grid: Grid,
    gaussian_overlap: float = 0.1,
    min_radius: int = 2,
    max_objs: int = 500,
    device: torch.device | str | None = None,
) -> list[TaskTargets]:
    """CenterPoint targets for a batch (mmdet3d ``CenterHead.get_targets``).

    Per task, the frame's objects are regrouped class by class in task order (then in input order), the
    first ``max_objs`` fill the slots, and an object is skipped (mask False, nothing drawn) when its
    footprint is not positive or its integer cell falls outside the (Y, X) map. The radius is
    ``max(min_radius, int(gaussian_radius((l, w), gaussian_overlap)))`` with ``w = box_l / voxel_x / stride``
    and ``l = box_w / voxel_y / stride``. Labels not in any task (e.g. -1 padding) are ignored.

    Args:
        gt_boxes: B tensors (K_b, 7) ``(x, y, z, l, w, h, yaw)``, radar frame, z the gravity centre.
        gt_labels: B tensors (K_b,) int class indices into the head's ``class_names``.
        task_labels: per task, the class indices it predicts, in channel order.
        grid: the BEV grid of the heatmap (voxel = ``pillar_size``, stride = ``bev_stride``).
        gaussian_overlap: ``min_overlap`` of :func:`gaussian_radius`.
        min_radius: smallest Gaussian radius in cells.
        max_objs: slots per task and frame (M).
        device: where the targets live; default the device of each frame's boxes.

    Returns:
        One :class:`TaskTargets` per task.
    """
    if len(gt_boxes) != len(gt_labels):
        raise ValueError(f"build_targets: {len(gt_boxes)} box tensors but {len(gt_labels)} label tensors")
    per_task: list[list[tuple[Tensor, ...]]] = [[] for _ in task_labels]
    for b, (boxes, labels) in enumerate(zip(gt_boxes, gt_labels)):
        if boxes.ndim != 2 or boxes.shape[1] != 7 or labels.shape != boxes.shape[:1]:
            raise ValueError(f"build_targets: frame {b}: expected boxes (K, 7) and labels (K,), got "
                             f"{tuple(boxes.shape)} and {tuple(labels.shape)}")
        dev = torch.device(device) if device is not None else boxes.device
        boxes = boxes.detach().to(dev, torch.float64)
        labels = labels.detach().to(dev)
        for t, class_ids in enumerate(task_labels):
            idx = [torch.nonzero(labels == c).flatten() for c in class_ids]  # (n_c, 1) -> (n_c,) box indices
            order = torch.cat(idx)  # class-major, then input order
            classes = torch.cat([torch.full_like(ix, j) for j, ix in enumerate(idx)])  # in-task class index
            per_task[t].append(_frame_task_targets(boxes[order], classes, len(class_ids), grid, gaussian_overlap,
                                                   min_radius, max_objs, dev))
    return [TaskTargets(*(torch.stack(parts, dim=0) for parts in zip(*frames))) for frames in per_task]
