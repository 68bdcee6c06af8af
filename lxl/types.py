"""Typed records that flow through lxl (no string-keyed dict bus).

Letters used in shapes: B batch, P points, F point features, K boxes, H W image height/width.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import torch


@dataclass(frozen=True)
class Sample:
    """One frame as read from disk (numpy, radar frame).

    Attributes:
        frame_id: the id as written in the split file, zero-padded (``"00549"``, ``"070070"``).
        dataset: ``"vod"`` or ``"tj4d"``.
        points: (P, F) float32 radar points; ``point_features`` names the F columns.
        point_features: column names, e.g. ``("x", "y", "z", "rcs", "v_r", "v_r_comp", "time")``.
        image: (H, W, 3) uint8 BGR, or None in radar-only mode (``images=False``).
        image_size: ``(W, H)`` of the camera image (read from the image header when the image exists).
        cam_T_radar: (4, 4) float64 radar -> camera.
        img_T_cam: (3, 4) float64 camera -> homogeneous pixels (``P2``).
        boxes: (K, 7) float64 radar-frame boxes ``(x, y, z_centre, l, w, h, yaw)``.
        names: (K,) the label's class names, all of them (no filtering).
        tags: free-form per-frame tags (e.g. ``{"lighting": "dark"}``) from an optional tag file.
    """

    frame_id: str
    dataset: str
    points: np.ndarray
    point_features: tuple[str, ...]
    image: np.ndarray | None
    image_size: tuple[int, int]
    cam_T_radar: np.ndarray
    img_T_cam: np.ndarray
    boxes: np.ndarray
    names: tuple[str, ...]
    tags: Mapping[str, str] = field(default_factory=dict)

    def replace(self, **changes) -> Sample:
        """A copy with some fields changed (samples are immutable)."""
        return dataclasses.replace(self, **changes)

    def feature(self, name: str) -> np.ndarray:
        """(P,) the named point feature column."""
        try:
            return self.points[:, self.point_features.index(name)]
        except ValueError:
            raise KeyError(f"point feature {name!r} not in {self.point_features}") from None

    @property
    def img_T_radar(self) -> np.ndarray:
        """(3, 4) radar -> homogeneous pixels."""
        return self.img_T_cam @ self.cam_T_radar


@dataclass
class Batch:
    """A collated training/evaluation batch (torch, radar frame). N = cameras (1 for VoD and TJ4D).

    Attributes:
        frame_ids: (B,) frame ids.
        points: (B, P, F) float32 radar points, zero-padded; ``points_mask`` (B, P) marks the real ones.
        point_features: names of the F columns.
        images: (B, N, 3, H, W) uint8 BGR images padded to a multiple of 32, or None (radar-only); the model
            normalises them (``lxl.data.torch_data.normalize_images``).
        image_sizes: (B, 2) int64 ``(W, H)`` of each image before padding.
        cam_T_radar: (B, N, 4, 4) float32.  img_T_cam: (B, N, 3, 4) float32.
        gt_boxes: (B, K, 7) float32 radar boxes, zero-padded; ``gt_labels`` (B, K) int64 class indices into
            ``class_names`` (-1 = padding); ``gt_mask`` (B, K) bool.
        class_names: the detected classes, in label-index order.
        tags: (B,) per-frame tags.
    """

    frame_ids: tuple[str, ...]
    points: torch.Tensor
    points_mask: torch.Tensor
    point_features: tuple[str, ...]
    images: torch.Tensor | None
    image_sizes: torch.Tensor
    cam_T_radar: torch.Tensor
    img_T_cam: torch.Tensor
    gt_boxes: torch.Tensor
    gt_labels: torch.Tensor
    gt_mask: torch.Tensor
    class_names: tuple[str, ...]
    tags: tuple[Mapping[str, str], ...] = ()

    @property
    def batch_size(self) -> int:
        return self.points.shape[0]

    @property
    def img_T_radar(self) -> torch.Tensor:
        """(B, N, 4, 4) homogeneous radar -> [u*d, v*d, d, 1] (LXL's ``radar2img``)."""
        k = torch.zeros(*self.img_T_cam.shape[:-2], 4, 4, dtype=self.img_T_cam.dtype,
                        device=self.img_T_cam.device)
        k[..., :3, :] = self.img_T_cam
        k[..., 3, 3] = 1.0
        return k @ self.cam_T_radar

    def to(self, device: torch.device | str, non_blocking: bool = False) -> Batch:
        """A copy with every tensor on ``device``."""
        changes = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, torch.Tensor):
                changes[f.name] = v.to(device, non_blocking=non_blocking)
        return dataclasses.replace(self, **changes)

    def boxes_of(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        """GT of frame ``i``: boxes (K_i, 7), labels (K_i,)."""
        m = self.gt_mask[i]
        return self.gt_boxes[i][m], self.gt_labels[i][m]


@dataclass
class Detections:
    """Detections of one frame, radar frame.

    Attributes:
        boxes: (N, 7) ``(x, y, z_centre, l, w, h, yaw)``.
        scores: (N,) in [0, 1].
        labels: (N,) int64 indices into ``class_names``.
        class_names: the detector's classes.
    """

    boxes: torch.Tensor
    scores: torch.Tensor
    labels: torch.Tensor
    class_names: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.boxes.shape[0])

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.class_names[i] for i in self.labels.tolist())
