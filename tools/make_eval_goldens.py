"""Generate the evaluation goldens in ``tests/eval/data`` with the official VoD devkit as the oracle.

Run it with a Python that has the devkit (it is *not* a dependency of lxl, and CI does not need it):

    python3 -m venv /work/venv_oracle
    /work/venv_oracle/bin/pip install --no-deps vod-tudelft==1.0.3
    /work/venv_oracle/bin/pip install numba numpy matplotlib
    /work/venv_oracle/bin/python tools/make_eval_goldens.py --out tests/eval/data

(``k3d``, imported by the devkit's visualisation package only, is stubbed.) It writes seeded random but
realistic label sets, runs the devkit on them and stores what it computes:

* ``vod_mixed/{gt,pred}``: View-of-Delft-like frames with every edge case the protocol has (near-threshold
  IoUs, 2-D heights around 40 px, objects straddling the driving corridor, other classes, DontCare boxes,
  empty frames, a ground-truth frame without a prediction file, score ties, duplicates, the KITTI names
  ``Van`` / ``Person_sitting`` that the devkit ignores for Car / Pedestrian);
  ``vod_single/{gt,pred}``: a class with a single ground-truth object (the low-count threshold quirk);
* ``vod_dontcare/{gt,pred}``: KITTI ``DontCare`` lines in their standard form
  (``DontCare -1 -1 -10 x1 y1 x2 y2 -1 -1 -1 -1000 -1000 -1000 -10``) in the ground truth (15 and 16 columns,
  first line of a file, several per frame, covering false positives fully or partly, covering a matched
  detection) and in prediction files (with a score: small ones over a ground truth, which the devkit treats
  as an ignored detection that absorbs it in the 2-D metric; tall ones, absorbing only in the corridor
  region where their -1000 location is outside it);
* ``vod_self/{gt,pred}``: the ground truth evaluated against itself (every object copied bit for bit into
  the prediction file with a distinct score, rotated boxes, well separated): the devkit's float32 IoU
  misses many of these copies (the known "GT against itself is not 100" quirk), an exact IoU gives 100;
* ``tj4d_mixed/{gt,pred}``: TJ4DRadSet-like frames (6-digit ids, objects up to 90 m, exactly 50 / 70 m);
* ``goldens.json``: for each VoD set and both devkit versions, the official ``Evaluation.evaluate`` dict and
  the 41-sample precision / recall / AOS curves of every (region, class, metric) from ``eval_class``; for
  the TJ4D set the curves of the released TJ4D rules (see ``tj4d_clean_data``);
* ``iou_pairs.npz``: boxes and the devkit's BEV / 3-D / 2-D overlap matrices.

Devkit versions: ``legacy`` is the 1.0.3 wheel as published (``+0.01`` on the detections' ``rotation_y`` and
image box inside ``calculate_iou_partly``); ``head`` is the repository's HEAD, obtained by removing exactly
those three ``+ 0.01`` from the wheel's own source of ``calculate_iou_partly`` (HEAD commit ae5a21e does
that and nothing else to the evaluation). The script cross-checks ``head`` against the wheel fed with
detections whose ``rotation_y`` was pre-shifted by -0.01 (chosen so that the shift is exact in float64).
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import shutil
import sys
import types
from pathlib import Path

import numpy as np

sys.modules.setdefault("k3d", types.ModuleType("k3d"))  # the devkit imports it for visualisation only

from vod.evaluation import evaluation_common as ec  # noqa: E402
from vod.evaluation import kitti_official_evaluate as koe  # noqa: E402
from vod.evaluation import rotate_iou_cpu  # noqa: E402
from vod.evaluation.evaluate import Evaluation  # noqa: E402

FOCAL, CX, CY, IMG_W, IMG_H = 1495.468642, 961.272442, 624.89592, 1936, 1216

# --- the two devkit versions ---------------------------------------------------------------------------
_LEGACY_IOU = koe.calculate_iou_partly


def _head_iou():
    src = inspect.getsource(_LEGACY_IOU)
    n = src.count(" + 0.01)")
    assert n == 3, f"expected the wheel's three '+ 0.01' debugging offsets, found {n}"
    ns: dict = {}
    exec(compile(src.replace(" + 0.01)", ")"), "<head calculate_iou_partly>", "exec"), koe.__dict__, ns)
    return ns["calculate_iou_partly"]


_HEAD_IOU = _head_iou()


def use_version(version: str) -> None:
    koe.calculate_iou_partly = _HEAD_IOU if version == "head" else _LEGACY_IOU


# --- synthetic labels ------------------------------------------------------------------------------------
SIZES = {  # class -> (l, w, h) mean
    "Car": (4.2, 1.8, 1.55), "Pedestrian": (0.7, 0.65, 1.7), "Cyclist": (1.8, 0.7, 1.7),
    "rider": (0.7, 0.6, 1.6), "bicycle": (1.7, 0.6, 1.1), "bicycle_rack": (3.0, 0.6, 1.0),
    "truck": (8.0, 2.5, 3.2), "moped_scooter": (1.6, 0.7, 1.2), "Truck": (9.0, 2.6, 3.3), "Other": (1.5, 1.0, 1.2),
    "Van": (4.8, 1.9, 1.9), "Person_sitting": (0.8, 0.6, 1.2),  # KITTI names the devkit ignores for Car / Ped
}


def image_box(loc, dims_hwl, ry, clip=True):
    """(x1, y1, x2, y2) of the projected 3-D box (KITTI camera convention)."""
    h, w, l = dims_hwl
    xs = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * l / 2
    zs = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * w / 2
    ys = np.array([0, 0, 0, 0, -h, -h, -h, -h])
    c, s = math.cos(ry), math.sin(ry)
    x = c * xs + s * zs + loc[0]
    z = -s * xs + c * zs + loc[2]
    y = ys + loc[1]
    z = np.maximum(z, 0.1)
    u, v = FOCAL * x / z + CX, FOCAL * y / z + CY
    box = np.array([u.min(), v.min(), u.max(), v.max()])
    if clip:
        box[[0, 2]] = np.clip(box[[0, 2]], 0, IMG_W)
        box[[1, 3]] = np.clip(box[[1, 3]], 0, IMG_H)
    return box


def exact_shift_ry(ry: float) -> float:
    """Nudge ``ry`` until ``(ry - 0.01) + 0.01 == ry`` in float64 (so that pre-shifting is exact)."""
    while (ry - 0.01) + 0.01 != ry:
        ry = math.nextafter(ry, math.inf)
    return ry


class Obj:
    def __init__(self, name, loc, dims_hwl, ry, occluded=0, bbox=None, alpha=None, score=None, clip=True):
        self.name, self.loc, self.dims, self.ry = name, np.asarray(loc, float), np.asarray(dims_hwl, float), ry
        self.occluded = occluded
        self.bbox = image_box(self.loc, self.dims, ry, clip) if bbox is None else np.asarray(bbox, float)
        self.alpha = ry - math.atan2(self.loc[0], self.loc[2]) if alpha is None else alpha
        self.score = score

    def line(self, shift_ry: float = 0.0) -> str:
        # 10 significant digits keep the fixtures small; rotation_y is written exactly (repr) so that the
        # pre-shifted copy (rotation_y - 0.01) + 0.01 gives back the same float64 (see exact_shift_ry).
        nums = [f"{float(x):.10g}" for x in (self.alpha, *self.bbox, *self.dims, *self.loc)]
        f = [self.name, "0", str(int(self.occluded)), *nums, repr(float(self.ry - shift_ry))]
        if self.score is not None:
            f.append(f"{float(self.score):.10g}")
        return " ".join(f)


class DontCare:
    """A KITTI ignored region, written in the standard form (the devkit reads its image box only)."""

    name = "DontCare"

    def __init__(self, bbox, score=None, trailing=None):
        self.bbox, self.score, self.trailing = np.asarray(bbox, float), score, trailing

    def line(self, shift_ry: float = 0.0) -> str:  # shift_ry: never applied (rotation_y stays -10)
        box = " ".join(f"{float(v):.10g}" for v in self.bbox)
        extra = self.trailing if self.score is None else f"{float(self.score):.10g}"
        return f"DontCare -1 -1 -10 {box} -1 -1 -1 -1000 -1000 -1000 -10" + ("" if extra is None else f" {extra}")


def perturb(rng, o: Obj, scale=1.0, name=None, score=None) -> Obj:
    l = o.dims[2]
    loc = o.loc + rng.normal(0, 1, 3) * np.array([0.12 * max(l, 1), 0.05, 0.12 * max(l, 1)]) * scale
    dims = o.dims * (1 + rng.normal(0, 0.06 * scale, 3))
    ry = o.ry + rng.normal(0, 0.08 * scale)
    return Obj(name or o.name, loc, np.abs(dims), ry, score=float(rng.uniform(0.05, 1.0)) if score is None else score)


def shifted_along_heading(o: Obj, iou: float, score: float, eps: float = 0.0, name=None) -> Obj:
    """Same box moved along its length so that the (axis-aligned in its frame) BEV/3-D IoU is ``iou``."""
    l = o.dims[2]
    d = l * (1 - iou) / (1 + iou) + eps
    loc = o.loc + np.array([math.cos(o.ry) * d, 0.0, -math.sin(o.ry) * d])
    return Obj(name or o.name, loc, o.dims.copy(), o.ry, score=score)


def random_object(rng, name, far=50.0, x_range=15.0) -> Obj:
    l, w, h = SIZES[name]
    dims = np.array([h, w, l]) * rng.uniform(0.9, 1.1, 3)
    z = rng.uniform(3.0, far)
    half = min(x_range, 0.65 * z)  # inside the camera's field of view (VoD: +-32 deg), a few straddling it
    loc = np.array([rng.uniform(-half, half), rng.uniform(1.2, 2.0), z])
    ry = float(rng.uniform(-math.pi, math.pi))
    return Obj(name, loc, dims, ry, occluded=int(rng.integers(0, 3)))


def vod_mixed(rng, n_frames=70):
    classes = ["Car"] * 5 + ["Pedestrian"] * 4 + ["Cyclist"] * 3 + ["rider", "bicycle", "truck", "moped_scooter",
                                                                    "Van", "Person_sitting"]
    frames = {}
    for f in range(n_frames):
        fid = f"{f * 7 + 3:05d}"
        gts, dts = [], []
        kind = f % 10
        if kind == 9 and f % 20 == 9:  # empty frame
            frames[fid] = (gts, dts)
            continue
        for _ in range(int(rng.integers(1, 9))):
            gts.append(random_object(rng, classes[int(rng.integers(len(classes)))]))
        if kind == 1:  # corridor straddlers (exact and just outside)
            for x, z in ((4.0, 10.0), (4.0001, 12.0), (-4.0, 14.0), (-4.0001, 16.0), (1.0, 25.0), (0.5, 25.0001)):
                g = random_object(rng, ["Car", "Pedestrian", "Cyclist"][int(rng.integers(3))])
                g.loc[0], g.loc[2] = x, z
                g.bbox = image_box(g.loc, g.dims, g.ry)
                gts.append(g)
        if kind == 2:  # 2-D heights around 40 px (GT <= 40 ignored, detection < 40 ignored)
            for hgt in (40.0, 40.0001, 39.9999, 41.0):
                g = random_object(rng, "Pedestrian", far=30)
                g.bbox = np.array([500.0, 600.0, 530.0, 600.0 + hgt])
                gts.append(g)
        if kind == 3:  # DontCare regions (2-D metric only)
            gts.append(Obj("DontCare", [-1000, -1000, -1000], [1, 1, 1], -10, bbox=[100, 300, 400, 700]))
        for g in gts:
            if g.name == "DontCare":
                continue
            r = rng.random()
            if r < 0.75:
                d = perturb(rng, g, scale=float(rng.choice([0.2, 0.5, 1.0, 2.0])))
                if rng.random() < 0.06:
                    d.name = ["Car", "Pedestrian", "Cyclist"][int(rng.integers(3))]
                if rng.random() < 0.05:
                    d.name = d.name.upper() if rng.random() < 0.5 else d.name.lower()  # case-insensitive names
                dts.append(d)
                if rng.random() < 0.12:  # duplicate
                    dts.append(perturb(rng, g, scale=1.5))
            if kind == 4 and g.name in ("Car", "Pedestrian", "Cyclist"):  # near-threshold IoUs
                thr = 0.5 if g.name == "Car" else 0.25
                for eps in (-1e-6, 0.0, 1e-6, 2e-4, -2e-4):
                    dts.append(shifted_along_heading(g, thr, float(rng.uniform(0.1, 0.9)), eps))
        if kind == 2:  # detections around 40 px
            for hgt in (40.0, 39.9999, 40.0001):
                g = random_object(rng, "Cyclist", far=30)
                gts.append(g)
                d = perturb(rng, g, scale=0.2)
                d.bbox = np.array([800.0, 500.0, 850.0, 500.0 + hgt])
                dts.append(d)
            # a small detection of another class over a valid ground truth (it may absorb it)
            g = random_object(rng, "Car", far=20)
            gts.append(g)
            d = perturb(rng, g, scale=0.2, name="Pedestrian")
            d.bbox = np.array([d.bbox[0], 300.0, d.bbox[2], 330.0])
            dts.append(d)
        if kind == 1:  # detections straddling the corridor
            for g in gts[-6:]:
                d = perturb(rng, g, scale=0.1)
                d.loc[0], d.loc[2] = g.loc[0], g.loc[2]
                dts.append(d)
        if kind == 5 and dts:  # score ties
            dts.append(perturb(rng, gts[0], scale=0.5, score=dts[0].score))
        for _ in range(int(rng.integers(0, 4))):  # false positives
            dts.append(random_object(rng, ["Car", "Pedestrian", "Cyclist"][int(rng.integers(3))]))
            dts[-1].score = float(rng.uniform(0.05, 0.8))
        for d in dts:
            d.ry = exact_shift_ry(d.ry)
            d.alpha = d.ry - math.atan2(d.loc[0], d.loc[2])
        if kind == 6 and f % 20 == 6:  # ground truth but an empty prediction file
            dts = []
        if kind == 7 and f % 20 == 7:  # predictions but no ground truth
            gts = []
        frames[fid] = (gts, dts)
    return frames


def vod_single(rng):
    """One Cyclist in the whole set, detected well; Cars to make it a normal set otherwise."""
    frames = {}
    for f in range(4):
        fid = f"{f:05d}"
        gts = [random_object(rng, "Car", far=20) for _ in range(3)]
        if f == 1:
            gts.append(random_object(rng, "Cyclist", far=15))
        dts = [perturb(rng, g, scale=0.1) for g in gts]
        for d in dts:
            d.ry = exact_shift_ry(d.ry)
        frames[fid] = (gts, dts)
    return frames


def _around(box, grow):
    """An image box enlarged by ``grow`` pixels on every side."""
    return np.asarray(box, float) + np.array([-grow, -grow, grow, grow])


def vod_dontcare(rng, n_frames=48):
    """Frames with DontCare lines in the ground truth and in the predictions (see the module docstring)."""
    classes = ["Car"] * 4 + ["Pedestrian"] * 3 + ["Cyclist"] * 3 + ["rider", "truck"]
    evaluated = ("Car", "Pedestrian", "Cyclist")
    frames = {}
    for f in range(n_frames):
        fid = f"{f * 5 + 1:05d}"
        kind = f % 8
        gts = [random_object(rng, classes[int(rng.integers(len(classes)))], far=35.0, x_range=8.0)
               for _ in range(int(rng.integers(2, 7)))]
        dts, det_of = [], {}
        for g in gts:
            if rng.random() < 0.8:
                d = perturb(rng, g, scale=float(rng.choice([0.2, 0.5, 1.0])))
                d.bbox = g.bbox + rng.normal(0, 2.0, 4)  # a good 2-D box: a 2-D true positive
                det_of[id(g)] = d
                dts.append(d)
        fps = []
        for _ in range(int(rng.integers(1, 4))):  # false positives, some of them under DontCare regions below
            d = random_object(rng, evaluated[int(rng.integers(3))], far=35.0)
            d.score = float(rng.uniform(0.3, 0.95))
            d.bbox[3] = max(d.bbox[3], d.bbox[1] + 60.0)  # tall enough to be a valid detection
            fps.append(d)
        dts += fps
        fp = fps[-1]
        valid = [g for g in gts if g.name in evaluated and g.bbox[3] - g.bbox[1] > 40]
        if kind == 0:  # a region around a false positive (forgiven in 2-D), first line of the file
            gts.insert(0, DontCare(_around(fp.bbox, 5.0)))
        elif kind == 1:  # regions covering part of false positives: intersection / detection area 0.6
            for d in fps[-2:]:
                x1, y1, x2, y2 = d.bbox
                gts.append(DontCare([x1 + 0.4 * (x2 - x1), y1 - 3.0, x2 + 3.0, y2 + 3.0]))
        elif kind == 2:  # several overlapping regions over the same false positive (forgiven once)
            gts += [DontCare(_around(fp.bbox, grow)) for grow in (2.0, 10.0, 30.0)]
        elif kind == 3 and valid:  # a small DontCare *prediction* over a valid object: an ignored detection
            g = valid[0]
            g.bbox = np.array([g.bbox[0], 500.0, g.bbox[0] + 60.0, 542.0])  # 42 px high: still valid
            if id(g) in det_of:
                det_of[id(g)].bbox = g.bbox + np.array([1.0, 0.5, -1.0, 0.5])
            dts.append(DontCare([g.bbox[0] + 0.5, 501.0, g.bbox[0] + 59.5, 540.5], score=0.99))  # 39.5 px
        elif kind == 4:  # a tall DontCare prediction over an object in the corridor: ignored there (x = -1000)
            g = random_object(rng, evaluated[f % 3], far=20.0)
            g.loc[0] = float(rng.uniform(-3.0, 3.0))
            g.bbox = image_box(g.loc, g.dims, g.ry)
            g.bbox[3] = max(g.bbox[3], g.bbox[1] + 50.0)
            gts.append(g)
            dc_score = float(rng.uniform(0.5, 1.0))
            dts.append(DontCare(_around(g.bbox, 1.0), score=dc_score))
            if f % 16 == 4:  # also detected, with a lower score than the DontCare line
                d = perturb(rng, g, scale=0.2, score=dc_score / 2)
                d.bbox = g.bbox + np.array([0.5, 0.5, -0.5, -0.5])
                dts.append(d)
        elif kind == 5:  # the same region in both files; a region over a matched detection
            box = _around(fp.bbox, 4.0)
            gts.append(DontCare(box))
            dts.append(DontCare(box, score=0.5))
            if det_of:
                gts.append(DontCare(_around(next(iter(det_of.values())).bbox, 3.0)))
        elif kind == 6:  # a small harmless DontCare prediction (over nothing), first line of the file
            dts.insert(0, DontCare([10.0, 10.0, 40.0, 30.0], score=0.7))
        elif kind == 7:  # only DontCare regions in the ground truth, false positives inside them
            gts = [DontCare(_around(d.bbox, 8.0)) for d in fps]
            dts = list(fps)
        for d in dts:
            if isinstance(d, Obj):
                d.ry = exact_shift_ry(d.ry)
                d.alpha = d.ry - math.atan2(d.loc[0], d.loc[2])
        if f % 4 == 1:  # VoD-style ground truth with a 16th column on every line
            for g in gts:
                if isinstance(g, DontCare):
                    g.trailing = "1"
                else:
                    g.score = 1.0
        frames[fid] = (gts, dts)
    return frames


def vod_self(rng, n_frames=80):
    """Ground truth copied into the predictions (distinct scores): rotated boxes on separated slots."""
    corridor = [(x, z) for x in (-3.0, 3.0) for z in (6.0, 12.0, 18.0, 24.0)]
    outside = [(x, z) for x in (-8.5, 8.5) for z in (14.0, 20.0, 26.0)]
    slots = corridor + outside
    frames = {}
    for f in range(n_frames):
        fid = f"{f * 3:05d}"
        gts = []
        for k in rng.choice(len(slots), size=6, replace=False):
            name = ("Car", "Pedestrian", "Cyclist")[int(rng.integers(3))]
            g = random_object(rng, name)
            x, z = slots[int(k)]
            g.loc[0], g.loc[2] = x + rng.uniform(-0.1, 0.1), z + rng.uniform(-0.1, 0.1)
            g.ry = float(rng.uniform(-math.pi, math.pi))
            while abs(math.sin(2 * g.ry)) < 0.05:  # rotated: not (nearly) axis-aligned
                g.ry = float(rng.uniform(-math.pi, math.pi))
            g.bbox = image_box(g.loc, g.dims, g.ry)
            g.alpha = g.ry - math.atan2(g.loc[0], g.loc[2])
            gts.append(g)
        dts = []
        for g in gts:
            d = Obj(g.name, g.loc.copy(), g.dims.copy(), g.ry, occluded=g.occluded, bbox=g.bbox.copy(),
                    alpha=g.alpha, score=float(rng.uniform(0.05, 1.0)))
            dts.append(d)
        frames[fid] = (gts, dts)
    return frames


def tj4d_mixed(rng, n_frames=40):
    classes = ["Car"] * 5 + ["Pedestrian"] * 3 + ["Cyclist"] * 3 + ["Truck"] * 2 + ["Other"]
    frames = {}
    for f in range(n_frames):
        fid = f"{70000 + f * 3:06d}"
        gts, dts = [], []
        for _ in range(int(rng.integers(0, 9))):
            g = random_object(rng, classes[int(rng.integers(len(classes)))], far=90.0, x_range=25.0)
            g.bbox, g.alpha = image_box(g.loc, g.dims, g.ry, clip=False), 0.0
            gts.append(g)
        if f % 5 == 0:  # exactly on the range edges, and at the origin (bin 2 in the released code)
            for loc in ((30.0, 0.0, 40.0), (0.0, 0.0, 70.0), (0.0, 0.0, 50.0000001), (0.0, 0.0, 0.0)):
                g = random_object(rng, ["Car", "Pedestrian", "Cyclist", "Truck"][f % 4])
                g.loc = np.array(loc)
                g.bbox, g.alpha = image_box(g.loc, g.dims, g.ry, clip=False), 0.0
                gts.append(g)
        for g in gts:
            if rng.random() < 0.75:
                d = perturb(rng, g, scale=float(rng.choice([0.3, 1.0, 2.0])))
                d.bbox = image_box(d.loc, d.dims, d.ry, clip=False)
                dts.append(d)
        for _ in range(int(rng.integers(0, 4))):
            d = random_object(rng, ["Car", "Pedestrian", "Cyclist", "Truck"][int(rng.integers(4))], far=90.0)
            d.score = float(rng.uniform(0.05, 0.8))
            dts.append(d)
        for d in dts:
            d.ry = exact_shift_ry(d.ry)
            d.alpha = d.ry - math.atan2(d.loc[0], d.loc[2])
        frames[fid] = (gts, dts)
    return frames


def write_set(root: Path, frames, drop_pred: tuple[str, ...] = (), shift_ry: float = 0.0) -> None:
    for sub in ("gt", "pred"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    for fid, (gts, dts) in frames.items():
        (root / "gt" / f"{fid}.txt").write_text("".join(g.line() + "\n" for g in gts))
        if fid not in drop_pred:
            (root / "pred" / f"{fid}.txt").write_text("".join(d.line(shift_ry) + "\n" for d in dts))


# --- running the oracle --------------------------------------------------------------------------------------
def _curves_vod(gt_annos, dt_annos, custom_method: int) -> dict:
    """eval_class curves as get_official_eval_result sets it up (classes Car, Pedestrian, Cyclist)."""
    overlap_0_7 = np.array([[0.7, 0.5, 0.5, 0.7, 0.5, 0.7]] * 3)
    overlap_0_5 = np.array([[0.7, 0.50, 0.50, 0.7, 0.50, 0.5], [0.5, 0.25, 0.25, 0.5, 0.25, 0.5],
                            [0.5, 0.25, 0.25, 0.5, 0.25, 0.5]])
    min_overlaps = np.stack([overlap_0_7, overlap_0_5], axis=0)[:, :, [0, 1, 2]]
    out = {}
    for metric, name in ((0, "2d"), (1, "bev"), (2, "3d")):
        ret = koe.eval_class(gt_annos, dt_annos, [0, 1, 2], [0], metric, min_overlaps, compute_aos=metric == 0,
                             custom_method=custom_method)
        for j, cls in enumerate(("Car", "Pedestrian", "Cyclist")):
            entry = {"precision": ret["precision"][j, 0, 1].tolist(), "recall": ret["recall"][j, 0, 1].tolist()}
            if metric == 0:
                entry["orientation"] = ret["orientation"][j, 0, 1].tolist()
            out[f"{cls}/{name}"] = entry
    return out


def run_vod(root: Path) -> dict:
    pred = str(root / "pred")
    ids = koe_frame_list(pred)
    out = {}
    for version in ("head", "legacy"):
        use_version(version)
        official = Evaluation(str(root / "gt")).evaluate(result_path=pred, current_class=[0, 1, 2])
        dt = ec.get_label_annotations(pred, ids)
        gt = ec.get_label_annotations(str(root / "gt"), ids)
        out[version] = {
            "official": {r: {k: float(v) for k, v in d.items()} for r, d in official.items()},
            "curves": {"entire_area": _curves_vod(gt, dt, 0), "roi": _curves_vod(gt, dt, 3)},
        }
    use_version("legacy")
    return out


def koe_frame_list(folder: str) -> list[str]:
    from vod import get_frame_list_from_folder

    return get_frame_list_from_folder(folder)


def cross_check_preshift(root: Path, frames, drop_pred, head: dict) -> None:
    """The wheel on detections with ``rotation_y - 0.01`` must equal ``head`` on the originals (bev, 3d)."""
    tmp = root.parent / (root.name + "_preshift_tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    write_set(tmp, frames, drop_pred, shift_ry=0.01)
    use_version("legacy")
    ids = koe_frame_list(str(tmp / "pred"))
    dt = ec.get_label_annotations(str(tmp / "pred"), ids)
    gt = ec.get_label_annotations(str(tmp / "gt"), ids)
    for region, method in (("entire_area", 0), ("roi", 3)):
        got = _curves_vod(gt, dt, method)
        for key, entry in got.items():
            if key.endswith("/2d"):
                continue  # the image-box shift is not pre-applied (it would move the 40 px height test)
            assert entry["precision"] == head["curves"][region][key]["precision"], (region, key)
    shutil.rmtree(tmp)
    print(f"  cross-check ok: wheel(rotation_y - 0.01) == head on {root.name} (bev, 3d)")


# TJ4D: the released eval.py runs the same matching as the devkit; only clean_data, the IoU sets and the AP
# formula differ. The devkit's machinery is reused with clean_data replaced by the released rules.
TJ4D_CLASS_NAMES = ["car", "pedestrian", "cyclist", "truck"]


def tj4d_clean_data(gt_anno, dt_anno, current_class, difficulty, roi_clean=False):
    name = TJ4D_CLASS_NAMES[current_class]
    dc_bboxes, ignored_gt, ignored_dt = [], [], []
    num_valid_gt = 0
    for i in range(len(gt_anno["name"])):
        x, y, z = gt_anno["location"][i]
        r = (x ** 2 + y ** 2 + z ** 2) ** 0.5
        level = 0 if 0 < r <= 50 else (1 if 50 < r <= 70 else 2)
        is_cls = gt_anno["name"][i].lower() == name
        if is_cls and not level > difficulty:
            ignored_gt.append(0)
            num_valid_gt += 1
        elif is_cls:
            ignored_gt.append(1)
        else:
            ignored_gt.append(-1)
        if gt_anno["name"][i] == "DontCare":
            dc_bboxes.append(gt_anno["bbox"][i])
    for i in range(len(dt_anno["name"])):
        ignored_dt.append(0 if dt_anno["name"][i].lower() == name else -1)
    return num_valid_gt, ignored_gt, ignored_dt, dc_bboxes


def run_tj4d(root: Path) -> dict:
    use_version("head")
    original = koe.clean_data
    koe.clean_data = tj4d_clean_data
    try:
        pred = str(root / "pred")
        ids = koe_frame_list(pred)
        dt = ec.get_label_annotations(pred, ids)
        gt = ec.get_label_annotations(str(root / "gt"), ids)
        min_overlaps = np.stack([np.full((3, 4), 0.5), np.full((3, 4), 0.25)], axis=0)
        out: dict = {"within_50m": {}, "within_70m": {}, "all": {}}
        for metric, mname in ((0, "2d"), (1, "bev"), (2, "3d")):
            ret = koe.eval_class(gt, dt, [0, 1, 2, 3], [0, 1, 2], metric, min_overlaps, compute_aos=metric == 0)
            for j, cls in enumerate(("Car", "Pedestrian", "Cyclist", "Truck")):
                k = 0 if cls in ("Car", "Truck") else 1  # the paper's per-class IoU: strict / loose set
                for lvl, region in enumerate(("within_50m", "within_70m", "all")):
                    entry = {"precision": ret["precision"][j, lvl, k].tolist(),
                             "recall": ret["recall"][j, lvl, k].tolist()}
                    if metric == 0:
                        entry["orientation"] = ret["orientation"][j, lvl, k].tolist()
                    out[region][f"{cls}/{mname}"] = entry
        return out
    finally:
        koe.clean_data = original
        use_version("legacy")


def iou_pairs(rng, path: Path) -> None:
    n_gt, n_dt = 40, 60
    gt = np.array([[rng.uniform(-8, 8), rng.uniform(1, 2), rng.uniform(3, 30), rng.uniform(0.5, 5),
                    rng.uniform(1, 2), rng.uniform(0.5, 2), rng.uniform(-math.pi, math.pi)] for _ in range(n_gt)])
    src = rng.integers(0, n_gt, n_dt)
    dt = gt[src] + rng.normal(0, 1, (n_dt, 7)) * np.array([0.4, 0.1, 0.4, 0.3, 0.1, 0.2, 0.3])
    dt[:, 3:6] = np.abs(dt[:, 3:6]) + 0.05
    gt[src[5:10], 6] = 0.0
    dt[:10] = gt[src[:10]]  # bit-identical pairs: rotated (the devkit's float32 quirk) and axis-aligned
    gtb = np.array([image_box(g[:3], g[[4, 5, 3]], g[6]) for g in gt])
    dtb = np.array([image_box(d[:3], d[[4, 5, 3]], d[6]) for d in dt])
    bev = rotate_iou_cpu.rotate_iou_eval(dt[:, [0, 2, 3, 5, 6]], gt[:, [0, 2, 3, 5, 6]], -1)
    d3 = koe.d3_box_overlap(dt, gt)
    d2 = koe.image_box_overlap(dtb, gtb)
    np.savez_compressed(path, gt=gt, dt=dt, gt_bbox=gtb, dt_bbox=dtb, bev=bev, d3=d3, d2=d2)


def threshold_cases(rng) -> list:
    cases = []
    for n_gt in (1, 2, 3, 7, 39, 40, 41, 100, 333):
        n = int(rng.integers(0, n_gt + 1)) if n_gt > 3 else n_gt
        scores = rng.uniform(0, 1, n).round(3)
        cases.append({"scores": scores.tolist(), "num_gt": n_gt,
                      "thresholds": [float(t) for t in koe.get_thresholds(scores.copy(), n_gt)]})
    return cases


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("tests/eval/data"))
    ap.add_argument("--seed", type=int, default=20240613)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    out = args.out
    goldens: dict = {"devkit": "vod-tudelft 1.0.3 (legacy) and its HEAD variant (head)", "seed": args.seed}

    mixed = vod_mixed(rng)
    drop = (sorted(mixed)[5],)  # a ground-truth frame without a prediction file
    shutil.rmtree(out / "vod_mixed", ignore_errors=True)
    write_set(out / "vod_mixed", mixed, drop)
    print("vod_mixed:", len(mixed), "frames,", sum(len(g) for g, _ in mixed.values()), "objects")
    goldens["vod_mixed"] = run_vod(out / "vod_mixed")
    goldens["vod_mixed"]["dropped_prediction"] = list(drop)
    cross_check_preshift(out / "vod_mixed", mixed, drop, goldens["vod_mixed"]["head"])

    single = vod_single(rng)
    shutil.rmtree(out / "vod_single", ignore_errors=True)
    write_set(out / "vod_single", single)
    goldens["vod_single"] = run_vod(out / "vod_single")

    tj = tj4d_mixed(rng)
    shutil.rmtree(out / "tj4d_mixed", ignore_errors=True)
    write_set(out / "tj4d_mixed", tj)
    print("tj4d_mixed:", len(tj), "frames,", sum(len(g) for g, _ in tj.values()), "objects")
    goldens["tj4d_mixed"] = run_tj4d(out / "tj4d_mixed")

    goldens["thresholds"] = threshold_cases(rng)
    iou_pairs(rng, out / "iou_pairs.npz")

    # Later sets draw from their own generators, so that adding them left the sets above unchanged.
    dc = vod_dontcare(np.random.default_rng(args.seed + 1))
    shutil.rmtree(out / "vod_dontcare", ignore_errors=True)
    write_set(out / "vod_dontcare", dc)
    print("vod_dontcare:", len(dc), "frames,", sum(isinstance(g, DontCare) for gs, _ in dc.values() for g in gs),
          "DontCare ground-truth lines,", sum(isinstance(d, DontCare) for _, ds in dc.values() for d in ds),
          "DontCare prediction lines")
    goldens["vod_dontcare"] = run_vod(out / "vod_dontcare")

    own = vod_self(np.random.default_rng(args.seed + 2))
    shutil.rmtree(out / "vod_self", ignore_errors=True)
    write_set(out / "vod_self", own)
    goldens["vod_self"] = run_vod(out / "vod_self")
    print("vod_self: official (head) entire_area", {k: round(v, 4) for k, v in
                                                   goldens["vod_self"]["head"]["official"]["entire_area"].items()})
    (out / "goldens.json").write_text(json.dumps(goldens, separators=(",", ":")) + "\n")
    print("wrote", out / "goldens.json")


if __name__ == "__main__":
    main()
