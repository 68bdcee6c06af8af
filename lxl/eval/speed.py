"""Evaluation speed on a View-of-Delft-sized validation set.

    python -m lxl.eval.speed [--frames 1296] [--gt 20] [--dets 50] [--repeat 3] [--disk] [--iou exact]

Generates a seeded random set (radar-frame boxes turned into KITTI labels with :mod:`lxl.eval.export`),
evaluates it with the VoD protocol (both regions, Car / Pedestrian / Cyclist, 3-D and BEV) ``--repeat``
times and prints the median wall time.

* default: the in-memory :func:`lxl.eval.evaluate_labels`, timed inside this process;
* ``--disk``: the label files are written to a temporary folder and the *whole* ``lxl-kitti-eval`` process is
  timed (``python -m lxl.eval.cli --gt ... --pred ... --quiet``, started ``--repeat`` times): interpreter
  start, imports, parsing, evaluation and exit -- what a user waits for.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from lxl.data.kitti import KittiLabels, format_label_line
from lxl.eval import metric_names as mn
from lxl.eval.api import evaluate_labels
from lxl.eval.export import FramePredictions, frame_filename, predictions_to_labels

# A View-of-Delft-like calibration: P2 of the dataset, radar 0.5 m below the camera, axes swapped.
VOD_P2 = np.array([[1495.468642, 0.0, 961.272442, 0.0], [0.0, 1495.468642, 624.89592, 0.0], [0.0, 0.0, 1.0, 0.0]])
CAM_T_RADAR = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.5], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
IMAGE_SIZE = (1936, 1216)
CLASSES = ("Car", "Pedestrian", "Cyclist", "rider", "bicycle", "truck")
CLASS_P = (0.35, 0.3, 0.15, 0.08, 0.08, 0.04)
SIZES = np.array([[4.2, 1.8, 1.55], [0.7, 0.65, 1.7], [1.8, 0.7, 1.7], [0.7, 0.6, 1.6], [1.7, 0.6, 1.1],
                  [8.0, 2.5, 3.2]])  # (l, w, h) per class


def _random_boxes(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 7) radar boxes inside the camera's field of view and (n,) class indices."""
    cls = rng.choice(len(CLASSES), size=n, p=CLASS_P)
    lwh = SIZES[cls] * rng.uniform(0.9, 1.1, (n, 3))
    x = rng.uniform(3.0, 50.0, n)
    y = rng.uniform(-0.6, 0.6, n) * x
    z = lwh[:, 2] / 2 - 1.0  # standing on the ground 1 m below the radar
    yaw = rng.uniform(-np.pi, np.pi, n)
    return np.column_stack([x, y, z, lwh, yaw]), cls


def make_vod_like_set(
    n_frames: int = 1296, n_gt: int = 20, n_dets: int = 50, seed: int = 0
) -> tuple[dict[str, KittiLabels], dict[str, KittiLabels]]:
    """Seeded ground truth and predictions ``{frame id: KittiLabels}`` with about ``n_gt`` / ``n_dets``
    objects a frame (80 % of the ground truth detected with noise, the rest false positives)."""
    rng = np.random.default_rng(seed)
    gt, pred = {}, {}
    for f in range(n_frames):
        fid = frame_filename(f, "vod")[:-4]
        boxes, cls = _random_boxes(rng, int(rng.integers(n_gt - 5, n_gt + 6)))
        names = [CLASSES[c] for c in cls]
        g = predictions_to_labels(FramePredictions(boxes, np.ones(len(boxes)), names, VOD_P2, CAM_T_RADAR,
                                                   IMAGE_SIZE))
        gt[fid] = dataclasses.replace(g, score=None, truncated=np.zeros(len(g)), occluded=np.zeros(len(g), np.int64))
        hit = rng.random(len(boxes)) < 0.8
        det = boxes[hit] + rng.normal(0, 1, (int(hit.sum()), 7)) * np.array([0.25, 0.25, 0.05, 0.1, 0.05, 0.05, 0.1])
        det_names = [n for n, h in zip(names, hit) if h]
        n_fp = max(0, int(rng.integers(n_dets - 5, n_dets + 6)) - len(det))
        fp, fp_cls = _random_boxes(rng, n_fp)
        all_boxes = np.concatenate([det, fp])
        all_names = det_names + [CLASSES[c] for c in fp_cls]
        scores = np.concatenate([rng.uniform(0.3, 1.0, len(det)), rng.uniform(0.0, 0.7, n_fp)])
        pred[fid] = predictions_to_labels(FramePredictions(all_boxes, scores, all_names, VOD_P2, CAM_T_RADAR,
                                                           IMAGE_SIZE))
    return gt, pred


