"""Python entry points: evaluate label folders (:func:`evaluate`) or in-memory labels (:func:`evaluate_labels`).

Both return the same dict (layout in :mod:`lxl.eval.metric_names`): one entry per region with the AP (percent)
of every evaluated class and metric and their mean, plus a ``meta`` entry. The frames evaluated are the
prediction files (as the official VoD tool does); ground-truth frames without a prediction are reported
with a :class:`MissingPredictionsWarning` (an error with ``strict=True``), their numbers kept official.
Given ``frames`` (a split file or ids), only the prediction files of those frames are evaluated, and those
of its frames without a prediction are the ones reported.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from lxl.data.kitti import KittiLabels, parse_label_file
from lxl.errors import DataFormatError
from lxl.eval import metric_names as mn
from lxl.eval.core import AP_FUNCTIONS, ObjectSet, compute_curve, compute_overlaps, dontcare_hits
from lxl.eval.protocols import (
    DEFAULT_DISTANCE_EDGES,
    Protocol,
    Region,
    distance_regions,
    flags,
    get_protocol,
    official_regions,
)

# How many missing frame ids a warning or error message lists before "...".
_LIST_IDS = 10


class MissingPredictionsWarning(UserWarning):
    """Ground-truth frames have no prediction (file) and are therefore not evaluated."""


def list_frame_ids(folder: str | Path) -> list[str]:
    """Sorted stems of the ``*.txt`` files directly inside ``folder`` (the official tool's frame list).

    Raises:
        DataFormatError: ``folder`` is missing or not a directory.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DataFormatError(folder, "directory", "an existing folder of KITTI .txt label files",
                              "missing" if not folder.exists() else "not a directory")
    return sorted(p.stem for p in folder.iterdir() if p.suffix == ".txt" and p.is_file())


def _describe_ids(ids: Sequence[str]) -> str:
    head = ", ".join(ids[:_LIST_IDS])
    return head + (f", ... ({len(ids) - _LIST_IDS} more)" if len(ids) > _LIST_IDS else "")


def evaluate(
    gt_dir: str | Path,
    pred_dir: str | Path,
    protocol: str = "vod",
    recall_points: str | int | None = None,
    distance_bins: bool | Sequence[float] | None = None,
    tags: str | Path | Mapping[str, Mapping[str, str]] | None = None,
    tag_key: str | None = None,
    strict: bool = False,
    legacy_vod_tudelft_103: bool = False,
    classes: Sequence[str] | None = None,
    frames: str | Path | Sequence[str] | None = None,
    with_2d: bool = False,
    curves: dict | None = None,
    iou: str = mn.IOU_OFFICIAL,
) -> dict:
    """Evaluate a folder of prediction files against a folder of ground-truth label files.

    Args:
        gt_dir: ground-truth KITTI label files ``<id>.txt`` (15 or 16 columns; any class names).
        pred_dir: one prediction file per evaluated frame (16 columns: the last is the score; empty files are
            frames without detections). Its ``*.txt`` files are the evaluated frames.
        protocol: ``"vod"`` or ``"tj4d"``.
        recall_points: AP formula, ``11`` (R11), ``40`` (R40) or ``"tj4d"`` (sum of the 41 samples / 40);
            None takes the protocol's official one (vod R11, tj4d the released formula).
        distance_bins: True for the default edges 0, 25, 50, 70 m, or a list of edges; one ``dist_<lo>_<hi>``
            region per bin (see :mod:`lxl.eval.protocols` for the rules).
        tags: folder of per-frame ``<id>.json`` tag files, or ``{frame id: {key: value}}``; one region per
            value of ``tag_key`` (every key when None), e.g. ``lighting_dark``.
        strict: ground-truth frames without a prediction file are an error instead of a warning.
        legacy_vod_tudelft_103: reproduce the vod-tudelft 1.0.3 wheel (``+0.01`` on the detections'
            ``rotation_y`` and image box inside the IoU); the default is the devkit's current HEAD.
        classes: subset of the protocol's classes (default all: vod Car, Pedestrian, Cyclist; tj4d Car,
            Pedestrian, Cyclist, Truck).
        frames: the frames to evaluate, a split file (``ImageSets/val.txt``, one integer id a line) or a list
            of ids: only their prediction files are evaluated (other files in ``pred_dir`` are left out, counted
            in ``meta``), and each of them should have one (reported as missing otherwise). Default: every
            prediction file is evaluated, and every ``*.txt`` in ``gt_dir`` should have one.
        with_2d: also compute the 2-D image-box AP and AOS (``<cls>_2d``, ``<cls>_aos``).
        curves: if a dict is given it is filled with the :class:`~lxl.eval.core.Curve` of every
            ``(region, class, metric)``.
        iou: ``"official"`` (default): the devkit's float32 rotated IoU only. ``"exact"``: in addition, every
            3-D / BEV AP computed again with the exact float64 rotated IoU, reported beside the official
            numbers as ``<cls>_3d_exact``, ``<cls>_bev_exact``, ``mAP_3d_exact``, ``mAP_bev_exact`` (the
            official keys are unchanged). The devkit's float32 IoU can give a detection identical to its
            ground truth an IoU of 0; the exact one gives 1. Same ignore rules and thresholds; the legacy
            ``+0.01`` is never applied to it.

    Ground-truth ``DontCare`` lines are handled as the devkit does: never an object of any class; their image
    boxes forgive the 2-D metric's false positives inside them. ``DontCare`` lines in prediction files are
    detections of a class nobody evaluates, with the devkit's rules for those (one whose image box is under
    40 px high, or outside the corridor in ``roi``, is an *ignored* detection that can absorb a ground truth
    it overlaps; in 3-D / BEV the standard ``-1000`` location overlaps nothing).

    Returns:
        The result dict (AP in percent), see :mod:`lxl.eval.metric_names`.

    Raises:
        DataFormatError: a missing folder, a malformed label line (file and line named), a prediction file
            without the score column, a prediction frame without a ground-truth file, missing predictions with
            ``strict``.
        ValueError: an unknown protocol, class, AP formula or ``iou``, bad distance edges.
    """
    gt_dir, pred_dir = Path(gt_dir), Path(pred_dir)
    proto = get_protocol(protocol)
    pred_ids = list_frame_ids(pred_dir)
    if isinstance(frames, (str, Path)):
        from lxl.data.readers import read_split  # the datasets' split-file rules (imports OpenCV, not torch)

        expected = read_split(Path(frames), proto.id_digits)
    elif frames is not None:
        expected = [str(f) for f in frames]
    else:
        expected = list_frame_ids(gt_dir)
    n_pred_files = len(pred_ids)
    if frames is not None:
        listed = set(expected)
        pred_ids = [f for f in pred_ids if f in listed]
    preds = {fid: parse_label_file(pred_dir / f"{fid}.txt", require_score=True) for fid in pred_ids}
    gts = {fid: parse_label_file(gt_dir / f"{fid}.txt") for fid in pred_ids}
    if isinstance(tags, (str, Path)):
        tag_dir = Path(tags)
        if not tag_dir.is_dir():
            raise DataFormatError(tag_dir, "directory", "an existing folder of <id>.json tag files", "missing")
        from lxl.data.readers import read_tags

        tags = {fid: read_tags(tag_dir / f"{fid}.json") for fid in pred_ids}
    return _evaluate(
        gts, preds, pred_ids, expected, proto, recall_points, distance_bins, tags, tag_key, strict,
        legacy_vod_tudelft_103, classes, with_2d, curves, where=str(pred_dir), iou=iou,
        restricted=frames is not None, n_outside=n_pred_files - len(pred_ids),
    )



def evaluated_frames(gt: Mapping, pred: Mapping, frames: Sequence[str] | None = None):
    """The frames the official tool evaluates: the predicted ones (those of ``frames`` if given), sorted, each
    with a ground-truth entry and scored detections. Returns ``(gt, pred, frame_ids)`` with string keys.

    Raises:
        DataFormatError: a predicted frame without ground truth, or a detection without a score.
    """
    pred_ids = sorted(str(k) for k in pred)
    if frames is not None:
        listed = {str(f) for f in frames}
        pred_ids = [f for f in pred_ids if f in listed]
    pred = {str(k): v for k, v in pred.items()}
    gt = {str(k): v for k, v in gt.items()}
    for fid in pred_ids:
        if fid not in gt:
            raise DataFormatError("ground truth", f"frame {fid}", "a ground-truth entry for every predicted frame",
                                  "missing")
        if len(pred[fid]) and pred[fid].score is None:
            raise DataFormatError("predictions", f"frame {fid} score", "a score for every detection", "none")
    return gt, pred, pred_ids


def evaluate_labels(
    gt: Mapping[str, KittiLabels],
    pred: Mapping[str, KittiLabels],
    protocol: str = "vod",
    recall_points: str | int | None = None,
    distance_bins: bool | Sequence[float] | None = None,
    tags: Mapping[str, Mapping[str, str]] | None = None,
    tag_key: str | None = None,
    strict: bool = False,
    legacy_vod_tudelft_103: bool = False,
    classes: Sequence[str] | None = None,
    frames: Sequence[str] | None = None,
    with_2d: bool = False,
    curves: dict | None = None,
    iou: str = mn.IOU_OFFICIAL,
) -> dict:
    """:func:`evaluate` on in-memory labels: ``{frame id: KittiLabels}`` for ground truth and predictions.

    The evaluated frames are the keys of ``pred`` (sorted, as the folder variant sorts file names), or, given
    ``frames``, those of them listed there; each needs a ground-truth entry, and every non-empty prediction
    needs scores. The frames expected to have predictions are ``frames`` (default: the keys of ``gt``). Other
    arguments as :func:`evaluate`.
    """
    proto = get_protocol(protocol)
    n_pred = len(pred)
    gt, pred, pred_ids = evaluated_frames(gt, pred, frames)
    expected = [str(f) for f in frames] if frames is not None else sorted(gt)
    return _evaluate(
        gt, pred, pred_ids, expected, proto, recall_points, distance_bins, tags, tag_key, strict,
        legacy_vod_tudelft_103, classes, with_2d, curves, where="predictions", iou=iou,
        restricted=frames is not None, n_outside=n_pred - len(pred_ids),
    )


def _resolve_classes(proto: Protocol, classes: Sequence[str] | None) -> tuple[str, ...]:
    if classes is None:
        return proto.classes
    want = {c.lower(): c for c in classes}
    unknown = [c for lc, c in want.items() if lc not in {p.lower() for p in proto.classes}]
    if unknown or not want:
        raise ValueError(f"{proto.name}: cannot evaluate classes {unknown or list(classes)}; "
                         f"expected a subset of {list(proto.classes)}")
    return tuple(c for c in proto.classes if c.lower() in want)


def _resolve_ap(proto: Protocol, recall_points: str | int | None) -> str:
    ap = proto.default_ap if recall_points is None else str(recall_points).lower()
    if ap not in AP_FUNCTIONS:
        raise ValueError(f"recall_points must be one of {list(AP_FUNCTIONS)} (or None), got {recall_points!r}")
    return ap


def _tag_regions(
    frame_ids: list[str], tags: Mapping[str, Mapping[str, str]], tag_key: str | None
) -> tuple[list[Region], dict[str, int]]:
    keys = [tag_key] if tag_key is not None else sorted({k for f in frame_ids for k in tags.get(f, {})})
    regions, without = [], {}
    for key in keys:
        values = [tags.get(f, {}).get(key) for f in frame_ids]
        without[key] = sum(v is None for v in values)
        for value in sorted({v for v in values if v is not None}):
            mask = np.asarray([v == value for v in values], dtype=bool)
            regions.append(Region(mn.tag_region(key, value), frames=mask))
    return regions, without


def _evaluate(
    gt: Mapping[str, KittiLabels],
    pred: Mapping[str, KittiLabels],
    frame_ids: list[str],
    expected: list[str],
    proto: Protocol,
    recall_points,
    distance_bins,
    tags,
    tag_key,
    strict: bool,
    legacy_103: bool,
    classes,
    with_2d: bool,
    curves: dict | None,
    where: str,
    iou: str = mn.IOU_OFFICIAL,
    restricted: bool = False,
    n_outside: int = 0,
) -> dict:
    if iou not in mn.IOU_MODES:
        raise ValueError(f"iou: expected one of {list(mn.IOU_MODES)}, got {iou!r}")
    if legacy_103 and proto.name != "vod":
        raise ValueError("legacy_vod_tudelft_103 reproduces the VoD devkit wheel; it does not apply to "
                         f"the {proto.name} protocol")
    classes = _resolve_classes(proto, classes)
    ap_name = _resolve_ap(proto, recall_points)
    ap_fn = AP_FUNCTIONS[ap_name]
    if not frame_ids:
        if restricted:
            raise DataFormatError(where, "prediction files", "at least one <id>.txt of a listed frame (split)",
                                  f"none of the {len(expected)} listed frames")
        raise DataFormatError(where, "prediction files", "at least one <id>.txt (one per evaluated frame)", "none")
    have = set(frame_ids)
    missing = sorted(f for f in set(expected) if f not in have)
    if missing:
        whose = "listed (split) frames" if restricted else "ground-truth frames"
        what = f"{len(missing)} of {len(expected)} {whose} have no prediction file"
        if strict:
            raise DataFormatError(where, "prediction files", f"one per {whose[:-1]} (strict mode)",
                                  f"{what}: {_describe_ids(missing)}")
        warnings.warn(
            f"{what} and are NOT evaluated (the official tool drops them silently; write an empty file for a "
            f"frame without detections): {_describe_ids(missing)}",
            MissingPredictionsWarning, stacklevel=3,
        )

    regions = official_regions(proto)
    edges = None
    if distance_bins is not None and distance_bins is not False:
        edges = DEFAULT_DISTANCE_EDGES if distance_bins is True else tuple(float(v) for v in distance_bins)
        regions += distance_regions(edges)
    without_tag: dict[str, int] = {}
    if tags is not None:
        tag_regs, without_tag = _tag_regions(frame_ids, tags, tag_key)
        regions += tag_regs
    names = [r.name for r in regions]
    dup = sorted({n for n in names if names.count(n) > 1 or n == mn.META})
    if dup:
        raise ValueError(f"region names collide: {dup}")

    objs = ObjectSet.from_labels(frame_ids, dict(gt), dict(pred))
    exact = mn.EXACT_BOX_METRICS if iou == mn.IOU_EXACT else ()
    metrics = mn.BOX_METRICS + exact + ((mn.METRIC_2D,) if with_2d else ())
    overlaps = compute_overlaps(objs, metrics, legacy_103=legacy_103)
    dc_cache: dict[float, np.ndarray] = {}
    result: dict = {}
    num_valid: dict[str, dict[str, int]] = {}
    out_metrics = mn.BOX_METRICS + exact + (mn.IMAGE_METRICS if with_2d else ())
    for region in regions:
        vals: dict[str, float] = {}
        num_valid[region.name] = {}
        for cls in classes:
            ign_gt, ign_dt = flags(proto, objs, cls, region)
            num_valid[region.name][cls] = int(np.count_nonzero(ign_gt == 0))
            for metric in metrics:
                thr = proto.min_overlap[mn.base_metric(metric)][cls]
                dc = None
                if metric == mn.METRIC_2D:
                    dc = dc_cache.setdefault(thr, dontcare_hits(objs, thr))
                curve = compute_curve(objs, overlaps[metric], ign_gt, ign_dt, thr, dc_hit=dc,
                                      with_aos=metric == mn.METRIC_2D)
                if curves is not None:
                    curves[(region.name, cls, metric)] = curve
                vals[mn.ap_key(cls, metric)] = ap_fn(curve.precision)
                if metric == mn.METRIC_2D:
                    vals[mn.ap_key(cls, mn.METRIC_AOS)] = ap_fn(curve.orientation)
        for metric in out_metrics:
            s = 0.0
            for cls in classes:  # summed in the protocol's class order, then divided
                s = s + vals[mn.ap_key(cls, metric)]
            vals[mn.map_key(metric)] = s / len(classes)
        result[region.name] = vals
    result[mn.META] = {
        mn.META_PROTOCOL: proto.name,
        mn.META_AP_FORMULA: ap_name,
        mn.META_AP_FORMULA_DESCRIPTION: mn.AP_FORMULA_DESCRIPTIONS[ap_name],
        mn.META_FRAMES: len(frame_ids),
        mn.META_MISSING_PREDICTIONS: missing,
        mn.META_LISTED_FRAMES: len(expected) if restricted else None,
        mn.META_PREDICTIONS_NOT_LISTED: int(n_outside),
        mn.META_LEGACY_103: bool(legacy_103),
        mn.META_IOU: iou,
        mn.META_IOU_DESCRIPTION: mn.IOU_DESCRIPTIONS[iou],
        mn.META_IOU_THRESHOLDS: {m: {c: proto.min_overlap[m][c] for c in classes} for m in metrics
                                 if m not in exact},
        mn.META_NUM_VALID_GT: num_valid,
        mn.META_REGIONS: names,
        mn.META_CLASSES: list(classes),
        mn.META_METRICS: list(out_metrics),
        mn.META_DISTANCE_BINS: list(edges) if edges is not None else None,
        mn.META_TAG_KEY: tag_key,
        mn.META_FRAMES_WITHOUT_TAG: without_tag,
    }
    return result

