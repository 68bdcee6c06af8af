"""Data-loading benchmark: decode time of one VoD-size frame and DataLoader throughput.

    python -m lxl.data.throughput [--frames 8] [--repeats 5] [--workers 2]

Protocol: a synthetic VoD dataset at the real camera size (1936x1216 JPEG, 5-scan radar) is generated in a
temporary folder; "decode" is one ``reader[i]`` (JPEG decode + radar + calib + label parsing), median and
min/max over ``repeats`` passes over all frames, after one warm-up pass; "pipeline" adds the training
transforms and collate through a ``DataLoader`` with ``--workers`` persistent workers, batch 2, after a
warm-up epoch that starts them.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from lxl.data.readers import open_dataset
from lxl.data.synthetic import VOD_NATIVE_SIZE, SynthConfig, generate_dataset
from lxl.data.torch_data import Collate, FrameDataset
from lxl.data.transforms import ClassFilter, Compose, FieldOfViewFilter, PointRangeFilter, RandomFlipY


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        root = generate_dataset(Path(tmp) / "vod", SynthConfig(frames=args.frames, seed=0, image_size=VOD_NATIVE_SIZE,
                                                               val_fraction=0.0), progress=False)
        ds = open_dataset(root, "vod", split="train")
        for i in range(len(ds)):
            ds[i]
        per_frame = []
        for _ in range(args.repeats):
            for i in range(len(ds)):
                t0 = time.perf_counter()
                ds[i]
                per_frame.append((time.perf_counter() - t0) * 1e3)
        pipe = Compose([PointRangeFilter((0, -25.6, -3, 51.2, 25.6, 2)), FieldOfViewFilter(),
                        ClassFilter(("Car", "Pedestrian", "Cyclist")), RandomFlipY(0.5)])
        fds = FrameDataset(ds, pipe)
        dl = DataLoader(fds, batch_size=2, num_workers=args.workers, persistent_workers=args.workers > 0,
                        collate_fn=Collate(("Car", "Pedestrian", "Cyclist")))
        sum(b.batch_size for b in dl)  # warm-up epoch: starts the workers
        rates = []
        for _ in range(max(2, args.repeats // 2)):
            t0 = time.perf_counter()
            n = sum(b.batch_size for b in dl)
            rates.append(n / (time.perf_counter() - t0))
    print(f"data loading, torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"{args.frames} frames of 1936x1216 JPEG + 5-scan radar")
    print(f"{'what':<34}{'median':>10}{'min':>10}{'max':>10}")
    print(f"{'decode one frame (ms)':<34}{statistics.median(per_frame):>10.1f}{min(per_frame):>10.1f}"
          f"{max(per_frame):>10.1f}")
    print(f"{f'pipeline, {args.workers} workers (frames/s)':<34}{statistics.median(rates):>10.1f}"
          f"{min(rates):>10.1f}{max(rates):>10.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
