"""Benchmark of ``lxl-report``'s statistics: the paired cluster bootstrap of a whole ablation table.

What is timed (:func:`bench_bootstrap`) is the report's own code path once its runs are selected: reading every
run's prediction files, the ground truth and the sequence tags and matching them per frame
(:func:`lxl.report.predictions.load_evidence`), then the bootstrap of every difference (row - reference, both
regions; :func:`lxl.report.stats.bootstrap_table`), on synthetic label sets shaped like a trained model's output
(:func:`synthetic_run`): KITTI ground truth in the camera frame and, per frame and class, jittered detections of
most objects plus low-scoring false positives, as the detector's top-K after NMS writes them. The table is
``rows x seeds`` runs on the same frames; rows differ in detection quality, seeds in their random draws.

Imports no torch: the report's path does not need it.
"""

from __future__ import annotations

import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from lxl.data.kitti import KittiLabels

# Class sizes (h, w, l in metres) of the synthetic objects.
_DIMS = {"Car": (1.55, 1.8, 4.2), "Pedestrian": (1.75, 0.6, 0.7), "Cyclist": (1.7, 0.7, 1.8),
         "Truck": (3.2, 2.5, 9.0)}
_CLASSES = {"vod": ("Car", "Pedestrian", "Cyclist"), "tj4d": ("Car", "Pedestrian", "Cyclist", "Truck")}
_FOCAL = 1000.0  # pixels: image box height = focal * h / z
_MAX_Z = {"vod": 50.0, "tj4d": 80.0}
BOOTSTRAP_UNITS = ("sequence", "frame")  # what is resampled: whole sequences (the report's case), or frames


def _labels(names, loc, hwl, ry, occluded, score=None) -> KittiLabels:
    k = len(names)
    if not k:
        return KittiLabels.empty(with_score=score is not None)
    z = np.maximum(loc[:, 2], 1.0)
    u = 960.0 + _FOCAL * loc[:, 0] / z
    v = 600.0 + _FOCAL * loc[:, 1] / z
    hh, ww = _FOCAL * hwl[:, 0] / z, _FOCAL * np.maximum(hwl[:, 1], hwl[:, 2]) / z
    bbox = np.round(np.column_stack([u - ww / 2, v - hh, u + ww / 2, v]), 4)
    return KittiLabels(names=tuple(names), truncated=np.zeros(k), occluded=np.asarray(occluded, np.int64),
                       alpha=np.round(ry - np.arctan2(loc[:, 0], z), 6), bbox=bbox, dims_hwl=np.round(hwl, 6),
                       location=np.round(loc, 6), rotation_y=np.round(ry, 6),
                       score=None if score is None else np.round(score, 4), lines=np.arange(1, k + 1))


