"""Sample -> Sample transforms used for training and evaluation.

Each transform is a callable ``t(sample, rng) -> sample``; ``rng`` is a ``numpy.random.Generator`` that only
the random ones use, so that a data pipeline is reproducible from (seed, epoch, index).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from lxl.geometry import FLIP_Y, flip_boxes_y, project_to_image
from lxl.types import Sample


class Compose:
    """Apply transforms in order."""

    def __init__(self, transforms: Sequence) -> None:
        self.transforms = list(transforms)

    def __call__(self, sample: Sample, rng: np.random.Generator | None = None) -> Sample:
        for t in self.transforms:
            sample = t(sample, rng)
        return sample

    def __repr__(self) -> str:
        return f"Compose({self.transforms})"


@dataclass(frozen=True)
class PointRangeFilter:
    """Keep points strictly inside the point-cloud range and boxes whose BEV centre is strictly inside it.

    ``pcr = (x_min, y_min, z_min, x_max, y_max, z_max)`` in the radar frame (mmdet3d ``PointsRangeFilter`` +
    ``ObjectRangeFilter`` semantics).
    """

    pcr: tuple[float, float, float, float, float, float]

    def __call__(self, s: Sample, rng=None) -> Sample:
        lo, hi = np.asarray(self.pcr[:3]), np.asarray(self.pcr[3:])
        p = s.points[:, :3]
        keep_p = np.all((p > lo) & (p < hi), axis=1)
        b = s.boxes[:, :2]
        keep_b = np.all((b > lo[:2]) & (b < hi[:2]), axis=1)
        return s.replace(points=s.points[keep_p], boxes=s.boxes[keep_b],
                         names=tuple(n for n, k in zip(s.names, keep_b) if k))


def in_image(uv: np.ndarray, depth: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """(N,) bool: in front of the camera and inside ``[0, W) x [0, H)``."""
    w, h = image_size
    return (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)


@dataclass(frozen=True)
class FieldOfViewFilter:
    """Drop radar points, and GT boxes whose centre, that do not project into the image (as the paper does)."""

    def __call__(self, s: Sample, rng=None) -> Sample:
        uv, d = project_to_image(s.points[:, :3], s.img_T_cam, s.cam_T_radar)
        keep_p = in_image(uv, d, s.image_size)
        uvb, db = project_to_image(s.boxes[:, :3], s.img_T_cam, s.cam_T_radar)
        keep_b = in_image(uvb, db, s.image_size)
        return s.replace(points=s.points[keep_p], boxes=s.boxes[keep_b],
                         names=tuple(n for n, k in zip(s.names, keep_b) if k))


@dataclass(frozen=True)
class ClassFilter:
    """Keep only the boxes of the given classes (training targets; evaluation reads the full label files)."""

    classes: tuple[str, ...]

    def __call__(self, s: Sample, rng=None) -> Sample:
        keep = np.array([n in self.classes for n in s.names], dtype=bool)
        return s.replace(boxes=s.boxes[keep], names=tuple(n for n, k in zip(s.names, keep) if k))


@dataclass(frozen=True)
class NormalizeFeatures:
    """``p_m = (p_m - mean_m) / std_m`` for every feature named in ``mean``/``std`` (paper eq. in Training
    Details); x, y, z and time are never normalised."""

    mean: dict[str, float]
    std: dict[str, float]
    skip: tuple[str, ...] = ("x", "y", "z", "time")

    def __call__(self, s: Sample, rng=None) -> Sample:
        pts = s.points.copy()
        for i, name in enumerate(s.point_features):
            if name in self.skip or name not in self.mean:
                continue
            pts[:, i] = (pts[:, i] - self.mean[name]) / self.std[name]
        return s.replace(points=pts)


# Point features that change sign when the radar frame is mirrored across its x-z plane (y -> -y).
_Y_ODD_FEATURES = ("y", "alpha")


@dataclass(frozen=True)
class RandomFlipY:
    """Mirror the scene across the x axis (y -> -y) with probability ``p``.

    Points (y and the TJ4D azimuth ``alpha``), boxes (y, yaw) and the calibration flip together: the new
    ``cam_T_radar = cam_T_radar @ FLIP_Y``, so every flipped point still projects onto the same pixel and the
    image stays as it is (the mmdet3d ``RandomFlip3D(sync_2d=False)`` behaviour, made geometrically exact). The
    camera does not move, so a depth map (``Sample.depth_map``: camera depth per image block) stays as it is too.
    """

    p: float = 0.5

    def __call__(self, s: Sample, rng: np.random.Generator | None = None) -> Sample:
        if rng is None or rng.random() >= self.p:
            return s
        pts = s.points.copy()
        for name in _Y_ODD_FEATURES:
            if name in s.point_features:
                i = s.point_features.index(name)
                pts[:, i] = -pts[:, i]
        return s.replace(points=pts, boxes=flip_boxes_y(s.boxes), cam_T_radar=s.cam_T_radar @ FLIP_Y)


@dataclass(frozen=True)
class ResizeImage:
    """Resize the image by ``scale`` (or to ``size = (W, H)``) and scale the intrinsics to match.

    A depth map (``Sample.depth_map``) is left as it is: its pixel (i, j) stands for the image block
    ``[j W / W', (j + 1) W / W') x [i H / H', (i + 1) H / H')`` at any image size (W, H), which a resize of the
    whole image maps onto the same content (``Batch.depth_maps``; after the resize W / W' need not be an integer).
    """

    scale: float | None = None
    size: tuple[int, int] | None = None

    def __call__(self, s: Sample, rng=None) -> Sample:
        w, h = s.image_size
        nw, nh = (int(round(w * self.scale)), int(round(h * self.scale))) if self.size is None else self.size
        if (nw, nh) == (w, h):
            return s
        k = s.img_T_cam.copy()
        k[0] *= nw / w
        k[1] *= nh / h
        img = None if s.image is None else cv2.resize(s.image, (nw, nh), interpolation=cv2.INTER_AREA)
        return s.replace(image=img, image_size=(nw, nh), img_T_cam=k)


@dataclass(frozen=True)
class SelectFeatures:
    """Keep the named point features, in this order (TJ4DRadSet's loader uses x, y, z, V_r, Power)."""

    features: tuple[str, ...]

    def __call__(self, s: Sample, rng=None) -> Sample:
        if tuple(self.features) == s.point_features:
            return s
        missing = [f for f in self.features if f not in s.point_features]
        if missing:
            raise KeyError(f"frame {s.frame_id}: point features {missing} not in {list(s.point_features)}")
        idx = [s.point_features.index(f) for f in self.features]
        return s.replace(points=np.ascontiguousarray(s.points[:, idx]), point_features=tuple(self.features))
