"""What the report's bootstrap reads of a run: its KITTI prediction files (``<run_dir>/predictions/``, written by
the trainer's final evaluation after LXL's valid-box filter, so exactly the labels that were evaluated), the
ground truth and the ``sequence`` tags of the frames it was evaluated on (the dataset, split and root of the run's
params), and the check that these files give the AP the run logged.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from lxl.data.kitti import KittiLabels, parse_label_file
from lxl.errors import DataFormatError
from lxl.eval.bootstrap import MatchTables, match_tables
from lxl.report.runs import ReportError, display_path
from lxl.report.stats import SEQUENCE_TAG, full_set_ap, isclose_ap, split_metric
from lxl.report.tables import RunRecord


@dataclass(frozen=True)
class Evidence:
    """The per-frame matching of every run (``(row, seed)`` -> tables) and the frames' ground truth and tags."""

    tables: dict[tuple[str, int], MatchTables]
    gt: dict[str, KittiLabels]
    sequences: dict[str, str]
    frames: int


class Unavailable(Exception):
    """The runs' predictions or ground truth cannot be read (the report says why and has no differences)."""


def _name(r: RunRecord) -> str:
    return f"run {r.run_id[:8]} ({r.row} seed {r.seed})"


def _short(e: DataFormatError) -> str:
    """The error's message with its file named as a report may name it (no machine path: the text goes into the
    report)."""
    return str(e).replace(e.path, display_path(e.path)) if e.path else str(e)


def _ground_truth(params: dict, dataset_root: Path | None):
    from lxl.data.readers import open_dataset, read_tags

    kind = params.get("dataset.kind", "vod")
    split = params.get("dataset.val_split", "val")
    root = dataset_root or (Path(params["dataset.root"]) if params.get("dataset.root") not in (None, "None") else None)
    if root is None:
        raise Unavailable("the runs' params have no dataset.root (pass --dataset-root)")
    if not root.is_dir():
        raise Unavailable(f"dataset.root `{display_path(root)}`: no such folder (pass --dataset-root)")
    try:
        reader = open_dataset(root, kind, split, images=False)
        ids = list(reader.frame_ids)
        gt = {f: parse_label_file(reader.label_path(f)) for f in ids}
        tags = {f: read_tags(reader.tags_path(f)) for f in ids}
    except DataFormatError as e:
        raise Unavailable(f"ground truth: {_short(e)}") from None
    except ValueError as e:
        raise Unavailable(f"ground truth: {e}") from None
    return kind, ids, gt, {f: t[SEQUENCE_TAG] for f, t in tags.items() if SEQUENCE_TAG in t}


def load_evidence(records: Sequence[RunRecord], metrics: Sequence[str], dataset_root: Path | None = None,
                  recall_points: str | None = None) -> Evidence:
    """Read every run's prediction files and the ground truth; precompute the matching of each run.

    Raises:
        Unavailable: a run without a ``run_dir`` tag or prediction files, or ground truth that cannot be read.
        ReportError: the prediction files do not give the AP the run logged (one line naming the run).
    """
    if not records:
        raise Unavailable("no runs")
    no_dir = [_name(r) for r in records if not r.tags.get("run_dir") or
              not (Path(r.tags["run_dir"]) / "predictions").is_dir()]
    if no_dir:
        raise Unavailable(f"{len(no_dir)} of {len(records)} runs have no predictions/ folder in their run_dir "
                          f"({', '.join(no_dir[:3])}{', ...' if len(no_dir) > 3 else ''})")
    kind, ids, gt, sequences = _ground_truth(records[0].params, dataset_root)
    regions = list(dict.fromkeys(split_metric(m)[0] for m in metrics))
    box = list(dict.fromkeys(split_metric(m)[1] for m in metrics))
    tables: dict[tuple[str, int], MatchTables] = {}
    for r in records:
        pred_dir = Path(r.tags["run_dir"]) / "predictions"
        try:
            pred = {f: parse_label_file(pred_dir / f"{f}.txt", require_score=True) for f in ids}
        except DataFormatError as e:
            raise Unavailable(f"{_name(r)}: {_short(e)}") from None
        t = match_tables(gt, pred, kind, regions=regions, metrics=box, recall_points=recall_points)
        full = full_set_ap(t)
        for m in metrics:
            region, _, key = m.partition("/")
            logged = r.metrics.get(m)
            if logged is not None and not isclose_ap(full[region][key], logged):
                raise ReportError(f"{_name(r)}: {pred_dir} gives {m} = {full[region][key]!r} but the run logged "
                                  f"{logged!r} (prediction files changed since the run, or another dataset.root?)")
        tables[(r.row, r.seed)] = t
    return Evidence(tables, gt, sequences, len(ids))
