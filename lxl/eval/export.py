"""KITTI prediction files (the official submission format) from radar-frame boxes; used by every evaluation.

One file per frame, named ``{:05d}.txt`` (VoD) / ``{:06d}.txt`` (TJ4DRadSet), written even when empty (the
official VoD tool evaluates exactly the frames that have a file). Each line::

    class -1 -1 alpha x1 y1 x2 y2 h w l x y z rotation_y score

with ``alpha = rotation_y - atan2(x, z)`` (wrapped to [-pi, pi)), the 2-D box the min/max of the 8 projected
corners clipped to the image, and the camera-frame bottom-centre location, as LXL's ``bbox2result_kitti``
writes them. :func:`predictions_to_labels` gives the same numbers in memory (rounded exactly as the file
holds them), so evaluating in memory and from the written files agree bit for bit.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lxl.data.kitti import KittiLabels, format_label_line
from lxl.geometry import boxes_to_image_2d, observation_angle, radar_to_camera_boxes

# LXL's point-cloud ranges (x_min, y_min, z_min, x_max, y_max, z_max), radar frame.
VOD_PCD_RANGE = (0.0, -25.6, -3.0, 51.2, 25.6, 2.0)
TJ4D_PCD_RANGE = (0.0, -39.68, -4.0, 69.12, 39.68, 2.0)
ID_DIGITS = {"vod": 5, "tj4d": 6}
# Decimals written per field (those of lxl.data.kitti.format_label_line).
_DEC = {"alpha": 6, "bbox": 4, "dims": 6, "loc": 6, "ry": 6, "score": 6}


def frame_filename(frame_id: str | int, dataset: str = "vod") -> str:
    """``"00042.txt"`` (vod) / ``"000042.txt"`` (tj4d) for an integer-like frame id."""
    try:
        digits = ID_DIGITS[dataset]
    except KeyError:
        raise ValueError(f"unknown dataset {dataset!r}; expected one of {sorted(ID_DIGITS)}") from None
    try:
        n = int(frame_id)
    except ValueError:
        raise ValueError(f"frame id must be an integer (zero-padded on disk), got {frame_id!r}") from None
    return f"{n:0{digits}d}.txt"


def valid_box_mask(
    boxes: np.ndarray,
    img_T_cam: np.ndarray,
    cam_T_radar: np.ndarray,
    image_size: tuple[int, int],
    pcd_range: Sequence[float] = VOD_PCD_RANGE,
    center: str = "bottom",
) -> np.ndarray:
    """LXL's ``convert_valid_bboxes`` filter.

    A box is kept when its centre lies strictly inside ``pcd_range`` and its *unclipped* projected 2-D box
    overlaps the image (``x1 < W, y1 < H, x2 > 0, y2 > 0``).

    Args:
        boxes: (K, 7) radar boxes ``(x, y, z_centre, l, w, h, yaw)``.
        img_T_cam: (3, 4). cam_T_radar: (4, 4). image_size: ``(W, H)``.
        pcd_range: ``(x_min, y_min, z_min, x_max, y_max, z_max)``.
        center: ``"bottom"`` tests the bottom centre, which is what LXL's ``box_preds.center`` is (mmdet3d's
            ``center`` property returns ``bottom_center``); ``"gravity"`` tests the box centre.

    Returns:
        (K,) bool.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)  # (K, 7)
    if center not in ("bottom", "gravity"):
        raise ValueError(f"center must be 'bottom' or 'gravity', got {center!r}")
    c = boxes[:, :3].copy()
    if center == "bottom":
        c[:, 2] -= boxes[:, 5] / 2.0
    lo, hi = np.asarray(pcd_range[:3], float), np.asarray(pcd_range[3:], float)
    in_range = np.all((c > lo) & (c < hi), axis=1)
    w, h = image_size
    bb = boxes_to_image_2d(boxes, img_T_cam, cam_T_radar, None)  # (K, 4) unclipped
    in_image = (bb[:, 0] < w) & (bb[:, 1] < h) & (bb[:, 2] > 0) & (bb[:, 3] > 0)
    return in_range & in_image


@dataclass(frozen=True)
class FramePredictions:
    """The detections of one frame, radar frame, with the calibration needed to write them.

    Attributes:
        boxes: (K, 7) radar boxes ``(x, y, z_centre, l, w, h, yaw)``.
        scores: (K,). names: (K,) class names as they should appear in the file.
        img_T_cam: (3, 4). cam_T_radar: (4, 4). image_size: ``(W, H)``, or None to leave 2-D boxes unclipped.
    """

    boxes: np.ndarray
    scores: np.ndarray
    names: Sequence[str]
    img_T_cam: np.ndarray
    cam_T_radar: np.ndarray
    image_size: tuple[int, int] | None


