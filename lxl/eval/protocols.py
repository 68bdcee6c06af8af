"""The two official protocols: which objects count, which are ignored, at which IoU.

VoD (devkit ``kitti_official_evaluate.clean_data``, difficulty 0), per evaluated class ``c``:

* ground truth: another class (``name.lower() != c``) -> -1; else ignored (1) if its 2-D height
  ``y2 - y1 <= 40`` px or ``occluded > 4`` or, in the ``roi`` region, its location is outside the driving
  corridor (``x < -4 or x > 4 or z > 25``, camera frame); else valid (0). No class merging (``rider``,
  ``bicycle``, ``truck``, ... are other classes), no truncation rule. The devkit's KITTI neighbour rule is
  kept: ``Van`` is ignored (1) for Car and ``Person_sitting`` for Pedestrian (VoD has neither name);
* detections, in this order: ``|y2 - y1| < 40`` px -> ignored (1) *whatever its class*; ``roi`` and outside
  the corridor -> ignored (1) whatever its class; class ``c`` -> valid (0); else -1;
* IoU: 3-D and BEV Car 0.5, Pedestrian 0.25, Cyclist 0.25; 2-D (for AOS) Car 0.7, Pedestrian 0.5, Cyclist 0.5.
* ``DontCare`` (exactly that name): ground truth of another class (-1) for every class, whose image box only
  forgives 2-D false positives; in prediction files a detection of a class nobody evaluates, so the rules above
  apply to it unchanged (under 40 px, or outside the corridor as its -1000 location always is, it is an
  *ignored* detection that can absorb a ground truth it overlaps; the devkit does exactly this).

TJ4DRadSet (released ``docs/eval.py``): a ground-truth object's range bin is computed from
``r = sqrt(x^2 + y^2 + z^2)`` of its camera-frame location: ``0 < r <= 50`` -> 0, ``50 < r <= 70`` -> 1, else 2
(``r == 0`` included). At level L (``within_50m`` = 0, ``within_70m`` = 1, ``all`` = 2) an object of class ``c``
with bin > L is ignored; detections are never range-filtered and have no height rule. IoU Car / Truck 0.5,
Pedestrian / Cyclist 0.25 for every metric.

Breakdowns (not part of either official tool; chosen here):

* distance bin ``(lo, hi]`` (the first bin also includes ``lo``) on ``sqrt(x^2 + y^2 + z^2)`` of the camera-frame
  location: ground truth *and* detections outside the bin are ignored (1), like the VoD corridor, so that a
  detection just across the bin edge neither counts as FP nor is needed; built on the ``entire_area`` (VoD) or
  ``all`` (TJ4D) rules;
* tag subset: only the frames whose tag matches are evaluated (the others are left out entirely), with the
  ``entire_area`` / ``all`` rules.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lxl.eval import metric_names as mn
from lxl.eval.core import ObjectSet

VOD_MIN_HEIGHT = 40.0
VOD_MAX_OCCLUSION = 4
VOD_CORRIDOR = (-4.0, 4.0, 25.0)  # left, right, max distance (camera x, x, z)
TJ4D_RANGE_EDGES = (50.0, 70.0)
DEFAULT_DISTANCE_EDGES = (0.0, 25.0, 50.0, 70.0)
# Ground truth of these names is *ignored* (not merged) for the class, as in the devkit's clean_data.
VOD_NEIGHBOUR_CLASS = {"car": "van", "pedestrian": "person_sitting"}


@dataclass(frozen=True)
class Protocol:
    """An evaluation protocol.

    Attributes:
        name: ``"vod"`` or ``"tj4d"``.
        classes: the evaluable classes, in the order their mean (``mAP_*``) is summed.
        min_overlap: metric (``3d``/``bev``/``2d``) -> class -> IoU threshold.
        default_ap: the protocol's official AP formula (a key of ``lxl.eval.core.AP_FUNCTIONS``).
        regions: the official regions.
        id_digits: zero-padding of the frame ids (prediction file names).
    """

    name: str
    classes: tuple[str, ...]
    min_overlap: dict[str, dict[str, float]]
    default_ap: str
    regions: tuple[str, ...]
    id_digits: int


_VOD_BOX = {"Car": 0.5, "Pedestrian": 0.25, "Cyclist": 0.25}
_TJ4D_ALL = {"Car": 0.5, "Pedestrian": 0.25, "Cyclist": 0.25, "Truck": 0.5}

VOD = Protocol(
    name="vod",
    classes=("Car", "Pedestrian", "Cyclist"),
    min_overlap={mn.METRIC_3D: _VOD_BOX, mn.METRIC_BEV: _VOD_BOX,
                 mn.METRIC_2D: {"Car": 0.7, "Pedestrian": 0.5, "Cyclist": 0.5}},
    default_ap=mn.R11,
    regions=mn.VOD_REGIONS,
    id_digits=5,
)
# Mean order Pedestrian, Cyclist, Car, Truck: the released eval.py's "Overall" concatenates (Ped, Cyc) at
# 0.25 then (Car, Truck) at 0.5 and takes the mean.
TJ4D = Protocol(
    name="tj4d",
    classes=("Pedestrian", "Cyclist", "Car", "Truck"),
    min_overlap={mn.METRIC_3D: _TJ4D_ALL, mn.METRIC_BEV: _TJ4D_ALL, mn.METRIC_2D: _TJ4D_ALL},
    default_ap=mn.TJ4D_AP,
    regions=mn.TJ4D_REGIONS,
    id_digits=6,
)
PROTOCOLS = {"vod": VOD, "tj4d": TJ4D}


def get_protocol(name: str) -> Protocol:
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise ValueError(f"unknown protocol {name!r}; expected one of {sorted(PROTOCOLS)}") from None


@dataclass(frozen=True)
class Region:
    """One evaluated region.

    Attributes:
        name: its key in the result.
        roi: VoD driving corridor.
        tj4d_level: TJ4D range level 0 / 1 / 2 (ground truth beyond it ignored).
        distance: ``(lo, hi, include_lo)`` breakdown bin, or None.
        frames: (F,) bool frames evaluated (tag subsets), or None for all.
    """

    name: str
    roi: bool = False
    tj4d_level: int = 2
    distance: tuple[float, float, bool] | None = None
    frames: np.ndarray | None = field(default=None, compare=False)


def official_regions(protocol: Protocol) -> list[Region]:
    if protocol.name == "vod":
        return [Region(mn.ENTIRE_AREA), Region(mn.ROI, roi=True)]
    return [Region(mn.WITHIN_50M, tj4d_level=0), Region(mn.WITHIN_70M, tj4d_level=1), Region(mn.ALL)]


def distance_regions(edges: tuple[float, ...]) -> list[Region]:
    """One region per consecutive pair of ``edges`` (ascending, >= 0)."""
    e = [float(v) for v in edges]
    if len(e) < 2 or any(b <= a for a, b in zip(e, e[1:])) or e[0] < 0:
        raise ValueError(f"distance bin edges must be >= 0 and strictly ascending (at least two), got {edges}")
    return [Region(mn.distance_region(lo, hi), distance=(lo, hi, i == 0)) for i, (lo, hi) in
            enumerate(zip(e, e[1:]))]


def _norm(loc: np.ndarray) -> np.ndarray:
    """(K, 3) -> (K,) ``sqrt((x*x + y*y) + z*z)``."""
    return np.sqrt(loc[:, 0] * loc[:, 0] + loc[:, 1] * loc[:, 1] + loc[:, 2] * loc[:, 2])


def _in_bin(dist: np.ndarray, b: tuple[float, float, bool]) -> np.ndarray:
    lo, hi, include_lo = b
    return ((dist >= lo) if include_lo else (dist > lo)) & (dist <= hi)


def _outside_corridor(loc: np.ndarray) -> np.ndarray:
    left, right, far = VOD_CORRIDOR
    return (loc[:, 0] < left) | (loc[:, 0] > right) | (loc[:, 2] > far)


def tj4d_range_bin(loc: np.ndarray) -> np.ndarray:
    """(K, 3) camera locations -> (K,) int range bins 0 / 1 / 2 of the released TJ4D eval."""
    r = _norm(loc)
    near, mid = TJ4D_RANGE_EDGES
    return np.where((r > 0) & (r <= near), 0, np.where((r > near) & (r <= mid), 1, 2))


def flags(protocol: Protocol, objs: ObjectSet, cls: str, region: Region) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth and detection flags (0 valid, 1 ignored, -1 other class) of one class in one region.

    Returns:
        ``(ign_gt (G,) int8, ign_dt (D,) int8)``.
    """
    c = cls.lower()
    g_loc, d_loc = objs.gt_cam[:, :3], objs.dt_cam[:, :3]
    if protocol.name == "vod":
        height = objs.gt_bbox[:, 3] - objs.gt_bbox[:, 1]
        g_ign = (objs.gt_occluded > VOD_MAX_OCCLUSION) | (height <= VOD_MIN_HEIGHT)
        d_ign = np.abs(objs.dt_bbox[:, 3] - objs.dt_bbox[:, 1]) < VOD_MIN_HEIGHT
        if region.roi:
            g_ign = g_ign | _outside_corridor(g_loc)
            d_ign = d_ign | _outside_corridor(d_loc)
    else:
        g_ign = tj4d_range_bin(g_loc) > region.tj4d_level
        d_ign = np.zeros(len(objs.dt_frame), bool)
    if region.distance is not None:
        g_ign = g_ign | ~_in_bin(_norm(g_loc), region.distance)
        d_ign = d_ign | ~_in_bin(_norm(d_loc), region.distance)
    other = -1
    if protocol.name == "vod" and c in VOD_NEIGHBOUR_CLASS:
        # The devkit's KITTI neighbouring-class rule: ignored, never merged (VoD has no such names).
        other = np.where(objs.gt_names == VOD_NEIGHBOUR_CLASS[c], 1, -1)
    ign_gt = np.where(objs.gt_names == c, np.where(g_ign, 1, 0), other).astype(np.int8)
    ign_dt = np.where(d_ign, 1, np.where(objs.dt_names == c, 0, -1)).astype(np.int8)
    if region.frames is not None:
        ign_gt[~region.frames[objs.gt_frame]] = -1
        ign_dt[~region.frames[objs.dt_frame]] = -1
    return ign_gt, ign_dt