def write_label_dir(folder: Path, labels: dict[str, KittiLabels]) -> None:
    """Write ``{frame id: KittiLabels}`` as KITTI files (with the score column where present)."""
    folder.mkdir(parents=True, exist_ok=True)
    for fid, lab in labels.items():
        lines = [
            format_label_line(lab.names[i], lab.truncated[i], int(lab.occluded[i]), lab.alpha[i], lab.bbox[i],
                              lab.dims_hwl[i], lab.location[i], lab.rotation_y[i],
                              None if lab.score is None else lab.score[i])
            for i in range(len(lab))
        ]
        (folder / f"{fid}.txt").write_text("".join(line + "\n" for line in lines))


def time_cli(gt_dir: Path, pred_dir: Path, out: Path, repeat: int = 3, iou: str = mn.IOU_OFFICIAL,
             ) -> tuple[list[float], dict]:
    """Wall time of ``repeat`` whole ``python -m lxl.eval.cli`` processes on the folders, and the result.

    Raises:
        RuntimeError: a run exits with a non-zero status (its stderr is included).
    """
    cmd = [sys.executable, "-m", "lxl.eval.cli", "--gt", str(gt_dir), "--pred", str(pred_dir), "--protocol", "vod",
           "--quiet", "--out", str(out), "--iou", iou]
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        times.append(time.perf_counter() - t)
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} exited with {proc.returncode}: {proc.stderr.strip()}")
    return times, json.loads(out.read_text())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m lxl.eval.speed", description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=1296)
    ap.add_argument("--gt", type=int, default=20, help="ground-truth objects per frame (about)")
    ap.add_argument("--dets", type=int, default=50, help="detections per frame (about)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--disk", action="store_true",
                    help="time the whole lxl-kitti-eval process on written files (start-up, imports and parsing "
                         "included)")
    ap.add_argument("--iou", choices=list(mn.IOU_MODES), default=mn.IOU_OFFICIAL)
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error("--repeat must be at least 1")
    t0 = time.perf_counter()
    gt, pred = make_vod_like_set(args.frames, args.gt, args.dets, args.seed)
    n_gt = sum(len(v) for v in gt.values())
    n_dt = sum(len(v) for v in pred.values())
    print(f"generated {args.frames} frames, {n_gt} ground-truth objects, {n_dt} detections "
          f"in {time.perf_counter() - t0:.1f} s")
    with tempfile.TemporaryDirectory() as tmp:
        if args.disk:
            write_label_dir(Path(tmp) / "gt", gt)
            write_label_dir(Path(tmp) / "pred", pred)
            times, res = time_cli(Path(tmp) / "gt", Path(tmp) / "pred", Path(tmp) / "result.json", args.repeat,
                                  args.iou)
            what = "lxl-kitti-eval, whole process (python -m lxl.eval.cli)"
        else:
            times = []
            for _ in range(args.repeat):
                t = time.perf_counter()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    res = evaluate_labels(gt, pred, "vod", iou=args.iou)
                times.append(time.perf_counter() - t)
            what = "evaluate_labels (in memory)"
    print(f"{what}: runs {', '.join(f'{t:.2f}' for t in times)} s; median of {len(times)} "
          f"{statistics.median(times):.2f} s")
    print(f"entire_area mAP_3d {res['entire_area']['mAP_3d']:.2f}, roi mAP_3d {res['roi']['mAP_3d']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