def _fields(p: FramePredictions, valid_only: bool, pcd_range, center: str) -> dict[str, np.ndarray]:
    """The file's columns as arrays (not yet rounded)."""
    boxes = np.asarray(p.boxes, dtype=np.float64).reshape(-1, 7)  # (K, 7)
    scores = np.asarray(p.scores, dtype=np.float64).reshape(-1)  # (K,)
    names = list(p.names)
    if not (len(boxes) == len(scores) == len(names)):
        raise ValueError(f"boxes ({len(boxes)}), scores ({len(scores)}) and names ({len(names)}) differ in length")
    if valid_only and len(boxes):
        if p.image_size is None:
            raise ValueError("valid_only needs the image size")
        keep = valid_box_mask(boxes, p.img_T_cam, p.cam_T_radar, p.image_size, pcd_range, center)
        boxes, scores, names = boxes[keep], scores[keep], [n for n, k in zip(names, keep) if k]
    loc, dims_hwl, ry = radar_to_camera_boxes(boxes, p.cam_T_radar)
    return {
        "names": np.asarray(names, dtype=object),
        "alpha": observation_angle(loc, ry),
        "bbox": boxes_to_image_2d(boxes, p.img_T_cam, p.cam_T_radar, p.image_size),
        "dims": dims_hwl,
        "loc": loc,
        "ry": ry,
        "score": scores,
    }


def _as_written(v: np.ndarray, decimals: int) -> np.ndarray:
    """The values a file holds after ``'{:.Nf}'`` formatting and ``float()`` parsing, same shape."""
    flat = np.asarray(v, dtype=np.float64).reshape(-1)  # format element-wise, then restore the shape
    fmt = f"{{:.{decimals}f}}".format
    return np.asarray([float(fmt(x)) for x in flat.tolist()], dtype=np.float64).reshape(np.shape(v))  # back


def prediction_lines(
    pred: FramePredictions, valid_only: bool = False, pcd_range: Sequence[float] = VOD_PCD_RANGE,
    center: str = "bottom",
) -> list[str]:
    """The KITTI lines (no newlines) of one frame's detections, in input order."""
    f = _fields(pred, valid_only, pcd_range, center)
    return [
        format_label_line(f["names"][i], -1, -1, f["alpha"][i], f["bbox"][i], f["dims"][i], f["loc"][i], f["ry"][i],
                          f["score"][i])
        for i in range(len(f["score"]))
    ]


def predictions_to_labels(
    pred: FramePredictions, valid_only: bool = False, pcd_range: Sequence[float] = VOD_PCD_RANGE,
    center: str = "bottom",
) -> KittiLabels:
    """In-memory :class:`~lxl.data.kitti.KittiLabels` equal to parsing the file :func:`write_predictions`
    writes (every value rounded as written), for evaluation without touching disk."""
    f = _fields(pred, valid_only, pcd_range, center)
    k = len(f["score"])
    if k == 0:
        return KittiLabels.empty(with_score=True)
    return KittiLabels(
        names=tuple(str(n) for n in f["names"]),
        truncated=np.full(k, -1.0),
        occluded=np.full(k, -1, np.int64),
        alpha=_as_written(f["alpha"], _DEC["alpha"]),
        bbox=_as_written(f["bbox"], _DEC["bbox"]),
        dims_hwl=_as_written(f["dims"], _DEC["dims"]),
        location=_as_written(f["loc"], _DEC["loc"]),
        rotation_y=_as_written(f["ry"], _DEC["ry"]),
        score=_as_written(f["score"], _DEC["score"]),
        lines=np.arange(1, k + 1, dtype=np.int64),
    )


def write_predictions(
    out_dir: str | Path,
    frame_id: str | int,
    pred: FramePredictions,
    dataset: str = "vod",
    valid_only: bool = False,
    pcd_range: Sequence[float] | None = None,
    center: str = "bottom",
) -> Path:
    """Write one frame's prediction file (empty when there are no detections); returns its path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = pcd_range if pcd_range is not None else (VOD_PCD_RANGE if dataset == "vod" else TJ4D_PCD_RANGE)
    path = out_dir / frame_filename(frame_id, dataset)
    lines = prediction_lines(pred, valid_only, rng, center)
    path.write_text("".join(line + "\n" for line in lines))
    return path


def export_predictions(
    out_dir: str | Path,
    predictions: Mapping[str, FramePredictions],
    dataset: str = "vod",
    frame_ids: Iterable[str | int] | None = None,
    valid_only: bool = False,
    pcd_range: Sequence[float] | None = None,
    center: str = "bottom",
) -> list[Path]:
    """Write every frame's file; frames in ``frame_ids`` without an entry get an empty file.

    Args:
        out_dir: the prediction folder (created).
        predictions: frame id -> :class:`FramePredictions`.
        dataset: ``"vod"`` (5-digit names) or ``"tj4d"`` (6 digits).
        frame_ids: every frame of the split (so that frames without detections still get their empty file);
            default the keys of ``predictions``.
        valid_only: apply LXL's :func:`valid_box_mask` first (``pcd_range`` defaults to LXL's range of the
            dataset).

    Returns:
        The written paths, in ``frame_ids`` order.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ids = list(frame_ids) if frame_ids is not None else list(predictions)
    paths = []
    for fid in ids:
        p = predictions.get(fid)
        if p is None:
            p = predictions.get(str(fid))
        if p is None:
            path = out_dir / frame_filename(fid, dataset)
            path.write_text("")
        else:
            path = write_predictions(out_dir, fid, p, dataset, valid_only, pcd_range, center)
        paths.append(path)
    return paths

