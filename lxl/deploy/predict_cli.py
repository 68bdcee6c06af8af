"""``lxl-predict``: run a trained detector on every frame of a folder and write KITTI prediction files.

    lxl-predict checkpoint=outputs/<run>/checkpoints/best.pt input=/data/recording output=preds/recording
    lxl-predict checkpoint=lxl.onnx input=/data/view_of_delft_PUBLIC output=preds/val split=val vis=true

``checkpoint`` is an ``lxl-train`` checkpoint (``.pt``, torch) or an ``lxl-export`` file (``.onnx``, onnxruntime);
``input`` a folder in the layout of the dataset the checkpoint was trained on (VoD or TJ4DRadSet; labels optional);
``split`` an ``ImageSets`` split to restrict to (default: every radar frame of the folder); ``max_frames`` the first N
of them only; ``dataset_root`` where an old checkpoint's training data now lives (to recompute its feature
statistics). ``output`` (default: ``lxl_predict_<input folder name>[_<split>]`` in the current folder) is made by
the command; running again into it resumes (frames already written are skipped); a folder the command did not make
is refused. Frames that cannot be read or run are named, skipped and listed at the end (exit status 1 then;
0 when every frame was written). The end prints the frames per second (reading, model, writing).
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from lxl.errors import ConfigError, DataFormatError

KEYS = {"checkpoint": None, "input": None, "output": None, "split": None, "vis": "false", "vis_score": "0.3",
        "device": "cpu", "threads": None, "progress": "true", "dataset_root": None,
        "max_frames": None}
USAGE = ("usage: lxl-predict checkpoint=FILE(.pt|.onnx|.json) input=DIR [output=DIR] [split=NAME] [vis=true] "
         "[vis_score=0.3] [device=cpu] [threads=N] [progress=true] [max_frames=N] [dataset_root=DIR]")


def _bool(key: str, v: str) -> bool:
    if v.lower() in ("1", "true", "yes", "on"):
        return True
    if v.lower() in ("0", "false", "no", "off"):
        return False
    raise ConfigError(key, "true or false", v)


def parse(argv: list[str]) -> dict:
    """``key=value`` arguments (Hydra's command-line style) over :data:`KEYS`' defaults."""
    args = dict(KEYS)
    for a in argv:
        key, eq, value = a.partition("=")
        if not eq or key not in KEYS:
            raise ConfigError("argument", f"key=value with a key of {', '.join(KEYS)}", a)
        args[key] = value
    for key in ("checkpoint", "input"):
        if not args[key]:
            raise ConfigError(key, f"{key}=... ({USAGE})", "nothing")
    if not args["output"]:  # default: a new folder in the current one, named after the input (and the split)
        name = Path(args["input"]).expanduser().resolve().name or "input"
        split = re.sub(r"[^\w.-]", "_", args["split"]) if args["split"] else ""  # one folder, whatever the split
        args["output"] = str(Path.cwd() / f"lxl_predict_{name}{'_' + split if split else ''}")
    args["vis"], args["progress"] = _bool("vis", args["vis"]), _bool("progress", args["progress"])
    for key, kind in (("vis_score", float), ("threads", int), ("max_frames", int)):
        if args[key] is not None:
            try:
                args[key] = kind(args[key])
            except ValueError:
                raise ConfigError(key, f"a {kind.__name__}", args[key]) from None
    return args


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__.strip() + "\n\n" + USAGE)
        return 0
    try:
        args = parse(argv)
        from lxl.deploy.load import load_deployed
        from lxl.deploy.predict import predict_folder

        dep = load_deployed(args["checkpoint"], device=args["device"], threads=args["threads"],
                            dataset_root=args["dataset_root"])
        summary = predict_folder(dep, args["input"], args["output"], split=args["split"], vis=args["vis"],
                                 vis_score=args["vis_score"], progress=args["progress"], device=args["device"],
                                 max_frames=args["max_frames"])
    except (ConfigError, DataFormatError) as e:
        print(f"lxl-predict: error: {e}", file=sys.stderr, flush=True)
        return 2
    import torch

    print(f"lxl-predict: {len(summary.predicted)} frames predicted in {summary.seconds:.1f} s "
          f"({summary.frames_per_second:.2f} frames/s, {dep.backend}, {args['device']}, "
          f"{torch.get_num_threads()} threads), {len(summary.skipped)} already written, {len(summary.bad)} bad; "
          f"files in {args['output']}", flush=True)
    if summary.bad:
        print(f"lxl-predict: {len(summary.bad)} bad frames (skipped):", file=sys.stderr)
        for fid, why in summary.bad.items():
            print(f"  {fid}: {why}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
