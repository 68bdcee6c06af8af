"""Inference and official evaluation of a detector over a split (used by training, lxl-eval and tests)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from lxl.data.kitti import parse_label_file
from lxl.data.readers import KittiLayoutDataset, read_image_size
from lxl.eval import evaluate_labels
from lxl.eval import metric_names as mn
from lxl.eval.export import (
    FramePredictions,
    export_predictions,
    filter_valid_predictions,
    predictions_to_labels,
)
from lxl.model import Detector
from lxl.types import Batch


def frame_predictions(reader: KittiLayoutDataset, batch: Batch, dets) -> dict[str, FramePredictions]:
    """Detections of a batch with each frame's ORIGINAL calibration and image size (as on disk), so that the
    exported 2-D boxes live in the label files' pixel frame even when the model saw a resized image."""
    out = {}
    for fid, d in zip(batch.frame_ids, dets):
        calib = reader.read_calib(fid)
        size = read_image_size(reader.image_path(fid)) or reader.fallback_image_size
        out[fid] = FramePredictions(
            boxes=d.boxes.detach().float().cpu().numpy().astype(np.float64),
            scores=d.scores.detach().float().cpu().numpy().astype(np.float64),
            names=d.names, img_T_cam=calib.img_T_cam, cam_T_radar=calib.cam_T_radar, image_size=size,
        )
    return out


@torch.no_grad()
def predict_split(model: Detector, loader: Iterable[Batch], reader: KittiLayoutDataset, device="cpu",
                  progress: bool = True, autocast_dtype: torch.dtype | None = None) -> dict[str, FramePredictions]:
    """Run ``model.predict`` over a loader; frame id -> predictions."""
    model.eval()
    preds: dict[str, FramePredictions] = {}
    dev = torch.device(device)
    for batch in tqdm(loader, desc="predict", unit="batch", disable=not progress, leave=False):
        batch = batch.to(dev)
        with torch.autocast(dev.type, dtype=autocast_dtype, enabled=autocast_dtype is not None):
            dets = model.predict(batch)
        preds.update(frame_predictions(reader, batch, dets))
    return preds


def ground_truth(reader: KittiLayoutDataset, frame_ids: Iterable[str]):
    """The full label files (every class) of the frames, as the official evaluation reads them."""
    return {fid: parse_label_file(reader.label_path(fid)) for fid in frame_ids}


def evaluate_predictions(
    preds: dict[str, FramePredictions],
    reader: KittiLayoutDataset,
    protocol: str | None = None,
    distance_bins=None,
    tag_key: str | None = None,
    out_dir: str | Path | None = None,
    valid_box_range: Sequence[float] | None = None,
    exact_iou: bool = False,
) -> dict:
    """Official metrics of ``preds`` against the reader's label files (optionally writing the KITTI files).

    Args:
        protocol: ``vod`` or ``tj4d`` (default: the reader's dataset).
        distance_bins / tag_key: breakdown regions (see ``lxl.eval.evaluate``); tags come from the reader.
        out_dir: if given, one prediction file per frame is written there (empty files included).
        valid_box_range: the point-cloud range ``(x0, y0, z0, x1, y1, z1)`` of LXL's prediction filter
            (``lxl.eval.export.valid_box_mask``: centre inside the range, projected box overlapping the image),
            applied before the files are written and evaluated; None keeps every prediction.
        exact_iou: also report AP with the exact rotated IoU, beside the official numbers.
    """
    protocol = protocol or reader.spec.name
    ids = list(reader.frame_ids)
    for fid in ids:  # frames without detections still count
        preds.setdefault(fid, FramePredictions(np.zeros((0, 7)), np.zeros(0), [], np.eye(3, 4), np.eye(4), None))
    if valid_box_range is not None:
        preds = {fid: filter_valid_predictions(p, valid_box_range) for fid, p in preds.items()}
    if out_dir is not None:
        export_predictions(out_dir, preds, dataset=reader.spec.name, frame_ids=ids)
    labels = {fid: predictions_to_labels(p) for fid, p in preds.items()}
    tags = None
    if tag_key is not None:
        from lxl.data.readers import read_tags

        tags = {fid: read_tags(reader.tags_path(fid)) for fid in ids}
    return evaluate_labels(ground_truth(reader, ids), labels, protocol=protocol, distance_bins=distance_bins,
                           tags=tags, tag_key=tag_key, iou=mn.IOU_EXACT if exact_iou else mn.IOU_OFFICIAL)
