"""The statistics of ``lxl-report`` (the method is described in docs/statistics.md).

* :func:`t_interval`: a cell of a table, the mean over seeds and the half-width of its 95 % Student-t interval
  (``scipy.stats``), none for a single seed;
* :func:`bootstrap_table`: paired differences between rows (row - reference, the same seeds), each with a 95 %
  percentile interval from a cluster bootstrap of the validation frames (``scipy.stats.bootstrap``; whole
  sequences are resampled when the frames have a ``sequence`` tag, else frames) and the share of resamples in
  which the row is better. Every resample's AP is the official evaluator's exactly (:mod:`lxl.eval.bootstrap`).
"""

from __future__ import annotations

import math
import statistics
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import stats as st

from lxl.data.kitti import KittiLabels
from lxl.eval import metric_names as mn
from lxl.eval.bootstrap import MatchTables, match_tables

CONFIDENCE = 0.95
SEQUENCE_TAG = "sequence"  # the per-frame tag naming a frame's sequence (the bootstrap's cluster)
METHOD = ("paired cluster bootstrap, percentile interval (scipy.stats.bootstrap, method='percentile'): each resample "
          "draws clusters with replacement; the same resample for both rows and every seed of a pair")


@dataclass(frozen=True)
class Interval:
    """A cell: mean over seeds, half-width of the 95 % t-interval (None for one value), number of values."""

    mean: float | None
    half_width: float | None
    n: int

    def fmt(self) -> str:
        if self.mean is None:
            return "—"
        return f"{self.mean:.2f} ± {self.half_width:.2f}" if self.half_width is not None else f"{self.mean:.2f}"

    def as_dict(self) -> dict:
        return {"mean": self.mean, "ci95": self.half_width, "n": self.n}


def t_interval(values: Sequence[float], confidence: float = CONFIDENCE) -> Interval:
    """Mean and the half-width ``t_{(1+c)/2, n-1} * s / sqrt(n)`` of the t-interval (``s`` the sample sd)."""
    vals = [float(v) for v in values if v == v]
    n = len(vals)
    if not n:
        return Interval(None, None, 0)
    mean = statistics.fmean(vals)
    if n == 1:
        return Interval(mean, None, 1)
    sem = float(st.sem(vals))
    half = 0.0 if sem == 0 else float(st.t.ppf((1 + confidence) / 2, n - 1) * sem)
    return Interval(mean, half, n)


@dataclass(frozen=True)
class Difference:
    """row - reference for one metric: the mean over the seeds both have, its interval and P(row better)."""

    row: str
    reference: str
    metric: str  # "<region>/<key>", e.g. "entire_area/mAP_3d"
    delta: float
    ci95: tuple[float, float]
    p_improvement: float
    seeds: tuple[int, ...]

    @property
    def excludes_zero(self) -> bool:
        return self.ci95[0] > 0 or self.ci95[1] < 0

    def as_dict(self) -> dict:
        return {"row": self.row, "reference": self.reference, "metric": self.metric, "delta": self.delta,
                "ci95": list(self.ci95), "p_improvement": self.p_improvement, "seeds": list(self.seeds),
                "ci_excludes_zero": self.excludes_zero}


@dataclass(frozen=True)
class BootstrapResult:
    differences: list[Difference]
    unit: str  # "sequence" or "frame"
    clusters: int
    frames: int
    resamples: int
    seed: int
    seconds: float
    matching_seconds: float
    resampling_seconds: float
    method: str = METHOD
    notes: list[str] = field(default_factory=list)
    distribution: np.ndarray | None = None  # (differences, resamples): each difference's bootstrap values

    def as_dict(self) -> dict:
        return {"method": self.method, "unit": self.unit, "clusters": self.clusters, "frames": self.frames,
                "resamples": self.resamples, "seed": self.seed, "seconds": self.seconds,
                "matching_seconds": self.matching_seconds, "resampling_seconds": self.resampling_seconds,
                "confidence": CONFIDENCE,
                "notes": list(self.notes)}


def split_metric(metric: str) -> tuple[str, str]:
    """``"entire_area/mAP_3d"`` -> ``("entire_area", "3d")``: the region and the box metric of a key."""
    region, _, key = metric.partition("/")
    exact = key.endswith(mn.EXACT_SUFFIX)
    stem = key[: -len(mn.EXACT_SUFFIX)] if exact else key
    if not region or "_" not in stem:
        raise ValueError(f"metric {metric!r}: expected <region>/<key>, e.g. entire_area/mAP_3d")
    return region, stem.rsplit("_", 1)[1] + (mn.EXACT_SUFFIX if exact else "")


def cluster_names(frame_ids: Sequence[str], sequences: Mapping[str, str] | None) -> tuple[list[str], str, str | None]:
    """Each frame's cluster, the unit and why the unit is not the sequence: the frame's sequence when every frame
    has one and there are at least two, else the frame itself."""
    if not sequences or not any(f in sequences for f in frame_ids):
        return list(frame_ids), "frame", "the frames have no `sequence` tag: frames resampled"
    if not all(f in sequences for f in frame_ids):
        n = sum(f not in sequences for f in frame_ids)
        return list(frame_ids), "frame", f"{n} of {len(frame_ids)} frames have no `sequence` tag: frames resampled"
    names = [str(sequences[f]) for f in frame_ids]
    if len(set(names)) < 2:
        return list(frame_ids), "frame", ("the frames are all of one sequence: frames resampled (frames of one "
                                          "sequence are correlated, so the interval is too narrow)")
    return names, "sequence", None


