"""KITTI prediction files (the official submission format) from radar-frame boxes; used by every evaluation.

One file per frame, named ``{:05d}.txt`` (VoD) / ``{:06d}.txt`` (TJ4DRadSet), written even when empty (the
official VoD tool evaluates exactly the frames that have a file). Each line::

    class -1 -1 alpha x1 y1 x2 y2 h w l x y z rotation_y score

with ``alpha = rotation_y - atan2(x, z)`` (wrapped to [-pi, pi)), the 2-D box the min/max of the 8 projected
corners clipped to the image, and the camera-frame bottom-centre location, as LXL's ``bbox2result_kitti``
writes them. :func:`predictions_to_labels` gives the same numbers in memory (rounded exactly as the file
holds them), so evaluating in memory and from the written files agree bit for bit.

LXL's prediction filter (``convert_valid_bboxes``) is :func:`valid_box_mask` on arrays and
:func:`filter_valid_predictions` on a :class:`FramePredictions`. The corners are projected as mmdet3d's
``points_cam2img`` does: divided by their depth whatever its sign (a corner behind the camera is mirrored,
not pushed to infinity), for the filter and for the written 2-D box alike.

:mod:`lxl.geometry` (which imports torch) is imported inside the functions that need it, so that importing
:mod:`lxl.eval` stays torch-free.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lxl.data.kitti import KittiLabels, format_label_line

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


def image_boxes_unclipped(boxes: np.ndarray, img_T_cam: np.ndarray, cam_T_radar: np.ndarray) -> np.ndarray:
    """LXL's 2-D boxes before clipping: min/max of the 8 corners projected as mmdet3d's ``points_cam2img``.

    Each corner ``p`` (radar frame) goes to ``uvw = img_T_cam @ cam_T_radar @ [p, 1]`` and ``uv = uvw[:2] /
    uvw[2]`` with the depth ``uvw[2]`` as it is, negative included (only an exactly zero depth is replaced by
    1e-5 so that the result stays finite).

    Args:
        boxes: (K, 7) radar boxes ``(x, y, z_centre, l, w, h, yaw)``.
        img_T_cam: (3, 4). cam_T_radar: (4, 4).

    Returns:
        (K, 4) float64 ``x1 y1 x2 y2``.
    """
    from lxl.geometry import box_corners

    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)  # (K, 7)
    if not len(boxes):
        return np.zeros((0, 4))
    img_T_radar = np.asarray(img_T_cam, np.float64) @ np.asarray(cam_T_radar, np.float64)  # (3, 4)
    corners = box_corners(boxes)  # (K, 8, 3)
    uvw = corners @ img_T_radar[:, :3].T + img_T_radar[:, 3]  # (K, 8, 3)
    depth = uvw[..., 2:3]
    uv = uvw[..., :2] / np.where(depth == 0, 1e-5, depth)  # (K, 8, 2)
    return np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=-1)


def valid_box_mask(
    boxes: np.ndarray,
    img_T_cam: np.ndarray,
    cam_T_radar: np.ndarray,
    image_size: tuple[int, int],
    pcd_range: Sequence[float] = VOD_PCD_RANGE,
    center: str = "bottom",
) -> np.ndarray:
    """LXL's ``convert_valid_bboxes`` filter (applied by LXL's authors before the official evaluation).

    A box is kept when both hold:

    * its centre (radar frame) lies strictly inside ``pcd_range``: ``x_min < x < x_max`` and likewise for y
      and z;
    * its *unclipped* projected 2-D box (:func:`image_boxes_unclipped`) overlaps the image:
      ``x1 < W and y1 < H and x2 > 0 and y2 > 0``.

    Args:
        boxes: (K, 7) radar boxes ``(x, y, z_centre, l, w, h, yaw)``.
        img_T_cam: (3, 4). cam_T_radar: (4, 4). image_size: ``(W, H)`` of the image the labels refer to.
        pcd_range: ``(x_min, y_min, z_min, x_max, y_max, z_max)``; LXL's are :data:`VOD_PCD_RANGE` and
            :data:`TJ4D_PCD_RANGE` (its config's ``point_cloud_range``).
        center: ``"bottom"`` tests the bottom centre ``z_centre - h / 2``, which is what LXL's
            ``box_preds.center`` is (mmdet3d's ``center`` property returns ``bottom_center``); ``"gravity"``
            tests the box centre.

    Returns:
        (K,) bool.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)  # (K, 7)
    if center not in ("bottom", "gravity"):
        raise ValueError(f"center must be 'bottom' or 'gravity', got {center!r}")
    if len(pcd_range) != 6:
        raise ValueError(f"pcd_range must be (x_min, y_min, z_min, x_max, y_max, z_max), got {pcd_range!r}")
    c = boxes[:, :3].copy()
    if center == "bottom":
        c[:, 2] -= boxes[:, 5] / 2.0
    lo, hi = np.asarray(pcd_range[:3], float), np.asarray(pcd_range[3:], float)
    in_range = np.all((c > lo) & (c < hi), axis=1)
    w, h = image_size
    bb = image_boxes_unclipped(boxes, img_T_cam, cam_T_radar)  # (K, 4)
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


def filter_valid_predictions(
    pred: FramePredictions, pcd_range: Sequence[float] = VOD_PCD_RANGE, center: str = "bottom"
) -> FramePredictions:
    """The detections of one frame that LXL's ``convert_valid_bboxes`` keeps (:func:`valid_box_mask`), in
    input order; boxes, scores and names filtered together, calibration unchanged.

    Raises:
        ValueError: detections but no ``image_size`` (the filter needs it), or mismatched lengths.
    """
    boxes = np.asarray(pred.boxes, dtype=np.float64).reshape(-1, 7)  # (K, 7)
    scores = np.asarray(pred.scores, dtype=np.float64).reshape(-1)  # (K,)
    names = list(pred.names)
    if not (len(boxes) == len(scores) == len(names)):
        raise ValueError(f"boxes ({len(boxes)}), scores ({len(scores)}) and names ({len(names)}) differ in length")
    if not len(boxes):
        return pred
    if pred.image_size is None:
        raise ValueError("LXL's prediction filter needs the image size (FramePredictions.image_size is None)")
    keep = valid_box_mask(boxes, pred.img_T_cam, pred.cam_T_radar, pred.image_size, pcd_range, center)
    return dataclasses.replace(pred, boxes=boxes[keep], scores=scores[keep],
                               names=[n for n, k in zip(names, keep) if k])


def _fields(p: FramePredictions, valid_only: bool, pcd_range, center: str) -> dict[str, np.ndarray]:
    """The file's columns as arrays (not yet rounded)."""
    boxes = np.asarray(p.boxes, dtype=np.float64).reshape(-1, 7)  # (K, 7)
    scores = np.asarray(p.scores, dtype=np.float64).reshape(-1)  # (K,)
    names = list(p.names)
    if not (len(boxes) == len(scores) == len(names)):
        raise ValueError(f"boxes ({len(boxes)}), scores ({len(scores)}) and names ({len(names)}) differ in length")
    if valid_only and len(boxes):
        p = filter_valid_predictions(p, pcd_range, center)
        boxes, scores, names = p.boxes, p.scores, list(p.names)
    from lxl.geometry import observation_angle, radar_to_camera_boxes  # torch: only when exporting

    loc, dims_hwl, ry = radar_to_camera_boxes(boxes, p.cam_T_radar)
    bbox = image_boxes_unclipped(boxes, p.img_T_cam, p.cam_T_radar)  # (K, 4)
    if p.image_size is not None:  # clipped to [0, W] x [0, H] as bbox2result_kitti does
        w, h = p.image_size
        bbox[:, [0, 2]] = np.clip(bbox[:, [0, 2]], 0, w)
        bbox[:, [1, 3]] = np.clip(bbox[:, [1, 3]], 0, h)
    return {
        "names": np.asarray(names, dtype=object),
        "alpha": observation_angle(loc, ry),
        "bbox": bbox,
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

