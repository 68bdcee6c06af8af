"""The official AP of any multiset of frames, exactly, from matching results precomputed once per frame.

A bootstrap resample of the validation frames is a multiset (a frame drawn k times counts k times). Its official
AP is what :func:`lxl.eval.evaluate_labels` returns on the resampled frames, each copy of a frame given a new id.
Re-running the evaluator per resample costs a second or more; here the work that does not depend on the
resample is done once (:func:`match_tables`) and the AP of thousands of resamples takes a few matrix operations
(:meth:`MatchTables.ap`), with results equal to the evaluator's bit for bit (tests/eval/test_bootstrap.py).

Why it is exact. The devkit's two passes (:mod:`lxl.eval.core`) are per frame; only the score thresholds and the
recall denominator are global:

* **pass 1** (TP scores) does not depend on any threshold: each frame's TP scores and valid ground-truth count
  are computed once. A resample's TP scores are the multiset union (k copies of a frame's scores), its
  ``num_valid`` the weighted sum; :func:`lxl.eval.core.get_thresholds` then picks at most 41 positions of the
  descending scores, and those positions depend on (``num_valid``, number of TP scores) only. They are computed
  for all resamples at once (:func:`threshold_positions`): for a given count of thresholds already taken the
  devkit's skip test is monotone in the score index, so each next position is ``max(previous + 1, first index
  passing the test)``, the latter a table over ``num_valid`` built with the devkit's own float operations.
* **pass 2** (tp / fp at a threshold t) is per frame and depends on t only through the frame's detections
  scoring ``>= t``: it changes only at the frame's own scores. It is run once per frame at every distinct score
  of the detections that can be matched at all (those overlapping a relevant ground truth above the class's
  IoU threshold), as the devkit runs it (same candidate order, largest overlap first on ties, the first ignored
  detection as fallback, assignments carried from one ground truth to the next). fp = valid detections scoring
  ``>= t`` less the valid ones assigned. The frame's (tp, fp) is kept as increments at its scores; summed over a
  resample's frames (weighted by multiplicity) at each threshold they give the evaluator's integer counts.
* precision ``tp / (tp + fp)``, the suffix maximum and the AP sums are done in the devkit's float order (the
  sums sample by sample, the class mean class by class), so the floats are identical too.

Only thresholds that are TP scores of the whole set can occur in a resample, so detections scoring below the
lowest TP score never count and are dropped. Box metrics only (``3d``, ``bev`` and the ``*_exact`` ones): the
2-D metric's AOS sums floats in frame order, which a multiset does not fix.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from lxl.data.kitti import KittiLabels
from lxl.errors import DataFormatError
from lxl.eval import metric_names as mn
from lxl.eval.core import N_SAMPLE_PTS, NO_DETECTION, ObjectSet, SparseOverlaps, compute_overlaps, frame_tables
from lxl.eval.protocols import Region, distance_regions, flags, get_protocol, official_regions

SUPPORTED_METRICS = mn.BOX_METRICS + mn.EXACT_BOX_METRICS
# The AP formulas of lxl.eval.core as (precision samples summed in order, divisor): ap = sum / divisor * 100.
AP_SAMPLES = {mn.R11: (tuple(range(0, N_SAMPLE_PTS, 4)), 11), mn.R40: (tuple(range(1, N_SAMPLE_PTS)), 40),
              mn.TJ4D_AP: (tuple(range(N_SAMPLE_PTS)), 40)}


@dataclass(frozen=True)
class ClassMatches:
    """Matching results of one (region, class, metric), per unit (a frame, or a cluster of frames).

    Attributes:
        num_valid: (U,) int64 valid ground-truth objects per unit.
        tp_unit: (S,) int64 unit of each pass-1 TP score, the scores sorted descending.
        tp_level: (S,) int64 index of each (sorted) TP score among the distinct TP scores (descending).
        n_levels: the number of distinct TP scores (the only possible thresholds).
        ev_unit, ev_level: (E,) int64 unit and threshold level of each increment: it counts at every
            threshold of level >= ``ev_level``.
        ev_tp, ev_fp: (E,) int64 the increments of tp and fp.
    """

    num_valid: np.ndarray
    tp_unit: np.ndarray
    tp_level: np.ndarray
    n_levels: int
    ev_unit: np.ndarray
    ev_level: np.ndarray
    ev_tp: np.ndarray
    ev_fp: np.ndarray

    @property
    def n_units(self) -> int:
        return len(self.num_valid)

    def grouped(self, unit_of: np.ndarray, n_groups: int) -> ClassMatches:
        """The same results with units merged: ``unit_of[u]`` is the group of unit ``u``."""
        unit_of = np.asarray(unit_of, np.int64)
        return ClassMatches(np.bincount(unit_of, weights=self.num_valid, minlength=n_groups).astype(np.int64),
                            unit_of[self.tp_unit], self.tp_level, self.n_levels, unit_of[self.ev_unit],
                            self.ev_level, self.ev_tp, self.ev_fp)

    def counts_table(self) -> tuple[np.ndarray, np.ndarray]:
        """``(tp, fp)``, each (U, n_levels) float64: a unit's counts at each threshold level."""
        u, n = self.n_units, self.n_levels
        flat = self.ev_unit * n + self.ev_level
        tp = np.bincount(flat, weights=self.ev_tp, minlength=u * n).reshape(u, n)
        fp = np.bincount(flat, weights=self.ev_fp, minlength=u * n).reshape(u, n)
        return np.cumsum(tp, axis=1), np.cumsum(fp, axis=1)  # small integers: exact in float64

    def precision(self, counts: np.ndarray) -> np.ndarray:
        """(B, 41) the devkit's (suffix-maximum) precision curve of each resample.

        Args:
            counts: (B, U) non-negative integer multiplicity of each unit in each resample.
        """
        counts = np.asarray(counts, np.int64)
        b = len(counts)
        prec = np.zeros((b, N_SAMPLE_PTS))
        if not len(self.tp_unit):
            return prec  # no TP score: no threshold, precision 0 everywhere (as the devkit)
        num_valid = counts @ self.num_valid  # (B,)
        cw = np.cumsum(counts[:, self.tp_unit], axis=1)  # (B, S) copies of the descending TP scores so far
        n_tp = cw[:, -1]
        pos = threshold_positions(num_valid, n_tp)  # (B, 41) positions in the resample's sorted scores, -1 none
        rows, cols = np.nonzero(pos >= 0)
        # the score at position p of row b: the first sorted TP score whose running count exceeds p
        stride = int(n_tp.max()) + 1
        flat = (cw + (np.arange(b, dtype=np.int64) * stride)[:, None]).ravel()
        idx = np.searchsorted(flat, pos[rows, cols] + rows * stride, side="right") - rows * len(self.tp_unit)
        used, col = np.unique(self.tp_level[idx], return_inverse=True)  # the threshold levels that occur
        tp_tab, fp_tab = self.counts_table()
        w = counts.astype(np.float64)
        # (B, U) @ (U, levels): sums of products of small integers, exact in float64 whatever the order
        tp = (w @ tp_tab[:, used])[rows, col]
        fp = (w @ fp_tab[:, used])[rows, col]
        with np.errstate(divide="ignore", invalid="ignore"):
            prec[rows, cols] = tp / (tp + fp)
        return np.maximum.accumulate(prec[:, ::-1], axis=1)[:, ::-1]  # entries past the thresholds stay 0