def synthetic_ground_truth(frames: int, seed: int, protocol: str = "vod", objects_per_frame: float = 7.0,
                           frames_per_sequence: int = 20) -> tuple[dict[str, KittiLabels], dict[str, str]]:
    """``(gt, sequence)``: ground truth of ``frames`` frames (classes of the protocol; for VoD also some
    ``rider`` and ``DontCare`` lines, occluded and far objects that the protocol ignores) and each frame's
    sequence name (consecutive frames, ``frames_per_sequence`` a sequence)."""
    rng = np.random.default_rng(seed)
    classes = _CLASSES[protocol]
    gt, seq = {}, {}
    for i in range(frames):
        n = rng.poisson(objects_per_frame)
        names = list(rng.choice(classes, n, p=None))
        if protocol == "vod":
            names += ["rider"] * rng.binomial(2, 0.3)
        k = len(names)
        loc = np.column_stack([rng.uniform(-15, 15, k), rng.normal(1.6, 0.1, k), rng.uniform(3, _MAX_Z[protocol], k)])
        hwl = np.asarray([_DIMS.get(c, _DIMS["Pedestrian"]) for c in names]).reshape(k, 3)
        hwl = hwl * rng.uniform(0.9, 1.1, (k, 3))
        ry = rng.uniform(-np.pi, np.pi, k)
        occ = rng.choice([0, 1, 2, 3, 5], k, p=[0.5, 0.2, 0.15, 0.1, 0.05])
        lab = _labels(names, loc, hwl, ry, occ)
        if protocol == "vod" and rng.random() < 0.3:  # a DontCare region, written as the standard form
            dc = KittiLabels(("DontCare",), np.array([-1.0]), np.array([-1]), np.array([-10.0]),
                             np.array([[100.0, 500.0, 300.0, 650.0]]), -np.ones((1, 3)), np.full((1, 3), -1000.0),
                             np.array([-10.0]), None, np.array([k + 1]))
            lab = _concat([lab, dc])
        fid = f"{i:05d}" if protocol == "vod" else f"{i:06d}"
        gt[fid] = lab
        seq[fid] = str(i // frames_per_sequence)
    return gt, seq


def _concat(parts: list[KittiLabels]) -> KittiLabels:
    parts = [p for p in parts if len(p)]
    if not parts:
        return KittiLabels.empty()
    score = None if any(p.score is None for p in parts) else np.concatenate([p.score for p in parts])
    return KittiLabels(sum((p.names for p in parts), ()), *(np.concatenate([getattr(p, f) for p in parts]) for f in
                       ("truncated", "occluded", "alpha", "bbox", "dims_hwl", "location", "rotation_y")),
                       score, np.arange(1, sum(len(p) for p in parts) + 1))


def synthetic_run(gt: dict[str, KittiLabels], seed: int, protocol: str = "vod", recall: float = 0.8,
                  jitter: float = 0.3, fp_per_class: float = 25.0) -> dict[str, KittiLabels]:
    """Predictions like a trained detector's: each object found with probability ``recall`` (centre jittered by
    ``jitter`` metres times a range factor, sizes and heading perturbed, sometimes twice or with the wrong class),
    plus ``fp_per_class`` (Poisson) low-scoring false positives per class and frame; scores rounded to 4
    decimals (as written), so that ties across frames occur."""
    rng = np.random.default_rng(seed)
    classes = _CLASSES[protocol]
    out = {}
    for fid, lab in gt.items():
        objs = [i for i, n in enumerate(lab.names) if n in classes]
        found = [i for i in objs if rng.random() < recall]
        found += [i for i in found if rng.random() < 0.1]  # duplicates
        k = len(found)
        names = [lab.names[i] if rng.random() > 0.05 else str(rng.choice(classes)) for i in found]
        loc = lab.location[found] if k else np.zeros((0, 3))
        scale = 1.0 + (loc[:, 2] / 40.0 if k else 0.0)
        loc = loc + rng.normal(0.0, jitter, (k, 3)) * np.c_[scale, 0.3 * scale, scale] if k else loc
        hwl = lab.dims_hwl[found] * rng.uniform(0.85, 1.15, (k, 3)) if k else np.zeros((0, 3))
        ry = lab.rotation_y[found] + rng.normal(0.0, 0.15, k) if k else np.zeros(0)
        score = np.clip(rng.beta(5, 2, k), 0.1, 1.0)
        n_fp = rng.poisson(fp_per_class, len(classes))
        fp_names = [c for c, n in zip(classes, n_fp) for _ in range(n)]
        m = len(fp_names)
        fp_loc = np.column_stack([rng.uniform(-20, 20, m), rng.normal(1.6, 0.2, m),
                                  rng.uniform(2, _MAX_Z[protocol], m)])
        fp_hwl = np.asarray([_DIMS[c] for c in fp_names]).reshape(m, 3) * rng.uniform(0.8, 1.2, (m, 3))
        fp_score = np.clip(rng.beta(1.2, 6, m), 0.1, 1.0)
        out[fid] = _labels(names + fp_names, np.vstack([loc, fp_loc]), np.vstack([hwl, fp_hwl]),
                           np.concatenate([ry, rng.uniform(-np.pi, np.pi, m)]), np.full(k + m, -1),
                           np.concatenate([score, fp_score]))
    return out


def synthetic_table(rows: int, seeds: int, frames: int, protocol: str = "vod", seed: int = 0):
    """``(gt, sequence, runs)``: ``runs[(row name, seed)]`` = predictions; row r has recall ``0.6 + 0.03 r``."""
    gt, seq = synthetic_ground_truth(frames, seed, protocol)
    runs = {}
    for r in range(rows):
        for s in range(seeds):
            runs[(f"row{r}", s)] = synthetic_run(gt, 1000 * (seed + 1) + 100 * r + s, protocol,
                                                 recall=0.6 + 0.03 * r)
    return gt, seq, runs


def write_table(folder: Path, gt: dict[str, KittiLabels], sequences: dict[str, str],
                runs: dict[tuple[str, int], dict[str, KittiLabels]], protocol: str = "vod") -> tuple[Path, dict]:
    """The table on disk as ``lxl-sweep`` leaves it: a dataset in the real layout (split file ``val``, labels,
    ``sequence`` tags) and one run folder per run with its ``predictions/``. Returns ``(dataset root,
    {(row, seed): run folder})``."""
    from lxl.data.kitti import format_label_line

    def write(d: Path, labels: dict[str, KittiLabels]) -> None:
        d.mkdir(parents=True, exist_ok=True)
        for fid, lab in labels.items():
            lines = [format_label_line(lab.names[i], lab.truncated[i], lab.occluded[i], lab.alpha[i], lab.bbox[i],
                                       lab.dims_hwl[i], lab.location[i], lab.rotation_y[i],
                                       None if lab.score is None else lab.score[i]) for i in range(len(lab))]
            (d / f"{fid}.txt").write_text("".join(line + "\n" for line in lines))

    root = folder / "dataset"
    base = root / "lidar" if protocol == "vod" else root
    write(base / "training" / "label_2", gt)
    (base / "training" / "tags").mkdir(parents=True)
    for fid, s in sequences.items():
        (base / "training" / "tags" / f"{fid}.json").write_text(json.dumps({"sequence": s}))
    (base / "ImageSets").mkdir(parents=True)
    (base / "ImageSets" / "val.txt").write_text("".join(f"{f}\n" for f in gt))
    dirs = {}
    for (row, seed), pred in runs.items():
        dirs[(row, seed)] = folder / "runs" / f"{row}-s{seed}"
        write(dirs[(row, seed)] / "predictions", pred)
    return root, dirs


def bench_bootstrap(rows: int = 8, seeds: int = 3, frames: int = 300, resamples: int = 1000, repeats: int = 3,
                    protocol: str = "vod", unit: str = "sequence") -> dict:
    """Seconds of ``lxl-report``'s paired differences for a ``rows x seeds`` table (median of ``repeats``).

    Each repeat does what the report does once its runs are selected (:func:`lxl.report.cli.paired_differences`):
    read every run's prediction files and the ground truth and tags (:func:`lxl.report.predictions.load_evidence`,
    the per-frame matching included), then bootstrap every row's difference to two references in the protocol's
    two report regions (:func:`lxl.report.stats.bootstrap_table`). ``unit="frame"``: the frames have no sequence
    tag, so frames are resampled (the most clusters, the slowest case).
    """
    from lxl.eval.metric_names import PROTOCOL_REGIONS, map_key
    from lxl.report.predictions import load_evidence
    from lxl.report.stats import bootstrap_table
    from lxl.report.tables import RunRecord

    if unit not in BOOTSTRAP_UNITS:
        raise ValueError(f"unit: expected one of {BOOTSTRAP_UNITS}, got {unit!r}")
    gt, seq, runs = synthetic_table(rows, seeds, frames, protocol)
    regions = list(PROTOCOL_REGIONS[protocol])[:2]
    metrics = [f"{r}/{map_key('3d')}" for r in regions]
    row_names = sorted({r for r, _ in runs})
    pairs = [(row, ref) for ref in row_names[:2] for row in row_names if row != ref]
    times, result, load_s = [], None, []
    with tempfile.TemporaryDirectory() as tmp:
        root, dirs = write_table(Path(tmp), gt, seq if unit == "sequence" else {}, runs, protocol)
        params = {"dataset.kind": protocol, "dataset.root": str(root), "dataset.val_split": "val"}
        records = [RunRecord(f"{row}-{seed}", row, seed, {}, None, params, {"run_dir": str(d)})
                   for (row, seed), d in dirs.items()]
        for _ in range(repeats):
            t0 = time.perf_counter()
            ev = load_evidence(records, metrics)
            t1 = time.perf_counter()
            result = bootstrap_table(ev.gt, {}, pairs, metrics, protocol, sequences=ev.sequences,
                                     resamples=resamples, seed=0, tables=ev.tables)
            times.append(time.perf_counter() - t0)
            load_s.append(t1 - t0)
    return {"seconds_median": statistics.median(times), "seconds_min": min(times), "seconds_max": max(times),
            "repeats": repeats, "rows": rows, "seeds": seeds, "runs": len(runs), "frames": frames,
            "resamples": resamples, "regions": regions, "differences": len(result.differences),
            "unit": result.unit, "clusters": result.clusters, "protocol": protocol,
            "gt_lines": sum(len(g) for g in gt.values()),
            "detections_per_run": round(statistics.fmean(sum(len(p) for p in r.values()) for r in runs.values())),
            "matching_seconds": statistics.median(load_s),
            "resampling_seconds": statistics.median(t - s for t, s in zip(times, load_s))}
