"""Every key name of the evaluation results, defined once.

Result layout (``lxl.eval.evaluate`` and the ``lxl-kitti-eval --out`` JSON)::

    {
      "<region>": {"Car_3d": AP, "Car_bev": AP, "Pedestrian_3d": ..., "mAP_3d": AP, "mAP_bev": AP},
      ...,
      "meta": {...}
    }

AP values are in percent. Regions: VoD ``entire_area`` and ``roi`` (the driving corridor); TJ4DRadSet
``within_50m``, ``within_70m`` and ``all``; breakdowns ``dist_<lo>_<hi>`` (e.g. ``dist_0_25``) and
``<tag key>_<tag value>`` (e.g. ``lighting_dark``). With ``with_2d`` each region also holds ``<cls>_2d`` and
``<cls>_aos`` and their means.

With ``iou="exact"`` each region also holds ``<cls>_3d_exact``, ``<cls>_bev_exact``, ``mAP_3d_exact`` and
``mAP_bev_exact``: the same protocol with the exact float64 rotated IoU instead of the devkit's float32 one
(which can give a box identical to its ground truth an IoU of 0). These are *not* the official numbers; the
official keys keep their meaning and values.
"""

from __future__ import annotations

import math
import re

# Regions of the official protocols.
ENTIRE_AREA = "entire_area"
ROI = "roi"
WITHIN_50M = "within_50m"
WITHIN_70M = "within_70m"
ALL = "all"
VOD_REGIONS = (ENTIRE_AREA, ROI)
TJ4D_REGIONS = (WITHIN_50M, WITHIN_70M, ALL)
PROTOCOL_REGIONS = {"vod": VOD_REGIONS, "tj4d": TJ4D_REGIONS}
# The region whose mAP_3d is a protocol's headline number (best-checkpoint selection, sweep summaries, reports):
# VoD's entire annotated area; TJ4DRadSet's "within 70 m" (the LXL paper's TJ4D protocol).
PRIMARY_REGION = {"vod": ENTIRE_AREA, "tj4d": WITHIN_70M}

# Metric suffixes.
METRIC_3D = "3d"
METRIC_BEV = "bev"
METRIC_2D = "2d"
METRIC_AOS = "aos"
BOX_METRICS = (METRIC_3D, METRIC_BEV)
IMAGE_METRICS = (METRIC_2D, METRIC_AOS)

# The rotated IoU: the devkit's float32 one (official), or in addition the exact float64 one.
IOU_OFFICIAL = "official"
IOU_EXACT = "exact"
IOU_MODES = (IOU_OFFICIAL, IOU_EXACT)
IOU_DESCRIPTIONS = {
    IOU_OFFICIAL: "the devkit's float32 rotated IoU (official)",
    IOU_EXACT: "the devkit's float32 rotated IoU (official keys) and, in the *_exact keys, the exact float64 "
    "rotated IoU (polygon intersection; vertical overlap as the devkit): not official",
}
EXACT_SUFFIX = "_exact"
METRIC_3D_EXACT = METRIC_3D + EXACT_SUFFIX
METRIC_BEV_EXACT = METRIC_BEV + EXACT_SUFFIX
EXACT_BOX_METRICS = (METRIC_3D_EXACT, METRIC_BEV_EXACT)


def exact_metric(metric: str) -> str:
    """``"3d"`` -> ``"3d_exact"``: the metric computed with the exact rotated IoU."""
    return metric + EXACT_SUFFIX


def base_metric(metric: str) -> str:
    """``"3d_exact"`` -> ``"3d"`` (its IoU threshold and ignore rules); other metrics unchanged."""
    return metric[: -len(EXACT_SUFFIX)] if metric.endswith(EXACT_SUFFIX) else metric

# AP formulas (``recall_points``).
R11 = "11"
R40 = "40"
TJ4D_AP = "tj4d"
AP_FORMULAS = (R11, R40, TJ4D_AP)
AP_FORMULA_DESCRIPTIONS = {
    R11: "R11: mean precision at the 11 recall points 0, 0.1, ..., 1 (the official VoD number)",
    R40: "R40: mean precision at the 40 recall points 1/40, ..., 1",
    TJ4D_AP: "TJ4D released formula: sum of all 41 precision samples / 40 (printed as 'AP40' there; "
    "can exceed 100)",
}

# The metadata entry of a result (not a region).
META = "meta"
META_PROTOCOL = "protocol"
META_AP_FORMULA = "ap_formula"
META_AP_FORMULA_DESCRIPTION = "ap_formula_description"
META_FRAMES = "frames"
META_MISSING_PREDICTIONS = "gt_frames_without_prediction"
META_PREDICTIONS_NOT_LISTED = "prediction_files_not_in_split"
META_LISTED_FRAMES = "split_frames"
META_LEGACY_103 = "legacy_vod_tudelft_103"
META_IOU = "iou"
META_IOU_DESCRIPTION = "iou_description"
META_NUM_VALID_GT = "num_valid_gt"
META_IOU_THRESHOLDS = "iou_thresholds"
META_DISTANCE_BINS = "distance_bins"
META_TAG_KEY = "tag_key"
META_FRAMES_WITHOUT_TAG = "frames_without_tag"
META_REGIONS = "regions"
META_CLASSES = "classes"
META_METRICS = "metrics"


def primary_region(protocol: str) -> str:
    """The headline region of a protocol (``"vod"`` or ``"tj4d"``); an unknown protocol is a clear error."""
    try:
        return PRIMARY_REGION[protocol]
    except KeyError:
        raise ValueError(f"protocol: expected one of {sorted(PRIMARY_REGION)}, got {protocol!r}") from None


def primary_score(result: dict, protocol: str) -> float:
    """The headline number of a result: ``mAP_3d`` of the protocol's primary region."""
    return float(result[primary_region(protocol)][map_key(METRIC_3D)])


def ap_key(cls: str, metric: str) -> str:
    """``"Car_3d"``: the AP of one class and metric inside a region."""
    return f"{cls}_{metric}"


def map_key(metric: str) -> str:
    """``"mAP_3d"``: the mean of ``ap_key(c, metric)`` over the evaluated classes."""
    return f"mAP_{metric}"


def _num(v: float) -> str:
    if not math.isfinite(v):
        return "inf"
    return str(int(v)) if float(v).is_integer() else f"{v:g}".replace(".", "p")


def distance_region(lo: float, hi: float) -> str:
    """``"dist_0_25"``: the distance-bin breakdown region ``(lo, hi]`` (12.5 is written ``12p5``)."""
    return f"dist_{_num(lo)}_{_num(hi)}"


def tag_region(key: str, value: str) -> str:
    """``"lighting_dark"``: the frames whose tag ``key`` equals ``value`` (non-alphanumerics become ``_``)."""
    return re.sub(r"[^0-9A-Za-z]+", "_", f"{key}_{value}").strip("_")


def flatten(result: dict, sep: str = "/") -> dict[str, float]:
    """``{"entire_area/Car_3d": AP, ...}`` from a result (the ``meta`` entry is left out), e.g. for logging."""
    return {f"{region}{sep}{k}": v for region, vals in result.items() if region != META for k, v in vals.items()}