def ap_from_precision(prec: np.ndarray, ap_formula: str) -> np.ndarray:
    """(B,) the AP formula of each row of a (B, 41) precision array, summed in the devkit's order."""
    samples, divisor = AP_SAMPLES[ap_formula]
    s = np.zeros(len(prec))
    for i in samples:
        s = s + prec[:, i]
    return s / divisor * 100


@functools.lru_cache(maxsize=8192)
def _first_kept(num_gt: int) -> np.ndarray:
    """(42,) for k thresholds already taken, the first score index that :func:`lxl.eval.core.get_thresholds`
    keeps (``num_gt`` if none): the skip test ``(r - current) < (current - l)`` is false from there on."""
    step = 1 / (N_SAMPLE_PTS - 1.0)
    current, cur = 0.0, []
    for _ in range(N_SAMPLE_PTS + 1):  # the devkit's running sum, not k * step
        cur.append(current)
        current += step
    i = np.arange(num_gt, dtype=np.int64)
    l_recall = (i + 1) / num_gt
    r_recall = (i + 2) / num_gt
    c = np.asarray(cur)[:, None]
    keep = ~((r_recall[None, :] - c) < (c - l_recall[None, :]))  # (42, num_gt)
    first = np.where(keep.any(axis=1), keep.argmax(axis=1), num_gt)
    first.flags.writeable = False
    return first


