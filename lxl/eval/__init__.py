"""Evaluation: the official View-of-Delft and TJ4DRadSet AP, bit-identical to the official tools.

* :func:`evaluate` / :func:`evaluate_labels`: label folders / in-memory labels -> result dict
  (layout in :mod:`lxl.eval.metric_names`); ``iou="exact"`` adds the AP with an exact rotated IoU beside the
  official numbers (``*_exact`` keys);
* :mod:`lxl.eval.export`: KITTI prediction files from radar-frame boxes, and LXL's prediction filter
  (:func:`filter_valid_predictions` / :func:`valid_box_mask`);
* ``lxl-kitti-eval`` (:mod:`lxl.eval.cli`): the command line; ``python -m lxl.eval.speed``: speed check.

Implementation: :mod:`lxl.eval.iou` (the devkit's float32 rotated IoU, vectorised), :mod:`lxl.eval.core`
(two-pass KITTI matching, thresholds, curves, AP formulas), :mod:`lxl.eval.protocols` (ignore rules).
Importing this package (and running ``lxl-kitti-eval``) needs numpy only: no torch.
"""

from lxl.eval.api import MissingPredictionsWarning, evaluate, evaluate_labels, list_frame_ids
from lxl.eval.export import (
    FramePredictions,
    export_predictions,
    filter_valid_predictions,
    frame_filename,
    prediction_lines,
    predictions_to_labels,
    valid_box_mask,
    write_predictions,
)
from lxl.eval.metric_names import flatten

__all__ = [
    "FramePredictions",
    "MissingPredictionsWarning",
    "evaluate",
    "evaluate_labels",
    "export_predictions",
    "filter_valid_predictions",
    "flatten",
    "frame_filename",
    "list_frame_ids",
    "prediction_lines",
    "predictions_to_labels",
    "valid_box_mask",
    "write_predictions",
]
