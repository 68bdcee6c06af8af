"""``lxl-kitti-eval``: the official VoD / TJ4DRadSet AP of a folder of KITTI prediction files.

    lxl-kitti-eval --gt DIR --pred DIR --protocol vod|tj4d [--recall-points 11|40|tj4d] [--out FILE.json]
                   [--strict] [--split FILE] [--distance-bins [EDGES]] [--tags DIR [--tag-key KEY]]
                   [--classes Car,Pedestrian] [--with-2d] [--legacy-vod-tudelft-103] [--iou official|exact]
                   [--quiet]

Prints a table (saying which AP formula it used) and, with ``--out``, writes the result as JSON (atomically).
The evaluated frames are the prediction files, as in the official tool; ground-truth frames without one are
reported on stderr (``--strict``: an error). ``--split FILE`` names the frames to evaluate: only their
prediction files are evaluated, and those of its frames without one are reported. ``--iou exact`` adds the AP with the
exact float64 rotated IoU beside the official numbers (``*_exact`` keys and columns). Bad input exits with
status 2 and one line naming the file (and line) and what was expected.

This command imports numpy only (no torch): it starts in a fraction of a second.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from lxl.errors import DataFormatError
from lxl.eval import metric_names as mn
from lxl.eval.api import evaluate
from lxl.eval.formatting import format_table, write_json_atomic
from lxl.eval.protocols import DEFAULT_DISTANCE_EDGES, PROTOCOLS

PROG = "lxl-kitti-eval"


def _edges(text: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.replace(" ", "").split(",") if v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated metres (e.g. 0,25,50,70), got {text!r}") from None
    if len(vals) < 2:
        raise argparse.ArgumentTypeError(f"expected at least two bin edges, got {text!r}")
    return vals


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0].split(": ", 1)[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gt", required=True, type=Path, help="ground-truth label folder (<id>.txt)")
    ap.add_argument("--pred", required=True, type=Path, help="prediction folder, one <id>.txt per frame")
    ap.add_argument("--protocol", choices=sorted(PROTOCOLS), default="vod", help="default vod")
    ap.add_argument("--recall-points", choices=list(mn.AP_FORMULAS), default=None,
                    help="AP formula: 11 (R11), 40 (R40) or tj4d (sum of 41 samples / 40); default: the "
                         "protocol's official one (vod 11, tj4d tj4d)")
    ap.add_argument("--out", type=Path, default=None, help="write the result as JSON here")
    ap.add_argument("--strict", action="store_true",
                    help="ground-truth frames without a prediction file are an error, not a warning")
    ap.add_argument("--split", type=Path, default=None,
                    help="split file (ImageSets/val.txt, one id a line): evaluate only these frames (other "
                         "prediction files are left out); each should have a prediction file. Default: every "
                         "prediction file is evaluated, and every file in --gt should have one")
    ap.add_argument("--distance-bins", nargs="?", const=",".join(f"{v:g}" for v in DEFAULT_DISTANCE_EDGES),
                    default=None, type=str, metavar="EDGES",
                    help="add one region per distance bin (lo, hi] of the camera-frame location's norm; "
                         "EDGES defaults to 0,25,50,70")
    ap.add_argument("--tags", type=Path, default=None, help="folder of per-frame <id>.json tag files")
    ap.add_argument("--tag-key", default=None, help="tag to break down by (e.g. lighting); default every key")
    ap.add_argument("--classes", default=None, help="comma-separated subset of the protocol's classes")
    ap.add_argument("--with-2d", action="store_true", help="also the 2-D image-box AP and AOS")
    ap.add_argument("--legacy-vod-tudelft-103", action="store_true",
                    help="reproduce the vod-tudelft 1.0.3 wheel (+0.01 on detections inside the IoU)")
    ap.add_argument("--iou", choices=list(mn.IOU_MODES), default=mn.IOU_OFFICIAL,
                    help="official (default): the devkit's float32 rotated IoU; exact: also the 3-D / BEV AP with "
                         "the exact float64 rotated IoU, beside the official numbers (*_exact keys)")
    ap.add_argument("--quiet", action="store_true", help="no table")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.tag_key is not None and args.tags is None:
        ap.error("--tag-key needs --tags")
    try:
        bins = _edges(args.distance_bins) if args.distance_bins is not None else None
    except argparse.ArgumentTypeError as e:
        ap.error(f"--distance-bins: {e}")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = evaluate(
                args.gt, args.pred, protocol=args.protocol, recall_points=args.recall_points,
                distance_bins=bins, tags=args.tags, tag_key=args.tag_key, strict=args.strict,
                legacy_vod_tudelft_103=args.legacy_vod_tudelft_103,
                classes=args.classes.split(",") if args.classes else None, frames=args.split,
                with_2d=args.with_2d, iou=args.iou,
            )
        for w in caught:
            print(f"{PROG}: WARNING: {w.message}", file=sys.stderr)
        if not args.quiet:
            print(format_table(result))
        if args.out is not None:
            path = write_json_atomic(args.out, result)
            if not args.quiet:
                print(f"\nwrote {path}")
    except (DataFormatError, ValueError, OSError) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