def threshold_positions(num_gt: np.ndarray, n_scores: np.ndarray) -> np.ndarray:
    """The positions :func:`lxl.eval.core.get_thresholds` takes in the descending TP scores, for many sets at once.

    Args:
        num_gt: (B,) valid ground-truth count of each set. n_scores: (B,) its number of TP scores (<= num_gt).

    Returns:
        (B, 41) int64 positions (ascending), -1 past the set's last threshold.
    """
    num_gt, n_scores = np.asarray(num_gt, np.int64), np.asarray(n_scores, np.int64)
    b = len(num_gt)
    table = np.zeros((b, N_SAMPLE_PTS + 1), np.int64)
    for g in np.unique(num_gt[n_scores > 0]):
        table[num_gt == g] = _first_kept(int(g))
    pos = np.full((b, N_SAMPLE_PTS + 1), -1, np.int64)
    last = np.full(b, -1, np.int64)
    done = n_scores <= 0
    for k in range(N_SAMPLE_PTS + 1):
        if done.all():
            break
        j = np.maximum(last + 1, table[:, k])
        end = j >= n_scores - 1  # the last score is always taken, and ends the loop
        j = np.where(end, n_scores - 1, j)
        pos[~done, k] = j[~done]
        last = np.where(done, last, j)
        done = done | end
    if not done.all() or (pos[:, N_SAMPLE_PTS] >= 0).any():  # pragma: no cover - impossible (the devkit's bound)
        raise RuntimeError("more than 41 thresholds")
    return pos[:, :N_SAMPLE_PTS]


def frame_matches(objs: ObjectSet, overlaps: SparseOverlaps, ign_gt: np.ndarray, ign_dt: np.ndarray,
                  min_overlap: float) -> ClassMatches:
    """Both passes of :func:`lxl.eval.core.compute_curve`, per frame, for one class, region and metric.

    Args as :func:`lxl.eval.core.compute_curve` (no DontCare / AOS: box metrics only).
    """
    nf = objs.n_frames
    num_valid = np.bincount(objs.gt_frame[ign_gt == 0], minlength=nf).astype(np.int64)
    gflag, dflag, score, ov, *_ = frame_tables(objs, overlaps, ign_gt, ign_dt)  # as compute_curve
    n_g, n_d = gflag.shape[1], dflag.shape[1]
    real_d = dflag != -1
    empty = np.zeros(0, np.int64)

    # --- pass 1 (as compute_curve), keeping the frame of each TP score ---------------------------------------
    avail = real_d & (score > NO_DETECTION)
    tp_s, tp_f = [], []
    for g in range(n_g):
        gcol = gflag[:, g]
        hit = (ov[g] > min_overlap) & avail
        rows = np.flatnonzero((gcol != -1) & hit.any(axis=1))
        if not rows.size:
            continue
        best = np.where(hit[rows], score[rows], -np.inf).argmax(axis=1)
        avail[rows, best] = False
        is_tp = (gcol[rows] == 0) & (dflag[rows, best] == 0)
        tp_s.append(score[rows[is_tp], best[is_tp]])
        tp_f.append(rows[is_tp])
    tp_score = np.concatenate(tp_s) if tp_s else np.zeros(0)
    if not tp_score.size:
        return ClassMatches(num_valid, empty, empty, 0, empty, empty, empty, empty)
    tp_frame = np.concatenate(tp_f)
    order = np.argsort(-tp_score, kind="stable")
    tp_score, tp_frame = tp_score[order], tp_frame[order]
    levels, tp_level = np.unique(-tp_score, return_inverse=True)  # ascending -score = descending score
    levels = -levels
    min_tp = float(levels[-1])

    # --- pass 2 per frame, at each distinct score of its matchable detections -----------------------------
    # matchable: overlapping some relevant ground truth above the IoU threshold and scoring >= the lowest TP
    # score (a lower one is below every possible threshold: never usable, never picked).
    m_mask = (ov > min_overlap).any(axis=0) & real_d & (score >= min_tp) if n_g else np.zeros((nf, n_d), bool)
    m_cnt = m_mask.sum(axis=1)
    mc = int(m_cnt.max()) if nf else 0
    mcols = np.argsort(~m_mask, axis=1, kind="stable")[:, :mc]  # (F, Mc) detection order
    mok = np.arange(mc)[None, :] < m_cnt[:, None]
    fr = np.arange(nf)[:, None]
    mscore = np.where(mok, score[fr, mcols], -np.inf)
    mflag = np.where(mok, dflag[fr, mcols], -1)
    mov = np.where(mok[None], ov[:, fr, mcols], 0.0)  # (Gc, F, Mc)
    srt = -np.sort(-mscore, axis=1)  # descending, -inf padding last
    new = np.isfinite(srt)
    new[:, 1:] &= srt[:, 1:] != srt[:, :-1]
    n_lev = int(new.sum(axis=1).max()) if nf and mc else 0
    lev = np.full((nf, n_lev), np.inf)  # each frame's distinct matchable scores, descending; +inf padding
    lf, lp = np.nonzero(new)
    lev[lf, (np.cumsum(new, axis=1) - 1)[lf, lp]] = srt[lf, lp]
    usable = (mscore[:, :, None] >= lev[:, None, :]) & mok[:, :, None]  # (F, Mc, L)
    tp = np.zeros((nf, n_lev), np.int64)
    assigned_valid = np.zeros((nf, n_lev), np.int64)
    for g in range(n_g):
        gcol = gflag[:, g]
        hitg = (mov[g] > min_overlap) & mok
        rows = np.flatnonzero((gcol != -1) & hitg.any(axis=1))
        if not rows.size or not n_lev:
            continue
        hit_r = hitg[rows]
        n_hit = hit_r.sum(axis=1)
        k = int(n_hit.max())
        cand = np.argsort(~hit_r, axis=1, kind="stable")[:, :k]
        ok = np.arange(k)[None, :] < n_hit[:, None]
        dfl = mflag[rows[:, None], cand]
        u = usable[rows[:, None], cand]  # (R, K, L)
        valid = u & (ok & (dfl == 0))[:, :, None]
        ignored = u & (ok & (dfl == 1))[:, :, None]
        o = np.where(valid, mov[g][rows[:, None], cand][:, :, None], -np.inf)
        has_valid = valid.any(axis=1)
        has_ign = ignored.any(axis=1)
        pick = np.where(has_valid, o.argmax(axis=1), ignored.argmax(axis=1))
        det = np.take_along_axis(cand, pick, axis=1)
        has = has_valid | has_ign
        tp[rows] += has_valid & (gcol[rows] == 0)[:, None]
        assigned_valid[rows] += has_valid
        r_i, t_i = np.nonzero(has)
        usable[rows[r_i], det[r_i, t_i], t_i] = False

    # --- increments: +1 fp per valid detection at its score; the matching's changes at each frame level -----
    vd = real_d & (dflag == 0) & (score >= min_tp)
    vf, vc = np.nonzero(vd)
    d_tp = np.diff(tp, axis=1, prepend=0)
    d_av = np.diff(assigned_valid, axis=1, prepend=0)
    ef, el = np.nonzero(np.isfinite(lev) & ((d_tp != 0) | (d_av != 0)))
    ev_score = np.concatenate([score[vf, vc], lev[ef, el]])
    ev_unit = np.concatenate([vf, ef]).astype(np.int64)
    ev_tp = np.concatenate([np.zeros(len(vf), np.int64), d_tp[ef, el]])
    ev_fp = np.concatenate([np.ones(len(vf), np.int64), -d_av[ef, el]])
    ev_level = np.searchsorted(-levels, -ev_score, side="left")  # first threshold level <= the score
    return ClassMatches(num_valid, tp_frame.astype(np.int64), tp_level.astype(np.int64), len(levels), ev_unit,
                        ev_level.astype(np.int64), ev_tp, ev_fp)


