"""Builders of small hand-made label sets for the rule tests (exposed as the ``lab`` fixture)."""

from __future__ import annotations

import types
import warnings

import numpy as np
import pytest

from lxl.data.kitti import KittiLabels
from lxl.eval import evaluate_labels

TALL = (100.0, 100.0, 200.0, 200.0)  # an image box 100 px high


def obj(name="Car", x=0.0, z=10.0, y=1.5, hwl=(1.5, 1.8, 4.0), ry=0.0, bbox=TALL, score=None, occluded=0,
        alpha=0.0) -> dict:
    """One object; the default box is axis-aligned (ry = 0) so that a copy of it matches exactly."""
    return dict(name=name, loc=(x, y, z), hwl=hwl, ry=ry, bbox=bbox, score=score, occluded=occluded, alpha=alpha)


def labels(objs: list[dict], scored: bool) -> KittiLabels:
    """``KittiLabels`` of the objects; ``scored`` gives the score column (predictions)."""
    if not objs:
        return KittiLabels.empty(with_score=scored)
    k = len(objs)
    return KittiLabels(
        names=tuple(o["name"] for o in objs),
        truncated=np.zeros(k),
        occluded=np.asarray([o["occluded"] for o in objs], np.int64),
        alpha=np.asarray([o["alpha"] for o in objs], float),
        bbox=np.asarray([o["bbox"] for o in objs], float).reshape(k, 4),
        dims_hwl=np.asarray([o["hwl"] for o in objs], float).reshape(k, 3),
        location=np.asarray([o["loc"] for o in objs], float).reshape(k, 3),
        rotation_y=np.asarray([o["ry"] for o in objs], float),
        score=np.asarray([o["score"] for o in objs], float) if scored else None,
        lines=np.arange(1, k + 1),
    )


def det(o: dict, score: float, **changes) -> dict:
    """A detection copying ground truth ``o`` (with ``changes``) at ``score``."""
    d = dict(o, score=score)
    if "x" in changes or "z" in changes or "y" in changes:
        x, y, z = d["loc"]
        d["loc"] = (changes.pop("x", x), changes.pop("y", y), changes.pop("z", z))
    d.update(changes)
    return d


def sets(pattern, n: int):
    """``pattern(i) -> (gt objects, detections)`` for ``n`` frames -> ``(gt, pred)`` label dicts."""
    gt, pred = {}, {}
    for i in range(n):
        g, d = pattern(i)
        gt[f"{i:05d}"] = labels(g, scored=False)
        pred[f"{i:05d}"] = labels(d, scored=True)
    return gt, pred


def run(pattern, n: int = 41, **kw):
    """Evaluate ``n`` frames of ``pattern``; returns ``(result, curves)``."""
    gt, pred = sets(pattern, n)
    curves: dict = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = evaluate_labels(gt, pred, curves=curves, **kw)
    return res, curves


@pytest.fixture
def lab():
    return types.SimpleNamespace(obj=obj, labels=labels, det=det, sets=sets, run=run, TALL=TALL)
