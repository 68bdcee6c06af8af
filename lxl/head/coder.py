"""CenterPoint box coder: radar boxes <-> heatmap cells + the 8-channel regression code.

CenterPoint (Yin et al., CVPR 2021), as configured in LXL (IEEE T-IV 2023, section IV-B) and implemented by
mmdet3d's ``CenterPointBBoxCoder`` with ``norm_bbox=True`` (``docs/model.md`` §7.4).

A box centre maps to heatmap cell coordinates ``u = (x - x_min) / voxel_x / stride`` (same for ``v`` with
y), where ``voxel = grid.pillar_size`` and ``stride = grid.bev_stride`` (mmdet3d's ``out_size_factor``).
The object is assigned to the integer cell ``(int(u), int(v))`` and the regression code at that cell is
``[u - int(u), v - int(v), z, log l, log w, log h, sin yaw, cos yaw]`` (``CODE_FIELDS``). Decoding takes
the top-K heatmap peaks and inverts this. z is the **gravity** centre throughout (lxl boxes), so unlike
mmdet3d there is no bottom-centre conversion at the end.

Shapes: boxes (K, 7) ``(x, y, z, l, w, h, yaw)``; heatmap logits (B, C, Y, X); regression maps (B, 8, Y, X).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from einops import rearrange
from torch import Tensor

from lxl.geometry.grid import Grid

CODE_FIELDS = ("du", "dv", "z", "log_l", "log_w", "log_h", "sin_yaw", "cos_yaw")
CODE_SIZE = len(CODE_FIELDS)


def cell_scale(grid: Grid) -> tuple[float, float]:
    """Metres per heatmap cell ``(voxel_x * stride, voxel_y * stride)`` (0.32 m for VoD)."""
    return (grid.pillar_size[0] * grid.bev_stride, grid.pillar_size[1] * grid.bev_stride)


def metres_to_cells(xy: Tensor, grid: Grid) -> Tensor:
    """(..., 2) radar ``(x, y)`` -> (..., 2) continuous heatmap ``(u, v)`` (u along X, v along Y)."""
    sx, sy = cell_scale(grid)
    return torch.stack([(xy[..., 0] - grid.pcr[0]) / sx, (xy[..., 1] - grid.pcr[1]) / sy], dim=-1)


def cells_to_metres(uv: Tensor, grid: Grid) -> Tensor:
    """(..., 2) continuous heatmap ``(u, v)`` -> (..., 2) radar ``(x, y)``; inverse of :func:`metres_to_cells`."""
    sx, sy = cell_scale(grid)
    return torch.stack([uv[..., 0] * sx + grid.pcr[0], uv[..., 1] * sy + grid.pcr[1]], dim=-1)


def encode(boxes: Tensor, centre: Tensor, centre_int: Tensor) -> Tensor:
    """The regression code of boxes assigned to cells.

    Args:
        boxes: (K, 7) ``(x, y, z, l, w, h, yaw)``.
        centre: (K, 2) continuous cell coordinates ``(u, v)`` of the box centres.
        centre_int: (K, 2) the integer cells the boxes are assigned to.

    Returns:
        (K, 8) ``[du, dv, z, log l, log w, log h, sin yaw, cos yaw]`` in the dtype of ``boxes``.
    """
    yaw = boxes[:, 6:7]
    return torch.cat([centre - centre_int.to(centre.dtype), boxes[:, 2:3], boxes[:, 3:6].log(), yaw.sin(), yaw.cos()],
                     dim=1)


def gather_cells(maps: Tensor, ind: Tensor) -> Tensor:
    """Values of per-cell maps at flat cell indices ``ind = y * X + x``.

    Args:
        maps: (B, C, Y, X).
        ind: (B, M) int64 flat indices.

    Returns:
        (B, M, C).
    """
    c = maps.shape[1]
    flat = rearrange(maps, "b c y x -> b c (y x)")  # flat cell index y * X + x
    picked = flat.gather(2, ind[:, None, :].expand(-1, c, -1))  # index (B, M) -> (B, 1, M) -> (B, C, M)
    return rearrange(picked, "b c m -> b m c")


class DecodedTask(NamedTuple):
    """Decoded candidates of one task in one frame, best score first.

    Attributes:
        boxes: (N, 7) float32 ``(x, y, z, l, w, h, yaw)``, z the gravity centre.
        scores: (N,) sigmoid heatmap scores.
        classes: (N,) int64 class indices *inside the task*.
    """

    boxes: Tensor
    scores: Tensor
    classes: Tensor


def decode(
    heatmap_logits: Tensor,
    regression: Tensor,
    *,
    grid: Grid,
    max_num: int = 350,
    score_threshold: float = 0.1,
    post_center_range: Sequence[float] | None = None,
) -> list[DecodedTask]:
    """Top-K heatmap peaks -> boxes (mmdet3d ``CenterPointBBoxCoder.decode``), in fp32.

    The top-K is taken over all ``C * Y * X`` heatmap entries of the task at once. No NMS here.

    Args:
        heatmap_logits: (B, C, Y, X) raw heatmap logits of one task.
        regression: (B, 8, Y, X) regression code maps (``CODE_FIELDS``; dims as log sizes).
        grid: the BEV grid the maps live on.
        max_num: K of the top-K.
        score_threshold: keep ``score > score_threshold``.
        post_center_range: ``(x_min, y_min, z_min, x_max, y_max, z_max)``; keep centres inside (inclusive).
            None disables the check.

    Returns:
        B entries, one per frame.
    """
    b, c, h, w = heatmap_logits.shape
    if regression.shape != (b, CODE_SIZE, h, w):
        raise ValueError(f"decode: regression {tuple(regression.shape)} does not match heatmap "
                         f"{tuple(heatmap_logits.shape)} with {CODE_SIZE} code channels")
    heat = heatmap_logits.float().sigmoid()
    k = min(int(max_num), c * h * w)
    flat = rearrange(heat, "b c y x -> b (c y x)")  # flat index cls * Y*X + y * X + x
    scores, flat_idx = flat.topk(k, dim=1)  # both (B, K), best first
    classes = flat_idx // (h * w)
    cell = flat_idx % (h * w)  # flat y * X + x
    code = gather_cells(regression.float(), cell)  # (B, K, 8)
    u = (cell % w).float() + code[..., 0]
    v = (cell // w).float() + code[..., 1]
    xy = cells_to_metres(torch.stack([u, v], dim=-1), grid)  # (B, K, 2)
    boxes = torch.cat([xy, code[..., 2:3], code[..., 3:6].exp(), torch.atan2(code[..., 6:7], code[..., 7:8])],
                      dim=-1)  # (B, K, 7)
    keep = scores > score_threshold
    if post_center_range is not None:
        lo = boxes.new_tensor(list(post_center_range[:3]))
        hi = boxes.new_tensor(list(post_center_range[3:]))
        keep &= ((boxes[..., :3] >= lo) & (boxes[..., :3] <= hi)).all(dim=-1)
    return [DecodedTask(boxes[i][keep[i]], scores[i][keep[i]], classes[i][keep[i]]) for i in range(b)]