@dataclass(frozen=True)
class MatchTables:
    """Precomputed matching of one prediction set: the AP of any multiset of its frames or clusters.

    Attributes:
        frame_ids: the evaluated frames, in evaluation order (the units are these frames, or clusters of them
            after :meth:`grouped`).
        protocol, ap_formula, classes, regions, metrics: what is evaluated (names as in the evaluator's result).
        tables: ``(region, class, metric)`` -> :class:`ClassMatches`.
        unit_names: the name of each unit (frame ids, or cluster names).
    """

    frame_ids: tuple[str, ...]
    protocol: str
    ap_formula: str
    classes: tuple[str, ...]
    regions: tuple[str, ...]
    metrics: tuple[str, ...]
    tables: dict
    unit_names: tuple[str, ...]

    @property
    def n_units(self) -> int:
        return len(self.unit_names)

    def grouped(self, groups: Sequence[str]) -> MatchTables:
        """Units = clusters: ``groups[i]`` names the cluster of frame ``frame_ids[i]`` (e.g. its sequence);
        clusters are ordered by first appearance."""
        if len(groups) != len(self.frame_ids) or self.n_units != len(self.frame_ids):
            raise ValueError(f"groups: expected one name per frame ({len(self.frame_ids)}), got {len(groups)}")
        names = list(dict.fromkeys(str(g) for g in groups))
        index = {n: i for i, n in enumerate(names)}
        unit_of = np.asarray([index[str(g)] for g in groups], np.int64)
        tables = {k: t.grouped(unit_of, len(names)) for k, t in self.tables.items()}
        return MatchTables(self.frame_ids, self.protocol, self.ap_formula, self.classes, self.regions, self.metrics,
                           tables, tuple(names))

    def ap(self, counts: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
        """The official result of each resample, as arrays: ``{region: {"Car_3d": (B,), ..., "mAP_3d": (B,)}}``.

        Args:
            counts: (B, U) non-negative integers: how many times each unit is in each resample (a row of ones
                is the evaluated set itself).
        """
        counts = np.atleast_2d(np.asarray(counts))
        if counts.shape[1] != self.n_units or (counts < 0).any():
            raise ValueError(f"counts: expected (B, {self.n_units}) non-negative integers, got {counts.shape}")
        out: dict[str, dict[str, np.ndarray]] = {}
        for region in self.regions:
            vals: dict[str, np.ndarray] = {}
            for cls in self.classes:
                for metric in self.metrics:
                    prec = self.tables[(region, cls, metric)].precision(counts)
                    vals[mn.ap_key(cls, metric)] = ap_from_precision(prec, self.ap_formula)
            for metric in self.metrics:
                s = np.zeros(len(counts))
                for cls in self.classes:  # the evaluator's order: summed class by class, then divided
                    s = s + vals[mn.ap_key(cls, metric)]
                vals[mn.map_key(metric)] = s / len(self.classes)
            out[region] = vals
        return out


def _resolve_regions(proto, regions: Sequence[str | Region] | None) -> list[Region]:
    official = {r.name: r for r in official_regions(proto)}
    if regions is None:
        return list(official.values())
    out = []
    for r in regions:
        if isinstance(r, Region):
            out.append(r)
        elif r in official:
            out.append(official[r])
        elif r.startswith("dist_"):
            found = [d for d in distance_regions(tuple(float(v.replace("p", ".")) for v in r.split("_")[1:]))
                     if d.name == r]
            if not found:
                raise ValueError(f"region {r!r}: expected dist_<lo>_<hi>")
            out.append(found[0])
        else:
            raise ValueError(f"region {r!r}: expected one of {list(official)} (or a dist_<lo>_<hi> bin, or a "
                             f"lxl.eval.protocols.Region) for the {proto.name} protocol")
    return out


def match_tables(
    gt: Mapping[str, KittiLabels],
    pred: Mapping[str, KittiLabels],
    protocol: str = "vod",
    regions: Sequence[str | Region] | None = None,
    metrics: Sequence[str] = (mn.METRIC_3D,),
    classes: Sequence[str] | None = None,
    recall_points: str | int | None = None,
    frames: Sequence[str] | None = None,
    legacy_vod_tudelft_103: bool = False,
) -> MatchTables:
    """Precompute the matching of ``pred`` against ``gt`` per frame (arguments as :func:`lxl.eval.evaluate_labels`).

    The evaluated frames are the keys of ``pred`` (sorted), or those listed in ``frames``; ``regions`` are region
    names of the protocol (default its official ones) or :class:`lxl.eval.protocols.Region` objects built for
    these frames; ``metrics`` are box metrics (``3d``, ``bev``, ``3d_exact``, ``bev_exact``).
    """
    from lxl.eval.api import _resolve_ap, _resolve_classes, evaluated_frames

    proto = get_protocol(protocol)
    bad = [m for m in metrics if m not in SUPPORTED_METRICS]
    if bad or not metrics:
        raise ValueError(f"metrics: expected some of {list(SUPPORTED_METRICS)}, got {list(metrics)}")
    cls_names = _resolve_classes(proto, classes)
    ap_name = _resolve_ap(proto, recall_points)
    gt, pred, frame_ids = evaluated_frames(gt, pred, frames)  # as the official evaluation selects them
    if not frame_ids:
        raise DataFormatError("predictions", "frames", "at least one evaluated frame", "none")
    regs = _resolve_regions(proto, regions)
    objs = ObjectSet.from_labels(frame_ids, gt, pred)
    overlaps = compute_overlaps(objs, tuple(dict.fromkeys(metrics)), legacy_103=legacy_vod_tudelft_103)
    tables = {}
    for region in regs:
        for cls in cls_names:
            ign_gt, ign_dt = flags(proto, objs, cls, region)
            for metric in metrics:
                thr = proto.min_overlap[mn.base_metric(metric)][cls]
                tables[(region.name, cls, metric)] = frame_matches(objs, overlaps[metric], ign_gt, ign_dt, thr)
    return MatchTables(tuple(frame_ids), proto.name, ap_name, cls_names, tuple(r.name for r in regs),
                       tuple(dict.fromkeys(metrics)), tables, tuple(frame_ids))
