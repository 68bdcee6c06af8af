"""Test-input factories and the plugin contract, shared by lxl's tests and third-party plugin authors.

* :func:`make_batch` — a random but valid :class:`~lxl.types.Batch` for a config: radar points inside the
  point-cloud range, an image of the configured size, the dataset's real calibration scaled to it, and GT
  boxes of the configured classes inside the camera view.
"""

from __future__ import annotations

import numpy as np
from omegaconf import DictConfig

from lxl.data.synthetic import BICYCLE, CLASSES, SynthConfig
from lxl.data.torch_data import Collate
from lxl.geometry import project_to_image
from lxl.types import Batch, Sample


def config_image_size(cfg: DictConfig) -> tuple[int, int]:
    """(W, H) of the images the model sees for ``cfg`` (on-disk size times ``dataset.image_scale``)."""
    w, h = cfg.dataset.image_size
    s = float(cfg.dataset.get("image_scale", 1.0))
    return int(round(w * s)), int(round(h * s))


def make_sample(cfg: DictConfig, rng: np.random.Generator, num_points: int = 300, num_boxes: int = 4,
                frame_id: str = "00000") -> Sample:
    """One random valid frame for ``cfg`` (features named as ``cfg.dataset.features``)."""
    kind = cfg.dataset.kind
    w, h = config_image_size(cfg)
    img_T_cam, cam_T_radar = SynthConfig(format=kind, image_size=(w, h)).calibration()
    x0, y0, z0, x1, y1, z1 = cfg.grid.pcr
    feats = tuple(cfg.dataset.features)
    pts = np.zeros((num_points, len(feats)), np.float32)
    pts[:, 0] = rng.uniform(x0 + 0.5, x1 - 0.5, num_points)
    pts[:, 1] = rng.uniform(-0.6, 0.6, num_points) * pts[:, 0]
    pts[:, 1] = np.clip(pts[:, 1], y0 + 0.1, y1 - 0.1)
    pts[:, 2] = rng.uniform(z0 + 0.1, z1 - 0.1, num_points)
    for i, name in enumerate(feats[3:], start=3):
        pts[:, i] = -rng.integers(0, 5, num_points) if name == "time" else rng.normal(0, 1, num_points)
    classes = tuple(cfg.dataset.classes)
    names, boxes = [], []
    ground = z0 + 2.6 if kind == "vod" else z0 + 2.2
    while len(boxes) < num_boxes:
        name = classes[len(boxes) % len(classes)]  # every class appears once num_boxes >= len(classes)
        model = CLASSES.get(name, BICYCLE)
        l, wd, ht = np.maximum(rng.normal(model.lwh_mean, model.lwh_std), 0.3)
        x = rng.uniform(x0 + 4.0, min(x1 - 2.0, 45.0))
        y = rng.uniform(-0.4, 0.4) * x
        box = np.array([x, y, ground + ht / 2, l, wd, ht, rng.uniform(-np.pi, np.pi)])
        uv, d = project_to_image(box[None, :3], img_T_cam, cam_T_radar)
        if d[0] > 0 and 0 <= uv[0, 0] < w and 0 <= uv[0, 1] < h:
            names.append(name)
            boxes.append(box)
    image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    return Sample(
        frame_id=frame_id, dataset=kind, points=pts, point_features=feats, image=image, image_size=(w, h),
        cam_T_radar=cam_T_radar, img_T_cam=img_T_cam, boxes=np.asarray(boxes).reshape(-1, 7), names=tuple(names),
        tags={"lighting": "standard"},
    )


def make_batch(cfg: DictConfig, batch_size: int = 1, seed: int = 0, num_points: int = 300,
               num_boxes: int = 4) -> Batch:
    """A random but valid batch for ``cfg``, collated exactly as the data pipeline collates real frames."""
    rng = np.random.default_rng(seed)
    samples = [make_sample(cfg, rng, num_points, num_boxes, frame_id=str(i).zfill(5)) for i in range(batch_size)]
    with_images = "camera" in cfg.model.modalities
    return Collate(tuple(cfg.dataset.classes), with_images=with_images)(samples)


__all__ = ["config_image_size", "make_batch", "make_sample"]
