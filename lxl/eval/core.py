"""The KITTI matching and precision curve of the VoD devkit (``kitti_official_evaluate.py``), vectorised.

What is reproduced, step for step (the devkit's names in brackets):

* **flags** (``clean_data``): each ground-truth object is valid (0), ignored (1) or of another class (-1) for
  the class being evaluated, each detection likewise; the protocols (:mod:`lxl.eval.protocols`) decide them.
* **pass 1** (``compute_statistics_jit(compute_fp=False)``): per frame, ground truth in file order; each
  non-(-1) object takes the *highest-scoring* still-unassigned non-(-1) detection whose overlap is strictly
  above the threshold (ignored detections included); when both are valid the score is a TP score.
* **thresholds** (``get_thresholds``): at most 41 of the TP scores, chosen by recall steps of 1/40, with the
  devkit's behaviour for few objects (fewer thresholds, the curve filled from index 0).
* **pass 2** (``fused_compute_statistics``): for each threshold, detections scoring below it are dropped;
  each object takes the valid detection with the *largest* overlap (first one on ties), falling back to the
  first ignored detection above the threshold. Ignored objects, and objects taken by an ignored detection,
  are neither TP nor FN; unassigned valid detections are FP, less those inside a DontCare box (2-D only).
* **curves** (``eval_class``): precision ``tp / (tp + fp)`` per threshold, made monotone with a suffix
  maximum; the AOS similarity curve likewise.

The loops the devkit runs per frame run here once per ground-truth *rank* (the k-th relevant object of every
frame at once): pass 1 over arrays ``(frames, detections)``, pass 2 over ``(frames, candidates, thresholds)``
where the candidates are the few detections overlapping that object (in detection order, so ties resolve as
in the devkit); every float operation that reaches a result is done in the devkit's order, so the curves are
bit-identical.

``DontCare`` lines need nothing special here: in the ground truth they are "another class" (-1) for every
class and their image boxes feed the 2-D false-positive rule (:func:`dontcare_hits`); in prediction files they
are detections of a class nobody evaluates, flagged by the same rules as any other (:mod:`lxl.eval.protocols`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lxl.data.kitti import KittiLabels
from lxl.eval import iou as iou_mod
from lxl.eval import metric_names as mn

N_SAMPLE_PTS = 41
NO_DETECTION = -10000000.0
METRIC_INDEX = {mn.METRIC_2D: 0, mn.METRIC_BEV: 1, mn.METRIC_3D: 2}  # the devkit's metric numbering


@dataclass(frozen=True)
class ObjectSet:
    """Ground truth and detections of all evaluated frames, flattened frame by frame (file order inside).

    Attributes:
        frame_ids: (F,) frame ids, in evaluation order.
        gt_frame, dt_frame: (G,), (D,) int64 frame index of each object (non-decreasing).
        gt_names, dt_names: (G,), (D,) names lower-cased (the devkit compares ``name.lower()``).
        gt_dontcare: (G,) bool, name exactly ``DontCare`` (case-sensitive, as the devkit tests it).
        gt_bbox, dt_bbox: (G, 4), (D, 4) image boxes ``x1 y1 x2 y2``.
        gt_cam, dt_cam: (G, 7), (D, 7) camera boxes in the devkit's layout ``x, y, z, l, h, w, ry``.
        gt_alpha, dt_alpha: (G,), (D,). gt_occluded: (G,) int64. dt_score: (D,).
    """

    frame_ids: tuple[str, ...]
    gt_frame: np.ndarray
    gt_names: np.ndarray
    gt_dontcare: np.ndarray
    gt_bbox: np.ndarray
    gt_cam: np.ndarray
    gt_alpha: np.ndarray
    gt_occluded: np.ndarray
    dt_frame: np.ndarray
    dt_names: np.ndarray
    dt_bbox: np.ndarray
    dt_cam: np.ndarray
    dt_alpha: np.ndarray
    dt_score: np.ndarray

    @property
    def n_frames(self) -> int:
        return len(self.frame_ids)

    @staticmethod
    def from_labels(
        frame_ids: list[str], gt: dict[str, KittiLabels], dt: dict[str, KittiLabels]
    ) -> ObjectSet:
        """Flatten per-frame labels; ``dt`` labels must carry scores (checked by the caller)."""

        def cat(labels: list[KittiLabels], with_score: bool):
            frame = np.concatenate([np.full(len(lab), i, np.int64) for i, lab in enumerate(labels)] or
                                   [np.zeros(0, np.int64)])
            names = [n for lab in labels for n in lab.names]
            dims = np.concatenate([lab.dims_hwl for lab in labels] or [np.zeros((0, 3))]).reshape(-1, 3)  # (K, 3)
            loc = np.concatenate([lab.location for lab in labels] or [np.zeros((0, 3))]).reshape(-1, 3)  # (K, 3)
            ry = np.concatenate([lab.rotation_y for lab in labels] or [np.zeros(0)])
            # (K, 7) x, y, z, l, h, w, ry: the devkit reorders the file's h, w, l to l, h, w.
            cam = np.column_stack([loc, dims[:, [2, 0, 1]], ry]) if len(ry) else np.zeros((0, 7))
            out = dict(
                frame=frame,
                names=np.asarray([n.lower() for n in names], dtype=str),
                raw_names=names,
                bbox=np.concatenate([lab.bbox for lab in labels] or [np.zeros((0, 4))]).reshape(-1, 4),  # (K, 4)
                cam=cam.astype(np.float64),
                alpha=np.concatenate([lab.alpha for lab in labels] or [np.zeros(0)]).astype(np.float64),
                occluded=np.concatenate([lab.occluded for lab in labels] or [np.zeros(0, np.int64)]),
            )
            if with_score:
                out["score"] = np.concatenate(
                    [lab.score if lab.score is not None else np.zeros(0) for lab in labels] or [np.zeros(0)]
                ).astype(np.float64)
            return out

        g = cat([gt[f] for f in frame_ids], False)
        d = cat([dt[f] for f in frame_ids], True)
        return ObjectSet(
            frame_ids=tuple(frame_ids),
            gt_frame=g["frame"], gt_names=g["names"],
            gt_dontcare=np.asarray([n == "DontCare" for n in g["raw_names"]], dtype=bool),
            gt_bbox=g["bbox"], gt_cam=g["cam"], gt_alpha=g["alpha"], gt_occluded=g["occluded"],
            dt_frame=d["frame"], dt_names=d["names"], dt_bbox=d["bbox"], dt_cam=d["cam"], dt_alpha=d["alpha"],
            dt_score=d["score"],
        )


@dataclass(frozen=True)
class SparseOverlaps:
    """Non-zero overlaps of same-frame (detection, ground truth) pairs, for one metric.

    Attributes:
        dt, gt: (P,) global detection / ground-truth indices.
        value: (P,) float64 overlaps (float32 values for bev/3d, as the devkit's).
    """

    dt: np.ndarray
    gt: np.ndarray
    value: np.ndarray


# Same-frame pairs enumerated at once (bounds the temporaries of compute_overlaps to a few hundred MB).
_PAIR_CHUNK = 1 << 21


def frame_pairs(objs: ObjectSet, frames: range | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Every same-frame (detection, ground truth) pair of ``frames`` (default all).

    Returns:
        ``(dt (P,), gt (P,))`` global indices, frame by frame, detection-major inside a frame.
    """
    nf = objs.n_frames
    n_dt = np.bincount(objs.dt_frame, minlength=nf)  # (F,)
    n_gt = np.bincount(objs.gt_frame, minlength=nf)
    dt_start = np.cumsum(n_dt) - n_dt  # first index of each frame's objects
    gt_start = np.cumsum(n_gt) - n_gt
    f = np.arange(nf) if frames is None else np.arange(frames.start, frames.stop)
    per = n_dt[f] * n_gt[f]  # pairs per frame
    total = int(per.sum())
    if total == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    frame = np.repeat(f, per)  # (P,) frame of each pair
    local = np.arange(total) - np.repeat(np.cumsum(per) - per, per)  # rank of the pair inside its frame
    g_cnt = n_gt[frame]
    return dt_start[frame] + local // g_cnt, gt_start[frame] + local % g_cnt


def _frame_chunks(objs: ObjectSet, limit: int | None = None) -> list[range]:
    """Consecutive frame ranges holding at most ``limit`` pairs each (a bigger frame gets its own range)."""
    limit = _PAIR_CHUNK if limit is None else limit
    nf = objs.n_frames
    per = np.bincount(objs.dt_frame, minlength=nf) * np.bincount(objs.gt_frame, minlength=nf)
    chunks, start, acc = [], 0, 0
    for i, n in enumerate(per.tolist()):
        if acc and acc + n > limit:
            chunks.append(range(start, i))
            start, acc = i, 0
        acc += n
    if nf:
        chunks.append(range(start, nf))
    return chunks


def _reach(cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per box: BEV centre (K, 2), circumscribed radius (K,) and coordinate scale (K,) for the prefilter."""
    centre = cam[:, [0, 2]]  # camera x, z
    radius = 0.5 * np.hypot(cam[:, 3], cam[:, 5])  # half the footprint diagonal (l, w)
    return centre, radius, np.abs(centre).max(axis=1) + radius


def near_pairs(objs: ObjectSet, frames: range, gt_cam: np.ndarray, dt_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Same-frame (detection, ground truth) pairs of ``frames`` whose footprints may overlap.

    A pair is kept unless the circumscribed circles of the two footprints are apart by a safe margin
    (``dist > r_gt + r_dt + 1e-3 + 1e-5 * scale``): for the others the devkit finds no intersection vertex and
    their overlap is exactly 0. Candidates come from a window on camera z around each ground truth (detections
    sorted by frame, then z), so the (D x G) pairs of a frame are not all enumerated.

    Args:
        objs: all frames. frames: consecutive frame indices.
        gt_cam, dt_cam: (G, 7), (D, 7) camera boxes as the IoU sees them (``x, y, z, l, h, w, ry``).

    Returns:
        ``(dt (P,), gt (P,))`` global indices (no particular order).
    """
    g_c, g_r, g_s = _reach(gt_cam)
    d_c, d_r, d_s = _reach(dt_cam)
    g0, g1 = np.searchsorted(objs.gt_frame, [frames.start, frames.stop])
    d0, d1 = np.searchsorted(objs.dt_frame, [frames.start, frames.stop])
    gi, di = np.arange(g0, g1), np.arange(d0, d1)
    if not gi.size or not di.size:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    finite = all(np.isfinite(v).all() for v in (g_c[gi], g_r[gi], g_s[gi], d_c[di], d_r[di], d_s[di]))
    if finite:
        gz, dz = g_c[gi, 1], d_c[di, 1]
        half = g_r[gi] + d_r[di].max() + 1e-3 + 1e-5 * (g_s[gi] + d_s[di].max())  # >= every pair's limit
        span = max(float(np.abs(gz).max() + half.max()), float(np.abs(dz).max()))
        big = 4.0 * span + 4.0  # frames far apart on the key axis
        key = (objs.dt_frame[di] - frames.start) * big + dz
        order = np.argsort(key, kind="stable")
        key = key[order]
        q = (objs.gt_frame[gi] - frames.start) * big + gz
        tol = 1e-3 + 1e-12 * (abs(q).max() + big)  # float rounding of the keys, generously
        lo = np.searchsorted(key, q - half - tol, side="left")
        hi = np.searchsorted(key, q + half + tol, side="right")
        cnt = hi - lo
        total = int(cnt.sum())
        local = np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        pgt = np.repeat(gi, cnt)
        pdt = di[order[np.repeat(lo, cnt) + local]]
    else:  # non-finite boxes: every pair (the test below keeps the non-finite ones, as before)
        pdt, pgt = frame_pairs(objs, frames)
    dx, dzz = g_c[pgt, 0] - d_c[pdt, 0], g_c[pgt, 1] - d_c[pdt, 1]
    lim = g_r[pgt] + d_r[pdt] + 1e-3 + 1e-5 * (g_s[pgt] + d_s[pdt])
    near = np.flatnonzero(~(dx * dx + dzz * dzz > lim * lim))  # NaN-safe: keeps non-finite pairs
    return pdt[near], pgt[near]


def compute_overlaps(
    objs: ObjectSet, metrics: tuple[str, ...] = mn.BOX_METRICS, legacy_103: bool = False
) -> dict[str, SparseOverlaps]:
    """The devkit's ``calculate_iou_partly`` for the given metrics, keeping the non-zero pairs only.

    Pairs whose footprints' circumscribed circles are apart by a safe margin are skipped for bev / 3d (the
    devkit finds no intersection vertex for them: their overlap is exactly 0 there too).

    Args:
        objs: all frames.
        metrics: any of ``"3d"``, ``"bev"``, ``"2d"``, and ``"3d_exact"``, ``"bev_exact"`` (the exact float64
            rotated IoU of :func:`lxl.eval.iou.exact_intersection_area_pairs`, not the devkit's).
        legacy_103: the vod-tudelft 1.0.3 wheel's ``+0.01`` on the detections' ``rotation_y`` (bev, 3d) and
            image box (2d). The exact metrics never apply it (they measure the boxes as written).
    """
    unknown = [m for m in metrics if m not in METRIC_INDEX and m not in mn.EXACT_BOX_METRICS]
    if unknown:
        raise ValueError(f"unknown overlap metrics {unknown}")
    exact = any(m in metrics for m in mn.EXACT_BOX_METRICS)
    official = any(m in metrics for m in mn.BOX_METRICS)
    box = exact or official
    d7 = iou_mod.detection_boxes_for_iou(objs.dt_cam, legacy_103)
    g5_all, d5_all = objs.gt_cam[:, [0, 2, 3, 5, 6]], d7[:, [0, 2, 3, 5, 6]]  # (N, 5) x, z, l, w, ry
    x5_all = objs.dt_cam[:, [0, 2, 3, 5, 6]]  # the detections as written (exact metrics)
    if official:  # float32 footprint corners once per box (the devkit's rbbox_to_corners), gathered per pair
        g_corners, d_corners = iou_mod.footprint_corners_f32(g5_all), iou_mod.footprint_corners_f32(d5_all)
    dtb = objs.dt_bbox + (0.01 if legacy_103 else 0.0)
    parts: dict[str, list[SparseOverlaps]] = {m: [] for m in metrics}
    for frames in _frame_chunks(objs):
        if box:  # the legacy shift rotates only: same centres and radii
            bdt, bgt = near_pairs(objs, frames, objs.gt_cam, d7)
        if exact:  # the same near pairs (the circle test holds for any exact geometry too)
            x_inter = iou_mod.exact_intersection_area_pairs(g5_all[bgt], x5_all[bdt])
            xz = np.flatnonzero(x_inter > 0)
            xdt, xgt, x_inter = bdt[xz], bgt[xz], x_inter[xz]
            if mn.METRIC_BEV_EXACT in metrics:
                parts[mn.METRIC_BEV_EXACT].append(
                    _sparse(xdt, xgt, iou_mod.exact_bev_iou_pairs(g5_all[xgt], x5_all[xdt], x_inter)))
            if mn.METRIC_3D_EXACT in metrics:
                parts[mn.METRIC_3D_EXACT].append(
                    _sparse(xdt, xgt, iou_mod.exact_iou_3d_pairs(objs.gt_cam[xgt], objs.dt_cam[xdt], x_inter)))
        if official:
            inter = iou_mod.intersection_area_corners(g_corners[bgt], d_corners[bdt])
            nz = np.flatnonzero(inter > 0)  # zero intersection gives 0 for both metrics
            odt, ogt, inter = bdt[nz], bgt[nz], inter[nz]
            if mn.METRIC_BEV in metrics:
                parts[mn.METRIC_BEV].append(
                    _sparse(odt, ogt, iou_mod.bev_iou_pairs(g5_all[ogt], d5_all[odt], inter)))
            if mn.METRIC_3D in metrics:
                parts[mn.METRIC_3D].append(_sparse(odt, ogt, iou_mod.iou_3d_pairs(objs.gt_cam[ogt], d7[odt], inter)))
        if mn.METRIC_2D in metrics:
            pdt, pgt = frame_pairs(objs, frames)
            parts[mn.METRIC_2D].append(_sparse(pdt, pgt, iou_mod.iou_2d_pairs(objs.gt_bbox[pgt], dtb[pdt])))
    return {m: _concat(p) for m, p in parts.items()}


def _concat(parts: list[SparseOverlaps]) -> SparseOverlaps:
    if not parts:
        return SparseOverlaps(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    return SparseOverlaps(*(np.concatenate([getattr(p, k) for p in parts]) for k in ("dt", "gt", "value")))


def _sparse(dt: np.ndarray, gt: np.ndarray, value: np.ndarray) -> SparseOverlaps:
    keep = value != 0
    return SparseOverlaps(dt[keep], gt[keep], value[keep])


def dontcare_hits(objs: ObjectSet, min_overlap: float) -> np.ndarray:
    """(D,) bool: the detection's image box lies in a DontCare box (intersection / its area > threshold)."""
    hit = np.zeros(len(objs.dt_frame), bool)
    dc = np.flatnonzero(objs.gt_dontcare)
    if not dc.size or not len(objs.dt_frame):
        return hit
    pdt, pgt = frame_pairs(objs)
    keep = objs.gt_dontcare[pgt]
    pdt, pgt = pdt[keep], pgt[keep]
    ov = iou_mod.iou_2d_pairs(objs.gt_bbox[pgt], objs.dt_bbox[pdt], criterion=0)
    hit[pdt[ov > min_overlap]] = True
    return hit


def get_thresholds(scores: np.ndarray, num_gt: int, num_sample_pts: int = N_SAMPLE_PTS) -> np.ndarray:
    """The devkit's ``get_thresholds``: score thresholds at recall steps of ``1 / (num_sample_pts - 1)``.

    Args:
        scores: (N,) TP scores of pass 1 (``N <= num_gt``).
        num_gt: number of valid ground-truth objects.

    Returns:
        (T,) thresholds, descending, ``T <= num_sample_pts``.
    """
    s = np.sort(np.asarray(scores, dtype=np.float64))[::-1]  # descending, as the devkit's sort + reverse
    n = len(s)
    out: list[float] = []
    current = 0.0
    step = 1 / (num_sample_pts - 1.0)
    for i in range(n):
        l_recall = (i + 1) / num_gt
        r_recall = (i + 2) / num_gt if i < n - 1 else l_recall
        if (r_recall - current) < (current - l_recall) and i < n - 1:
            continue
        out.append(float(s[i]))
        current += step
    return np.asarray(out, dtype=np.float64)


@dataclass(frozen=True)
class Curve:
    """Sampled curves of one (class, region, metric), as the devkit's ``eval_class`` returns them.

    Attributes:
        precision, recall: (41,) monotone (suffix-max) curves; entries past ``len(thresholds)`` are 0.
        orientation: (41,) AOS similarity curve, or None when not computed.
        thresholds: (T,) score thresholds, T <= 41.
        num_valid_gt: valid ground-truth objects (the recall denominator).
    """

    precision: np.ndarray
    recall: np.ndarray
    orientation: np.ndarray | None
    thresholds: np.ndarray
    num_valid_gt: int


def _rank_in_frame(frame: np.ndarray) -> np.ndarray:
    """(K,) rank of each element among those of its frame (``frame`` non-decreasing)."""
    return np.arange(len(frame)) - np.searchsorted(frame, frame, side="left")


def frame_tables(objs: ObjectSet, overlaps: SparseOverlaps, ign_gt: np.ndarray, ign_dt: np.ndarray):
    """The relevant (non -1) objects of each frame, compressed and padded, keeping file order (shared by
    :func:`compute_curve` and the bootstrap's per-frame matching, ``lxl.eval.bootstrap.frame_matches``).

    Returns:
        gflag (F, Gc) int8 the GT flags (-1 = padding), dflag (F, Dc) int8 the detections' flags, score (F, Dc)
        float64 (-inf padding), ov (Gc, F, Dc) float64 the dense overlaps of the relevant pairs (ov[g] contiguous),
        then gi (Gr,) / di (Dr,) the relevant objects' indices and g_rank / d_rank their column in their frame.
    """
    nf = objs.n_frames
    gi = np.flatnonzero(ign_gt != -1)
    di = np.flatnonzero(ign_dt != -1)
    g_rank, d_rank = _rank_in_frame(objs.gt_frame[gi]), _rank_in_frame(objs.dt_frame[di])
    n_g = int(g_rank.max()) + 1 if gi.size else 0
    n_d = int(d_rank.max()) + 1 if di.size else 0
    gflag = np.full((nf, n_g), -1, np.int8)  # (F, Gc) padded with -1
    gflag[objs.gt_frame[gi], g_rank] = ign_gt[gi]
    dflag = np.full((nf, n_d), -1, np.int8)  # (F, Dc)
    dflag[objs.dt_frame[di], d_rank] = ign_dt[di]
    score = np.full((nf, n_d), -np.inf)
    score[objs.dt_frame[di], d_rank] = objs.dt_score[di]
    g_pos = np.full(len(ign_gt), -1, np.int64)
    g_pos[gi] = g_rank
    d_pos = np.full(len(ign_dt), -1, np.int64)
    d_pos[di] = d_rank
    keep = (g_pos[overlaps.gt] >= 0) & (d_pos[overlaps.dt] >= 0)
    ov = np.zeros((n_g, nf, n_d))  # (Gc, F, Dc) dense overlaps of the relevant pairs, ov[g] contiguous
    ov[g_pos[overlaps.gt[keep]], objs.dt_frame[overlaps.dt[keep]], d_pos[overlaps.dt[keep]]] = overlaps.value[keep]
    return gflag, dflag, score, ov, gi, di, g_rank, d_rank


def compute_curve(
    objs: ObjectSet,
    overlaps: SparseOverlaps,
    ign_gt: np.ndarray,
    ign_dt: np.ndarray,
    min_overlap: float,
    dc_hit: np.ndarray | None = None,
    with_aos: bool = False,
) -> Curve:
    """Both matching passes and the precision curve of one class, region and metric.

    Args:
        objs: all frames.
        overlaps: the metric's non-zero pair overlaps.
        ign_gt: (G,) int8 0 valid / 1 ignored / -1 other class, per ground-truth object.
        ign_dt: (D,) int8 likewise per detection.
        min_overlap: the IoU threshold (a match needs ``overlap > min_overlap``).
        dc_hit: (D,) DontCare test of each detection (2-D metric only), or None.
        with_aos: also accumulate the orientation similarity (uses ``alpha``).
    """
    nf = objs.n_frames
    num_valid = int(np.count_nonzero(ign_gt == 0))
    gflag, dflag, score, ov, gi, di, g_rank, d_rank = frame_tables(objs, overlaps, ign_gt, ign_dt)
    n_g, n_d = gflag.shape[1], dflag.shape[1]
    real_d = dflag != -1

    # --- pass 1: TP scores -------------------------------------------------------------------------------
    avail = real_d & (score > NO_DETECTION)
    tp_scores = []
    for g in range(n_g):
        gcol = gflag[:, g]
        hit = (ov[g] > min_overlap) & avail  # (F, Dc)
        rows = np.flatnonzero((gcol != -1) & hit.any(axis=1))
        if not rows.size:
            continue
        best = np.where(hit[rows], score[rows], -np.inf).argmax(axis=1)  # highest score, first on ties
        avail[rows, best] = False
        is_tp = (gcol[rows] == 0) & (dflag[rows, best] == 0)
        tp_scores.append(score[rows[is_tp], best[is_tp]])
    thresholds = get_thresholds(np.concatenate(tp_scores) if tp_scores else np.zeros(0), num_valid)
    n_t = len(thresholds)
    if n_t > N_SAMPLE_PTS:  # pragma: no cover - impossible by construction (the devkit would IndexError)
        raise RuntimeError(f"{n_t} thresholds > {N_SAMPLE_PTS}")

    # --- pass 2: tp / fp / fn (and similarity) per threshold ----------------------------------------------
    tp = np.zeros(n_t, np.int64)
    fn = np.zeros(n_t, np.int64)
    sim = np.zeros((nf, n_t)) if with_aos else None
    galpha = np.zeros((nf, n_g))
    dalpha = np.zeros((nf, n_d))
    if with_aos:
        galpha[objs.gt_frame[gi], g_rank] = objs.gt_alpha[gi]
        dalpha[objs.dt_frame[di], d_rank] = objs.dt_alpha[di]
    # usable[f, d, t]: relevant, scoring at least threshold t, not yet assigned.
    usable = (score[:, :, None] >= thresholds[None, None, :]) & real_d[:, :, None]  # (F, Dc, T)
    for g in range(n_g):
        gcol = gflag[:, g]
        act = gcol != -1
        hitg = (ov[g] > min_overlap) & real_d  # (F, Dc)
        any_hit = hitg.any(axis=1)
        fn += int(np.count_nonzero(act & ~any_hit & (gcol == 0)))
        rows = np.flatnonzero(act & any_hit)
        if not rows.size or not n_t:
            continue
        # The (few) detections overlapping this object, in detection order: (R, K) indices, K = most per row.
        hit_r = hitg[rows]  # (R, Dc)
        n_hit = hit_r.sum(axis=1)
        k = int(n_hit.max())
        cand = np.argsort(~hit_r, axis=1, kind="stable")[:, :k]  # (R, K) ascending detection index
        ok = np.arange(k)[None, :] < n_hit[:, None]  # (R, K) real candidates (the rest is padding)
        dfl = dflag[rows[:, None], cand]  # (R, K)
        u = usable[rows[:, None], cand]  # (R, K, T)
        valid = u & (ok & (dfl == 0))[:, :, None]
        ignored = u & (ok & (dfl == 1))[:, :, None]
        o = np.where(valid, ov[g][rows[:, None], cand][:, :, None], -np.inf)  # (R, K, T)
        has_valid = valid.any(axis=1)  # (R, T)
        has_ign = ignored.any(axis=1)
        # largest overlap (first on ties, in detection order), else the first ignored detection
        pick = np.where(has_valid, o.argmax(axis=1), ignored.argmax(axis=1))  # (R, T) index into K
        det = np.take_along_axis(cand, pick, axis=1)  # (R, T) detection rank in its frame
        has = has_valid | has_ign
        g_valid = (gcol[rows] == 0)[:, None]  # (R, 1)
        fn += np.count_nonzero(~has & g_valid, axis=0)
        is_tp = has_valid & g_valid
        tp += np.count_nonzero(is_tp, axis=0)
        r_i, t_i = np.nonzero(has)
        usable[rows[r_i], det[r_i, t_i], t_i] = False
        if sim is not None:
            r_i, t_i = np.nonzero(is_tp)
            f_i = rows[r_i]
            delta = galpha[f_i, g] - dalpha[f_i, det[r_i, t_i]]
            sim[f_i, t_i] += (1.0 + _cos_f64(delta)) / 2.0
    free_valid = usable & (dflag == 0)[:, :, None]  # unassigned valid detections above each threshold
    fp = np.count_nonzero(free_valid, axis=(0, 1))
    if dc_hit is not None and n_d:
        dc = np.zeros((nf, n_d), bool)
        dc[objs.dt_frame[di], d_rank] = dc_hit[di]
        fp = fp - np.count_nonzero(free_valid & dc[:, :, None], axis=(0, 1))

    # --- curves ------------------------------------------------------------------------------------------
    tp_f, fp_f, fn_f = tp.astype(np.float64), fp.astype(np.float64), fn.astype(np.float64)
    prec = np.zeros(N_SAMPLE_PTS)
    rec = np.zeros(N_SAMPLE_PTS)
    orient = np.zeros(N_SAMPLE_PTS) if with_aos else None
    with np.errstate(divide="ignore", invalid="ignore"):
        rec[:n_t] = tp_f / (tp_f + fn_f)
        prec[:n_t] = tp_f / (tp_f + fp_f)
        if orient is not None and sim is not None:
            sim_total = np.cumsum(sim, axis=0)[-1] if nf and n_t else np.zeros(n_t)  # frame order
            orient[:n_t] = sim_total / (tp_f + fp_f)
    return Curve(
        precision=_suffix_max(prec, n_t),
        recall=_suffix_max(rec, n_t),
        orientation=None if orient is None else _suffix_max(orient, n_t),
        thresholds=thresholds,
        num_valid_gt=num_valid,
    )


def _suffix_max(v: np.ndarray, n: int) -> np.ndarray:
    """``v[i] = max(v[i:])`` for ``i < n`` (NaN-propagating like ``np.max``)."""
    out = v.copy()
    out[:n] = np.maximum.accumulate(v[::-1])[::-1][:n]
    return out


def _cos_f64(x: np.ndarray) -> np.ndarray:
    """float64 cosine through the C library (``math.cos``), as numba's ``np.cos`` on a float64 scalar."""
    if not x.size:
        return np.zeros(0)
    uniq, inv = np.unique(x, return_inverse=True)
    vals = np.fromiter(map(math.cos, uniq.tolist()), dtype=np.float64, count=len(uniq))
    return vals[inv.reshape(-1)]  # inverse indices flattened to (N,)


def ap_r11(prec: np.ndarray) -> float:
    """The devkit's ``get_m_ap``: samples 0, 4, ..., 40 summed in order, ``/ 11 * 100``."""
    s = 0.0
    for i in range(0, N_SAMPLE_PTS, 4):
        s = s + float(prec[i])
    return s / 11 * 100


def ap_r40(prec: np.ndarray) -> float:
    """The devkit's ``get_m_ap_r40``: samples 1..40 summed in order, ``/ 40 * 100``."""
    s = 0.0
    for i in range(1, N_SAMPLE_PTS):
        s = s + float(prec[i])
    return s / 40 * 100


def ap_tj4d(prec: np.ndarray) -> float:
    """TJ4DRadSet's released ``get_mAP``: all 41 samples summed in order, ``/ 40 * 100`` (up to 102.5)."""
    s = 0.0
    for i in range(N_SAMPLE_PTS):
        s = s + float(prec[i])
    return s / 40 * 100


AP_FUNCTIONS = {mn.R11: ap_r11, mn.R40: ap_r40, mn.TJ4D_AP: ap_tj4d}
