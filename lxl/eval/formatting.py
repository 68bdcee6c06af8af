"""Printing and saving evaluation results: a readable table and an atomically written JSON file."""

from __future__ import annotations

import math

from lxl.eval import metric_names as mn
from lxl.io import jsonable, write_json_atomic  # noqa: F401


def _classes_and_metrics(result: dict) -> tuple[list[str], list[str]]:
    meta = result[mn.META]
    return list(meta[mn.META_CLASSES]), list(meta[mn.META_METRICS])


def _cell(v, width: int = 7) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return f"{'-':>{width}}"
    return f"{v:{width}.2f}"


def format_table(result: dict) -> str:
    """A plain-text table: one row per region, columns per class and metric, then the class mean."""
    meta = result[mn.META]
    classes, metrics = _classes_and_metrics(result)
    if meta[mn.META_PROTOCOL] == "tj4d":
        version = "rules of TJ4DRadSet's released docs/eval.py"
    elif meta[mn.META_LEGACY_103]:
        version = "vod-tudelft 1.0.3 wheel, with its +0.01 offsets"
    else:
        version = "VoD devkit HEAD"
    thr = meta[mn.META_IOU_THRESHOLDS]
    thr_txt = "; ".join(f"{m} " + ", ".join(f"{c} {v:g}" for c, v in thr[m].items()) for m in thr)
    listed = meta.get(mn.META_LISTED_FRAMES)
    which = "the prediction files" if listed is None else f"the prediction files of the {listed} split frames"
    lines = [
        f"protocol {meta[mn.META_PROTOCOL]} ({version}), {meta[mn.META_FRAMES]} frames ({which})",
        f"AP in %, {meta[mn.META_AP_FORMULA_DESCRIPTION]}",
        f"IoU thresholds: {thr_txt}",
    ]
    if meta.get(mn.META_IOU, mn.IOU_OFFICIAL) == mn.IOU_EXACT:
        lines.append("*_exact columns: the same AP with the exact float64 rotated IoU (polygon intersection), "
                     "NOT the official numbers; the other columns use the devkit's float32 IoU (official)")
    if meta[mn.META_MISSING_PREDICTIONS]:
        whose = "ground-truth" if listed is None else "split"
        lines.append(f"WARNING: {len(meta[mn.META_MISSING_PREDICTIONS])} {whose} frames without a prediction "
                     "file were not evaluated")
    if meta.get(mn.META_PREDICTIONS_NOT_LISTED):
        lines.append(f"{meta[mn.META_PREDICTIONS_NOT_LISTED]} prediction files of frames not in the split were "
                     "left out")
    widths = [max(7, len(m)) for m in metrics]
    width = sum(widths) + 2 * (len(metrics) - 1)
    regions = meta[mn.META_REGIONS]
    rw = max(14, *(len(r) for r in regions)) + 2
    groups = classes + ["mAP"]
    lines.append("")
    lines.append(" " * rw + "   ".join(f"{g:^{width}}" for g in groups))
    lines.append(f"{'region':<{rw}}" + "   ".join("  ".join(f"{m:>{w}}" for m, w in zip(metrics, widths))
                                                    for _ in groups))
    for r in regions:
        vals = result[r]
        cells = []
        for g in groups:
            keys = [mn.map_key(m) if g == "mAP" else mn.ap_key(g, m) for m in metrics]
            cells.append("  ".join(_cell(vals.get(k), w) for k, w in zip(keys, widths)))
        lines.append(f"{r:<{rw}}" + "   ".join(cells))
    counts = meta.get(mn.META_NUM_VALID_GT, {})
    if counts:
        lines.append("")
        lines.append("valid ground-truth objects: " + "; ".join(
            f"{r} " + ", ".join(f"{c} {n}" for c, n in counts[r].items()) for r in regions))
    return "\n".join(lines)