def _counts(idx: np.ndarray, n_units: int) -> np.ndarray:
    """(B, U) multiplicities from (B, U) resampled unit indices."""
    idx = np.asarray(idx, np.int64).reshape(-1, n_units)
    offset = (np.arange(len(idx), dtype=np.int64) * n_units)[:, None]
    return np.bincount((idx + offset).ravel(), minlength=len(idx) * n_units).reshape(len(idx), n_units)


def bootstrap_table(
    gt: Mapping[str, KittiLabels],
    runs: Mapping[tuple[str, int], Mapping[str, KittiLabels]],
    pairs: Sequence[tuple[str, str]],
    metrics: Sequence[str | tuple[str, str]],
    protocol: str,
    sequences: Mapping[str, str] | None = None,
    resamples: int = 1000,
    seed: int = 0,
    recall_points: str | int | None = None,
    tables: Mapping[tuple[str, int], MatchTables] | None = None,
) -> BootstrapResult:
    """Paired bootstrap of ``row - reference`` for every pair and metric.

    Args:
        gt: the ground truth of the evaluated frames (every run is evaluated on the same frames).
        runs: ``(row, seed)`` -> predictions ``{frame id: KittiLabels}`` (the run's KITTI prediction files);
            runs given in ``tables`` need no entry.
        pairs: ``(row, reference)`` pairs.
        metrics: ``"<region>/<key>"`` or ``(region, key)``, e.g. ``"entire_area/mAP_3d"``.
        protocol: ``vod`` / ``tj4d``.
        sequences: frame id -> sequence name (the clusters); None or incomplete: frames are resampled.
        resamples, seed: the number of bootstrap resamples and the seed of their generator.
        tables: precomputed :func:`lxl.eval.bootstrap.match_tables` of runs (the others are computed here).

    Returns:
        A :class:`BootstrapResult`; ``delta`` is the mean over the seeds both rows have of the official AP
        difference on the evaluated frames, the interval the percentiles of the same mean over resamples.
    """
    t0 = time.perf_counter()
    keys = [m if isinstance(m, str) else f"{m[0]}/{m[1]}" for m in metrics]
    parsed = [split_metric(k) for k in keys]
    regions = list(dict.fromkeys(r for r, _ in parsed))
    box = list(dict.fromkeys(b for _, b in parsed))
    notes: list[str] = []
    plan = []  # (pair, seeds)
    have = set(runs) | set(tables or {})
    for row, ref in pairs:
        seeds = sorted({s for r, s in have if r == row} & {s for r, s in have if r == ref})
        if not seeds:
            notes.append(f"{row} vs {ref}: no seed has a run of both; no difference")
            continue
        plan.append(((row, ref), tuple(seeds)))
    needed = sorted({(r, s) for (row, ref), seeds in plan for r in (row, ref) for s in seeds})
    mt: dict[tuple[str, int], MatchTables] = dict(tables or {})
    for k in needed:
        if k not in mt:
            mt[k] = match_tables(gt, runs[k], protocol, regions=regions, metrics=box, recall_points=recall_points)
    frame_ids = mt[needed[0]].frame_ids if needed else tuple(sorted(gt))
    for k in needed:
        if mt[k].frame_ids != frame_ids:
            raise ValueError(f"run {k[0]} seed {k[1]}: evaluated on other frames than run {needed[0][0]} seed "
                             f"{needed[0][1]} ({len(mt[k].frame_ids)} vs {len(frame_ids)} frames)")
    groups, unit, why = cluster_names(list(frame_ids), sequences)
    if why:
        notes.append(why)
    grouped = {k: mt[k].grouped(groups) if unit == "sequence" else mt[k] for k in needed}
    n_units = len(dict.fromkeys(groups))
    if plan and n_units < 2:
        raise ValueError(f"{n_units} evaluated frame: nothing to resample")
    t1 = time.perf_counter()

    def statistic(idx, axis=-1):
        counts = _counts(idx, n_units)
        ap = {k: grouped[k].ap(counts) for k in needed}
        out = []
        for (row, ref), seeds in plan:
            for region, key in ((k.partition("/")[0], k.partition("/")[2]) for k in keys):
                d = [ap[(row, s)][region][key] - ap[(ref, s)][region][key] for s in seeds]
                out.append(np.mean(np.stack(d), axis=0))
        return np.stack(out) if out else np.zeros((0, len(counts)))

    differences: list[Difference] = []
    dist = None
    if plan:
        point = statistic(np.arange(n_units)[None, :])[:, 0]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a degenerate distribution (identical rows) is a valid answer here
            res = st.bootstrap((np.arange(n_units),), statistic, n_resamples=resamples, vectorized=True,
                               method="percentile", confidence_level=CONFIDENCE, rng=np.random.default_rng(seed),
                               axis=-1)
        dist = np.atleast_2d(res.bootstrap_distribution)
        low, high = np.atleast_1d(res.confidence_interval.low), np.atleast_1d(res.confidence_interval.high)
        i = 0
        for (row, ref), seeds in plan:
            for key in keys:
                differences.append(Difference(row, ref, key, float(point[i]), (float(low[i]), float(high[i])),
                                              float(np.mean(dist[i] > 0)), seeds))
                i += 1
    t2 = time.perf_counter()
    return BootstrapResult(differences, unit, n_units, len(frame_ids), resamples, seed, t2 - t0, t1 - t0, t2 - t1,
                           notes=notes, distribution=dist)


def full_set_ap(tables: MatchTables) -> dict[str, dict[str, float]]:
    """The official result of the evaluated set itself (every unit once), as floats."""
    res = tables.ap(np.ones((1, tables.n_units), np.int64))
    return {r: {k: float(v[0]) for k, v in vals.items()} for r, vals in res.items()}


def isclose_ap(a: float, b: float) -> bool:
    """Whether two APs (percent) are the same number (the logged one went through MLflow / JSON)."""
    return math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-9) or (a != a and b != b)
