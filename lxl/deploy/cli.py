"""``lxl-export``: write a trained LXL / LXL-R checkpoint as ONNX and check onnxruntime against torch on a frame.

    lxl-export outputs/<run>/checkpoints/best.pt --out lxl.onnx [--frame ID] [--split val] [--dataset-root DIR]

The model and data settings come from the config stored in the checkpoint. The graph is traced on one frame of the
checkpoint's dataset (``--frame``, default the split's first): its image size becomes the graph's; the calibration
is an input (:mod:`lxl.deploy.onnx` says where the graph starts and ends). The graph is written under a temporary name
beside ``--out``; the frame is run through onnxruntime and torch, and the command prints the largest relative
difference of the head maps and whether the detections agree. Only a graph within ``--tolerance`` with the same
detections is moved to ``--out``; otherwise it is deleted and the command fails (exit 1). An existing ``--out`` is
never overwritten.
"""

from __future__ import annotations

import argparse
import errno
import os
import sys
from pathlib import Path

from lxl.errors import ConfigError, DataFormatError


def _parser() -> argparse.ArgumentParser:
    from lxl import __version__

    ap = argparse.ArgumentParser(prog="lxl-export", description=__doc__.split("\n")[0])
    ap.add_argument("--version", action="version", version=f"lxl {__version__}")
    ap.add_argument("checkpoint", help="an lxl-train checkpoint (e.g. outputs/<run>/checkpoints/best.pt)")
    ap.add_argument("--out", required=True, help="the ONNX file to write (must not exist)")
    ap.add_argument("--split", default="val", help="split of the checkpoint's dataset the example frame is from")
    ap.add_argument("--frame", default=None, help="frame id of the example frame (default: the split's first)")
    ap.add_argument("--dataset-root", default=None, help="the dataset's folder, if not the checkpoint's")
    ap.add_argument("--tolerance", type=float, default=1e-4, help="largest relative difference accepted")
    return ap


def load(checkpoint: str | Path, dataset_root: str | None = None):
    """(model in eval mode, its config, the feature statistics) of an lxl-train checkpoint."""
    from lxl.deploy.load import load_checkpoint

    return load_checkpoint(checkpoint, dataset_root)


def example_batch(cfg, split: str, frame: str | None, stats: dict):
    """A batch of the one frame (``frame``, else the split's first), as lxl-eval loads it."""
    from lxl.data.pipeline import build_dataset
    from lxl.data.torch_data import Collate

    ds = build_dataset(cfg, split, False, stats)
    ids = list(ds.reader.frame_ids)
    if not ids:
        raise ConfigError("--split", "a split with frames", f"{split}: empty")
    if frame is not None and frame not in ids:
        raise ConfigError("--frame", f"a frame id of split {split!r} (e.g. {ids[0]})", frame)
    i = ids.index(frame) if frame is not None else 0
    return Collate(tuple(cfg.dataset.classes), with_images=ds.reader.images)([ds[i]])


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    out = Path(args.out).expanduser()
    try:
        if out.exists() or out.is_symlink():
            raise ConfigError("--out", "a path where no file exists (lxl-export never overwrites)", str(out))
        if not out.parent.is_dir():  # a failed export must leave nothing behind, folders included
            raise ConfigError("--out", "a file in an existing folder", str(out))
        try:
            import onnx  # noqa: F401
            import onnxruntime  # noqa: F401
        except ImportError:
            raise ConfigError("lxl-export", "onnx and onnxruntime installed (pip install 'lxl[deploy]')",
                              "not installed") from None
        import json

        from omegaconf import OmegaConf

        from lxl.deploy.load import CONFIG_KEY, STATS_KEY
        from lxl.deploy.onnx import (
            TASK_FIELDS,
            ExportError,
            OnnxDetector,
            export,
            max_relative_error,
            same_detections,
            torch_task_outputs,
        )

        model, cfg, stats = load(args.checkpoint, args.dataset_root)
        batch = example_batch(cfg, args.split, args.frame, stats)
    except (ConfigError, DataFormatError) as e:
        print(f"lxl-export: error: {e}", file=sys.stderr, flush=True)
        return 2
    # The graph is written under a temporary name beside --out and checked there; only a file that passes the
    # parity check is moved to --out (never over an existing file), so a failed export leaves nothing behind.
    unchecked = out.with_name(f".{out.name}.unchecked-{os.getpid()}")
    try:
        try:  # the config and statistics make the file self-contained (lxl-predict runs it with nothing else)
            spec = export(model, batch, unchecked, metadata={"checkpoint": str(Path(args.checkpoint).resolve()),
                                                             "view_transform": str(cfg.view_transform.name),
                                                             "model": str(cfg.model.name),
                                                             CONFIG_KEY: OmegaConf.to_yaml(cfg),
                                                             STATS_KEY: json.dumps(stats)})
        except ExportError as e:
            print(f"lxl-export: error: {ConfigError('checkpoint', 'a model lxl-export writes', str(e))}",
                  file=sys.stderr, flush=True)
            return 2
        det = OnnxDetector(unchecked, model)
        got, ref = det.task_outputs(batch), torch_task_outputs(model, batch)
        err = max_relative_error([getattr(o, f) for o in got for f in TASK_FIELDS],
                                 [getattr(o, f) for o in ref for f in TASK_FIELDS])
        a, b = det.model.head.predict(got)[0], model.head.predict(ref)[0]
        same = same_detections(a, b)["same_detections"]  # matched per label: equal scores may leave NMS in any order
        check = (f"frame {batch.frame_ids[0]}: max relative difference onnxruntime vs torch {err:.2e} (tolerance "
                 f"{args.tolerance:.3g}), detections {len(a.scores)} vs {len(b.scores)} "
                 f"({'same' if same else 'DIFFERENT'})")
        if not (err <= args.tolerance and same):
            print(f"lxl-export: error: the exported graph does not match torch, nothing written to {out}: {check}",
                  file=sys.stderr, flush=True)
            return 1
        try:
            _place(unchecked, out)
        except FileExistsError:
            print(f"lxl-export: error: --out: {out} appeared while exporting; nothing overwritten", file=sys.stderr,
                  flush=True)
            return 2
        print(f"lxl-export: wrote {out} ({out.stat().st_size / 1e6:.1f} MB; inputs {', '.join(spec.inputs)}; "
              f"image {spec.image_shape}); {check}", flush=True)
        return 0
    except OSError as e:  # writing the graph or placing it (permissions, a full disk): one line, nothing left
        print(f"lxl-export: error: --out: {out}: could not write ({e.strerror or e})", file=sys.stderr, flush=True)
        return 2
    finally:
        unchecked.unlink(missing_ok=True)


# os.link's errors that mean "this file system has no hard links" (FAT, some network mounts), not "it failed"
_NO_HARD_LINKS = {errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.ENOSYS, errno.EMLINK}


def _place(checked: Path, out: Path) -> None:
    """Give ``checked`` the name ``out``, never over an existing file (FileExistsError if ``out`` exists): a hard link
    where the file system has them, else ``out`` is claimed first (created exclusively, empty) and the checked file
    renamed over the claim, which no other writer can then hold."""
    try:
        os.link(checked, out)
        return
    except FileExistsError:
        raise
    except OSError as e:
        if e.errno not in _NO_HARD_LINKS:
            raise
    fd = os.open(out, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)  # FileExistsError if it appeared meanwhile
    os.close(fd)
    try:
        os.replace(checked, out)
    except BaseException:
        out.unlink(missing_ok=True)  # our empty claim, never another writer's file
        raise


if __name__ == "__main__":
    raise SystemExit(main())
