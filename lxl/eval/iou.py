"""Box overlaps computed exactly as the View-of-Delft devkit (``kitti_official_evaluate.py``) computes them.

The devkit's rotated-rectangle intersection (``rotate_iou_cpu.rotate_iou_eval``, a numba port of RRPN's CUDA
kernel) runs in **float32**; its results differ from exact float64 geometry by up to ~2e-3 on near-identical
boxes, which decides matches at the 0.25 / 0.5 thresholds. This module re-implements the same algorithm,
operation by operation and in the same order, vectorised over box pairs with numpy float32 arithmetic, so
that every IoU is bit-identical to the devkit's:

1. corners of each ``(x, z, l, w, ry)`` footprint: ``x' = x + (cos*dx + sin*dz)``, ``z' = z + (-sin*dx +
   cos*dz)`` with ``cos``/``sin`` from C's ``cosf``/``sinf`` (what numba's ``math.cos`` on a float32 calls;
   numpy's float32 ``cos`` differs from it in ~15 % of the values, a rounded float64 ``cos`` in ~1 %);
2. candidate vertices in the devkit's order: corner ``i`` of box 1 inside box 2, corner ``i`` of box 2 inside
   box 1 (``i = 0..3``, interleaved), then the 16 edge/edge crossings ``(i, j)``;
3. vertices sorted by the devkit's pseudo-angle key (a stable sort, as its insertion sort is), and the
   polygon area as a fan of triangles from the first vertex, accumulated in float64.

Known devkit quirks that are therefore reproduced (not bugs of this port): two *bit-identical* rotated boxes
usually get an intersection of 0 (float32 rounding makes corners fall just outside each other and the
remaining vertices are duplicates), so a "perfect" detection copied from the ground truth can be a miss.

Pairs whose circumscribed circles are clearly apart are skipped: the devkit gets no vertex for them either,
so their overlap is exactly 0 there too.

Beside it, for the ``iou="exact"`` option (not official): :func:`exact_intersection_area_pairs` clips one
rectangle by the other's four half-planes in float64 (Sutherland-Hodgman) and measures the polygon, so an
identical pair gets IoU 1; the 3-D IoU uses the devkit's vertical overlap.

Conventions: the devkit is called with the detections first, so in every pair the ground truth is its
"query box" (``rbox1``, ``pts1``) and the detection the other one; areas and unions are summed in that order.
"""

from __future__ import annotations

import ctypes
import ctypes.util

import numpy as np

from lxl.eval import metric_names as mn

F32 = np.float32
# Pairs processed at once by the rotated intersection (bounds the (P, 24, 2) temporaries to ~25 MB).
_CHUNK = 1 << 16


def _load_libm():
    """C's ``cosf``/``sinf`` through ctypes, or None where the C math library cannot be loaded."""
    for name in (ctypes.util.find_library("m"), "libm.so.6", "libm.dylib"):
        if not name:
            continue
        try:
            lib = ctypes.CDLL(name)
            cosf, sinf = lib.cosf, lib.sinf
        except (OSError, AttributeError):
            continue
        for f in (cosf, sinf):
            f.restype = ctypes.c_float
            f.argtypes = [ctypes.c_float]
        return cosf, sinf
    return None


_LIBM = _load_libm()
#: True when float32 cos/sin come from the C library (bit-identical to the devkit on the same machine).
EXACT_TRIG = _LIBM is not None


def cos_sin_f32(angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """float32 ``cos``/``sin`` as numba's ``math.cos``/``math.sin`` compute them on a float32 argument.

    Args:
        angle: (N,) angles (cast to float32 first, as the devkit does).

    Returns:
        ``(cos, sin)``, each (N,) float32. Each distinct angle costs one C call (``cosf``/``sinf``); without a
        loadable C math library the float64 results rounded to float32 are used instead (equal in ~99 %).
    """
    a = np.asarray(angle, dtype=F32).reshape(-1)  # (N,)
    if a.size == 0:
        return np.zeros(0, F32), np.zeros(0, F32)
    uniq, inv = np.unique(a, return_inverse=True)
    if _LIBM is not None:
        cosf, sinf = _LIBM
        vals = uniq.tolist()
        c = np.fromiter(map(cosf, vals), dtype=F32, count=len(vals))
        s = np.fromiter(map(sinf, vals), dtype=F32, count=len(vals))
    else:  # pragma: no cover - platforms without a C math library
        u64 = uniq.astype(np.float64)
        c, s = np.cos(u64).astype(F32), np.sin(u64).astype(F32)
    inv = inv.reshape(-1)  # numpy 2 may return inv with the input's shape; flatten to (N,)
    return c[inv], s[inv]


def footprint_corners_f32(boxes5: np.ndarray) -> np.ndarray:
    """BEV corners of ``(x, z, l, w, ry)`` footprints as the devkit's ``rbbox_to_corners`` computes them.

    Args:
        boxes5: (N, 5) camera-frame ``x, z, l, w, rotation_y`` (cast to float32).

    Returns:
        (N, 4, 2) float32 corners ``(x', z')`` in the devkit's order (local ``(-l/2,-w/2), (-l/2,+w/2),
        (+l/2,+w/2), (+l/2,-w/2)``).
    """
    b = np.asarray(boxes5, dtype=F32).reshape(-1, 5)  # (N, 5)
    c, s = cos_sin_f32(b[:, 4])
    hl, hw = b[:, 2] / F32(2), b[:, 3] / F32(2)
    dx = np.stack([-hl, -hl, hl, hl], axis=1)  # (N, 4) local x offsets
    dz = np.stack([-hw, hw, hw, -hw], axis=1)  # (N, 4) local z offsets
    c, s = c[:, None], s[:, None]  # (N, 1) to broadcast over the 4 corners
    x = (c * dx + s * dz) + b[:, 0:1]
    z = (-s * dx + c * dz) + b[:, 1:2]
    return np.stack([x, z], axis=-1)  # (N, 4, 2)


def _points_in_quads(pts: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """Devkit ``point_in_quadrilateral`` for 4 points per pair: (P, 4, 2), (P, 4, 2) -> (P, 4) bool."""
    q0 = quads[:, 0:1, :]  # (P, 1, 2)
    ab = quads[:, 1:2, :] - q0  # (P, 1, 2)
    ad = quads[:, 3:4, :] - q0
    ap = pts - q0  # (P, 4, 2)
    abab = ab[..., 0] * ab[..., 0] + ab[..., 1] * ab[..., 1]  # (P, 1)
    abap = ab[..., 0] * ap[..., 0] + ab[..., 1] * ap[..., 1]  # (P, 4)
    adad = ad[..., 0] * ad[..., 0] + ad[..., 1] * ad[..., 1]
    adap = ad[..., 0] * ap[..., 0] + ad[..., 1] * ap[..., 1]
    return (abab >= abap) & (abap >= 0) & (adad >= adap) & (adap >= 0)


def _edge_crossings(c1: np.ndarray, c2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Devkit ``line_segment_intersection`` for all 4x4 edge pairs.

    Args:
        c1, c2: (P, 4, 2) float32 corners; edge ``i`` of a box runs from corner ``i`` to ``(i + 1) % 4``.

    Returns:
        ``(hit (P, 16) bool, point (P, 16, 2) float32)`` in the devkit's loop order (``i`` major).
    """
    nxt1, nxt2 = np.roll(c1, -1, axis=1), np.roll(c2, -1, axis=1)  # (P, 4, 2): corner (i + 1) % 4
    # Edge i of box 1 along axis 1, edge j of box 2 along axis 2: (P, 4, 1) and (P, 1, 4) components.
    a0, a1 = c1[:, :, None, 0], c1[:, :, None, 1]
    b0, b1 = nxt1[:, :, None, 0], nxt1[:, :, None, 1]
    k0, k1 = c2[:, None, :, 0], c2[:, None, :, 1]  # the devkit's C
    d0, d1 = nxt2[:, None, :, 0], nxt2[:, None, :, 1]
    ba0, ba1 = b0 - a0, b1 - a1
    da0, ca0 = d0 - a0, k0 - a0
    da1, ca1 = d1 - a1, k1 - a1
    acd = da1 * ca0 > ca1 * da0  # (P, 4, 4)
    bcd = (d1 - b1) * (k0 - b0) > (k1 - b1) * (d0 - b0)
    abc = ca1 * ba0 > ba1 * ca0
    abd = da1 * ba0 > ba1 * da0
    hit = (acd != bcd) & (abc != abd)
    dc0, dc1 = d0 - k0, d1 - k1
    abba = a0 * b1 - b0 * a1
    cddc = k0 * d1 - d0 * k1
    dh = ba1 * dc0 - ba0 * dc1
    dx = abba * dc0 - ba0 * cddc
    dy = abba * dc1 - ba1 * cddc
    with np.errstate(divide="ignore", invalid="ignore"):
        pt = np.stack([dx / dh, dy / dh], axis=-1)  # (P, 4, 4, 2)
    n = c1.shape[0]
    return hit.reshape(n, 16), pt.reshape(n, 16, 2)  # flatten (i, j) -> 4 * i + j


def _polygon_area(pts: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Devkit ``sort_vertex_in_convex_polygon`` + ``area`` over candidate vertices.

    Args:
        pts: (P, S, 2) float32 candidate vertices in the devkit's collection order.
        valid: (P, S) which candidates the devkit collected.

    Returns:
        (P,) float64 intersection areas.
    """
    n_pairs = pts.shape[0]
    num = valid.sum(axis=1)  # (P,)
    area = np.zeros(n_pairs, np.float64)
    if n_pairs == 0 or num.max() < 3:
        return area
    k = int(num.max())
    # Compact the collected vertices to the front, keeping their order (the devkit appends them in order).
    order = np.argsort(~valid, axis=1, kind="stable")[:, :k]  # (P, k)
    p = np.take_along_axis(pts, order[..., None], axis=1)  # (P, k, 2)
    live = np.arange(k)[None, :] < num[:, None]  # (P, k)
    # Centre: float32 running sum in collection order, then divided by the count.
    cx, cy = np.zeros(n_pairs, F32), np.zeros(n_pairs, F32)
    for i in range(k):
        cx = np.where(live[:, i], cx + p[:, i, 0], cx)
        cy = np.where(live[:, i], cy + p[:, i, 1], cy)
    cnt = np.maximum(num, 1).astype(F32)
    cx, cy = cx / cnt, cy / cnt
    v0 = p[..., 0] - cx[:, None]  # (P, k)
    v1 = p[..., 1] - cy[:, None]
    d = np.sqrt(v0 * v0 + v1 * v1)
    nz = d != 0
    with np.errstate(divide="ignore", invalid="ignore"):
        v0 = np.where(nz, v0 / d, v0)
        v1 = np.where(nz, v1 / d, v1)
    key = np.where(v1 < 0, F32(-2) - v0, v0)
    key = np.where(live, key, np.inf).astype(F32)
    srt = np.argsort(key, axis=1, kind="stable")  # the devkit's insertion sort is stable
    p = np.take_along_axis(p, srt[..., None], axis=1)  # (P, k, 2) sorted vertices
    a0, a1 = p[:, 0, 0], p[:, 0, 1]
    for i in range(k - 2):
        b0, b1 = p[:, i + 1, 0], p[:, i + 1, 1]
        c0, c1 = p[:, i + 2, 0], p[:, i + 2, 1]
        t = (a0 - c0) * (b1 - c1) - (a1 - c1) * (b0 - c0)  # float32 doubled triangle area
        area = np.where(i < num - 2, area + np.abs(t.astype(np.float64) / 2.0), area)
    return area


def intersection_area_pairs(gt5: np.ndarray, dt5: np.ndarray) -> np.ndarray:
    """Rotated-rectangle intersection area of aligned pairs, as the devkit's ``inter(gt, dt)``.

    Args:
        gt5, dt5: (P, 5) ``x, z, l, w, ry`` (float32 after casting); pair ``p`` is ``(gt5[p], dt5[p])``.

    Returns:
        (P,) float64 areas (the devkit's float64 accumulation of float32 triangle areas).
    """
    gt5 = np.asarray(gt5, dtype=F32).reshape(-1, 5)  # (P, 5)
    dt5 = np.asarray(dt5, dtype=F32).reshape(-1, 5)  # (P, 5)
    out = np.zeros(len(gt5), np.float64)
    near = np.flatnonzero(_maybe_overlapping(gt5, dt5))
    for start in range(0, len(near), _CHUNK):
        idx = near[start : start + _CHUNK]
        out[idx] = intersection_area_corners(footprint_corners_f32(gt5[idx]), footprint_corners_f32(dt5[idx]))
    return out


def intersection_area_corners(c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
    """:func:`intersection_area_pairs` from footprint corners already computed by :func:`footprint_corners_f32`.

    Args:
        c1, c2: (P, 4, 2) float32 corners of the ground truth (the devkit's ``pts1``, its query box) and of
            the detection of each pair.

    Returns:
        (P,) float64 areas.
    """
    out = np.zeros(len(c1), np.float64)
    for start in range(0, len(c1), _CHUNK):
        sl = slice(start, start + _CHUNK)
        a, b = c1[sl], c2[sl]
        n = len(a)
        in1 = _points_in_quads(a, b)  # (p, 4): corner i of box 1 inside box 2
        in2 = _points_in_quads(b, a)
        # Interleave as the devkit collects them: c1[0], c2[0], c1[1], c2[1], ...
        pip_pts = np.stack([a, b], axis=2).reshape(n, 8, 2)  # (p, 4, 2, 2) -> (p, 8, 2)
        pip_ok = np.stack([in1, in2], axis=2).reshape(n, 8)  # (p, 4, 2) -> (p, 8)
        hit, cross = _edge_crossings(a, b)
        pts = np.concatenate([pip_pts, cross], axis=1)  # (p, 24, 2)
        valid = np.concatenate([pip_ok, hit], axis=1)  # (p, 24)
        out[sl] = _polygon_area(pts, valid)
    return out


def _maybe_overlapping(gt5: np.ndarray, dt5: np.ndarray) -> np.ndarray:
    """(P,) bool: False only where the footprints' circumscribed circles are apart by a safe margin."""
    g, d = gt5.astype(np.float64), dt5.astype(np.float64)
    dist = np.hypot(g[:, 0] - d[:, 0], g[:, 1] - d[:, 1])
    reach = 0.5 * (np.hypot(g[:, 2], g[:, 3]) + np.hypot(d[:, 2], d[:, 3]))
    scale = np.abs(g[:, :2]).max(axis=1) + np.abs(d[:, :2]).max(axis=1) + reach
    return ~(dist > reach + 1e-3 + 1e-5 * scale) | ~np.isfinite(dist)


def bev_iou_pairs(gt5: np.ndarray, dt5: np.ndarray, inter: np.ndarray | None = None) -> np.ndarray:
    """BEV IoU of aligned pairs, as ``rotate_iou_eval(dt, gt, -1)`` (float32 result, returned as float64).

    Args:
        gt5, dt5: (P, 5) ``x, z, l, w, ry``.
        inter: (P,) the float64 intersection areas if already computed.

    Returns:
        (P,) float64 holding float32 values. A zero union (both footprints empty) gives 0; the devkit raises
        ``ZeroDivisionError`` there.
    """
    gt5 = np.asarray(gt5, dtype=F32).reshape(-1, 5)  # (P, 5)
    dt5 = np.asarray(dt5, dtype=F32).reshape(-1, 5)  # (P, 5)
    if inter is None:
        inter = intersection_area_pairs(gt5, dt5)
    area_sum = (gt5[:, 2] * gt5[:, 3] + dt5[:, 2] * dt5[:, 3]).astype(np.float64)  # float32 areas, summed
    union = area_sum - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where(union != 0, inter / np.where(union != 0, union, 1.0), 0.0)
    return iou.astype(F32).astype(np.float64)


def iou_3d_pairs(gt7: np.ndarray, dt7: np.ndarray, inter: np.ndarray) -> np.ndarray:
    """3-D IoU of aligned pairs, as the devkit's ``d3_box_overlap(dt, gt)``.

    Args:
        gt7, dt7: (P, 7) camera boxes in the devkit's layout ``x, y, z, l, h, w, ry`` (``y`` = bottom, the
            box spans ``[y - h, y]``), float64.
        inter: (P,) float64 BEV intersection areas of the same pairs.

    Returns:
        (P,) float64 holding float32 values.
    """
    r_inc = inter.astype(F32).astype(np.float64)  # the devkit stores the areas in a float32 matrix
    dy, dh = dt7[:, 1], dt7[:, 4]
    gy, gh = gt7[:, 1], gt7[:, 4]
    iw = np.minimum(dy, gy) - np.maximum(dy - dh, gy - gh)
    vol_dt = dt7[:, 3] * dt7[:, 4] * dt7[:, 5]
    vol_gt = gt7[:, 3] * gt7[:, 4] * gt7[:, 5]
    inc = iw * r_inc
    ua = (vol_dt + vol_gt) - inc
    ok = (r_inc > 0) & (iw > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        val = np.where(ok & (ua != 0), inc / np.where(ua != 0, ua, 1.0), 0.0)
    out = np.where(r_inc > 0, val, r_inc)
    return out.astype(F32).astype(np.float64)


def iou_2d_pairs(gt4: np.ndarray, dt4: np.ndarray, criterion: int = -1) -> np.ndarray:
    """Axis-aligned image-box overlap of aligned pairs in float64, as the devkit's ``image_box_overlap``.

    Args:
        gt4, dt4: (P, 4) ``x1, y1, x2, y2`` (the devkit's query boxes are the ground truth).
        criterion: -1 IoU; 0 intersection over the detection's area (DontCare test).

    Returns:
        (P,) float64.
    """
    q = np.asarray(gt4, dtype=np.float64).reshape(-1, 4)  # (P, 4)
    b = np.asarray(dt4, dtype=np.float64).reshape(-1, 4)  # (P, 4)
    iw = np.minimum(b[:, 2], q[:, 2]) - np.maximum(b[:, 0], q[:, 0])
    ih = np.minimum(b[:, 3], q[:, 3]) - np.maximum(b[:, 1], q[:, 1])
    b_area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    if criterion == -1:
        q_area = (q[:, 2] - q[:, 0]) * (q[:, 3] - q[:, 1])
        ua = (b_area + q_area) - iw * ih
    elif criterion == 0:
        ua = b_area
    else:
        raise ValueError(f"criterion must be -1 or 0, got {criterion}")
    ok = (iw > 0) & (ih > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ok, (iw * ih) / np.where(ok, ua, 1.0), 0.0)


# --- exact geometry (not the devkit's): the ``iou="exact"`` option ----------------------------------------
def footprint_corners_f64(boxes5: np.ndarray, origin: np.ndarray | None = None) -> np.ndarray:
    """BEV corners of ``(x, z, l, w, ry)`` footprints in float64, with the devkit's convention and corner order.

    ``x' = x + (cos(ry) * dx + sin(ry) * dz)``, ``z' = z + (-sin(ry) * dx + cos(ry) * dz)`` for the local offsets
    ``(dx, dz)`` = ``(-l/2,-w/2), (-l/2,+w/2), (+l/2,+w/2), (+l/2,-w/2)``.

    Args:
        boxes5: (N, 5) camera-frame ``x, z, l, w, rotation_y``.
        origin: (N, 2) subtracted from the centres first (keeps the coordinates small), or None.

    Returns:
        (N, 4, 2) float64 corners ``(x', z')``.
    """
    b = np.asarray(boxes5, dtype=np.float64).reshape(-1, 5)  # (N, 5)
    c, s = np.cos(b[:, 4])[:, None], np.sin(b[:, 4])[:, None]  # (N, 1)
    hl, hw = b[:, 2] / 2.0, b[:, 3] / 2.0
    dx = np.stack([-hl, -hl, hl, hl], axis=1)  # (N, 4)
    dz = np.stack([-hw, hw, hw, -hw], axis=1)
    cx, cz = b[:, 0:1], b[:, 1:2]
    if origin is not None:
        cx, cz = cx - origin[:, 0:1], cz - origin[:, 1:2]
    return np.stack([(c * dx + s * dz) + cx, (-s * dx + c * dz) + cz], axis=-1)  # (N, 4, 2)


def _shoelace(poly: np.ndarray, cnt: np.ndarray) -> np.ndarray:
    """Signed area (counter-clockwise positive) of polygons (P, M, 2) with ``cnt`` (P,) live vertices."""
    m = poly.shape[1]
    i = np.arange(m)[None, :]
    nxt = np.where(i + 1 < cnt[:, None], i + 1, 0)  # (P, M) next live vertex, wrapping to 0
    q = np.take_along_axis(poly, nxt[..., None], axis=1)
    term = poly[..., 0] * q[..., 1] - q[..., 0] * poly[..., 1]  # (P, M)
    return 0.5 * np.where(i < cnt[:, None], term, 0.0).sum(axis=1)


def _clip_half_plane(poly: np.ndarray, cnt: np.ndarray, a: np.ndarray, b: np.ndarray, sign: np.ndarray):
    """One Sutherland-Hodgman step: keep the part of each convex polygon on the inner side of line ``a -> b``.

    Args:
        poly: (P, M, 2) vertices, the first ``cnt`` (P,) of each row live.
        a, b: (P, 2) the clipping edge. sign: (P,) +1 when the clipping polygon is counter-clockwise, else -1
            (its inside is then on the right of its edges).

    Returns:
        ``(poly (P, M', 2), cnt (P,))``, M' the largest new vertex count.
    """
    n, m = poly.shape[:2]
    i = np.arange(m)[None, :]
    live = i < cnt[:, None]  # (P, M)
    ex, ez = (b - a)[:, 0:1], (b - a)[:, 1:2]  # (P, 1)
    d = sign[:, None] * (ex * (poly[..., 1] - a[:, 1:2]) - ez * (poly[..., 0] - a[:, 0:1]))  # (P, M)
    inside = live & (d >= 0)
    nxt = np.where(i + 1 < cnt[:, None], i + 1, 0)
    pn = np.take_along_axis(poly, nxt[..., None], axis=1)  # (P, M, 2) next vertex
    dn = np.take_along_axis(d, nxt, axis=1)
    crossing = live & (inside != np.take_along_axis(inside, nxt, axis=1))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(crossing, d / np.where(crossing, d - dn, 1.0), 0.0)  # d and dn differ in sign here
    q = poly + t[..., None] * (pn - poly)  # (P, M, 2) where the edge to the next vertex crosses the line
    # Each vertex emits itself if inside, then the crossing of its outgoing edge: order is kept.
    out = np.stack([poly, q], axis=2).reshape(n, 2 * m, 2)  # (P, M, 2, 2) -> (P, 2M, 2)
    ok = np.stack([inside, crossing], axis=2).reshape(n, 2 * m)  # (P, 2M)
    new_cnt = ok.sum(axis=1)
    k = max(int(new_cnt.max()) if n else 0, 1)
    order = np.argsort(~ok, axis=1, kind="stable")[:, :k]  # live ones first, in order
    return np.take_along_axis(out, order[..., None], axis=1), new_cnt


def exact_intersection_area_pairs(gt5: np.ndarray, dt5: np.ndarray) -> np.ndarray:
    """Exact (float64) intersection area of the rotated footprints of aligned pairs.

    The detection's rectangle is clipped by the four half-planes of the ground truth's (Sutherland-Hodgman on
    convex polygons), coordinates taken relative to the ground-truth centre; the area is the shoelace formula.
    Negative sizes (``DontCare``'s -1) are used as their absolute values.

    Args:
        gt5, dt5: (P, 5) ``x, z, l, w, ry``.

    Returns:
        (P,) float64 areas.
    """
    gt5 = np.array(gt5, dtype=np.float64).reshape(-1, 5)  # (P, 5)
    dt5 = np.array(dt5, dtype=np.float64).reshape(-1, 5)
    gt5[:, 2:4], dt5[:, 2:4] = np.abs(gt5[:, 2:4]), np.abs(dt5[:, 2:4])
    out = np.zeros(len(gt5), np.float64)
    for start in range(0, len(gt5), _CHUNK):
        sl = slice(start, start + _CHUNK)
        g, d = gt5[sl], dt5[sl]
        origin = g[:, :2]
        clip = footprint_corners_f64(g, origin)  # (p, 4, 2) the clipping rectangle
        poly = footprint_corners_f64(d, origin)  # (p, 4, 2) the clipped one
        n = len(g)
        sign = np.where(_shoelace(clip, np.full(n, 4)) >= 0, 1.0, -1.0)
        cnt = np.full(n, 4)
        for e in range(4):
            poly, cnt = _clip_half_plane(poly, cnt, clip[:, e], clip[:, (e + 1) % 4], sign)
        area = np.abs(_shoelace(poly, cnt))
        degenerate = (g[:, 2] * g[:, 3] == 0) | (d[:, 2] * d[:, 3] == 0)
        out[sl] = np.where(degenerate | (cnt < 3), 0.0, area)
    return out


def exact_bev_iou_pairs(gt5: np.ndarray, dt5: np.ndarray, inter: np.ndarray | None = None) -> np.ndarray:
    """Exact float64 BEV IoU ``inter / (area_gt + area_dt - inter)`` of aligned pairs (0 for an empty union).

    Args:
        gt5, dt5: (P, 5) ``x, z, l, w, ry``. inter: (P,) :func:`exact_intersection_area_pairs` if known.
    """
    gt5 = np.asarray(gt5, dtype=np.float64).reshape(-1, 5)  # (P, 5)
    dt5 = np.asarray(dt5, dtype=np.float64).reshape(-1, 5)
    if inter is None:
        inter = exact_intersection_area_pairs(gt5, dt5)
    union = np.abs(gt5[:, 2] * gt5[:, 3]) + np.abs(dt5[:, 2] * dt5[:, 3]) - inter
    ok = (inter > 0) & (union > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ok, inter / np.where(ok, union, 1.0), 0.0)


def exact_iou_3d_pairs(gt7: np.ndarray, dt7: np.ndarray, inter: np.ndarray | None = None) -> np.ndarray:
    """Exact float64 3-D IoU of aligned pairs: the exact BEV intersection times the devkit's vertical overlap
    ``min(y_gt, y_dt) - max(y_gt - h_gt, y_dt - h_dt)`` (boxes span ``[y - h, y]``), over the union volume.

    Args:
        gt7, dt7: (P, 7) camera boxes ``x, y, z, l, h, w, ry`` (the devkit's layout).
        inter: (P,) exact BEV intersection areas if known.
    """
    gt7 = np.asarray(gt7, dtype=np.float64).reshape(-1, 7)  # (P, 7)
    dt7 = np.asarray(dt7, dtype=np.float64).reshape(-1, 7)
    if inter is None:
        inter = exact_intersection_area_pairs(gt7[:, [0, 2, 3, 5, 6]], dt7[:, [0, 2, 3, 5, 6]])
    iw = np.minimum(gt7[:, 1], dt7[:, 1]) - np.maximum(gt7[:, 1] - gt7[:, 4], dt7[:, 1] - dt7[:, 4])
    inc = inter * iw
    vol_gt = np.abs(gt7[:, 3] * gt7[:, 4] * gt7[:, 5])
    vol_dt = np.abs(dt7[:, 3] * dt7[:, 4] * dt7[:, 5])
    union = vol_gt + vol_dt - inc
    ok = (inter > 0) & (iw > 0) & (union > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ok, inc / np.where(ok, union, 1.0), 0.0)


def exact_overlap_matrices(gt_cam: np.ndarray, dt_cam: np.ndarray) -> dict[str, np.ndarray]:
    """Exact BEV / 3-D IoU between the detections and the ground truth of one frame.

    Args:
        gt_cam, dt_cam: (G, 7), (D, 7) camera boxes ``x, y, z, l, h, w, ry``.

    Returns:
        ``{"bev_exact", "3d_exact"}`` -> (D, G) float64 matrices (rows detections, as :func:`overlap_matrices`).
    """
    gt_cam, dt_cam = np.asarray(gt_cam, np.float64).reshape(-1, 7), np.asarray(dt_cam, np.float64).reshape(-1, 7)
    n_gt, n_dt = len(gt_cam), len(dt_cam)
    di, gi = np.meshgrid(np.arange(n_dt), np.arange(n_gt), indexing="ij")  # (D, G) pair indices
    di, gi = di.reshape(-1), gi.reshape(-1)  # detection-major pairs
    g7, d7 = gt_cam[gi], dt_cam[di]
    g5, d5 = g7[:, [0, 2, 3, 5, 6]], d7[:, [0, 2, 3, 5, 6]]
    inter = exact_intersection_area_pairs(g5, d5)
    return {
        mn.METRIC_BEV_EXACT: exact_bev_iou_pairs(g5, d5, inter).reshape(n_dt, n_gt),
        mn.METRIC_3D_EXACT: exact_iou_3d_pairs(g7, d7, inter).reshape(n_dt, n_gt),
    }


def overlap_matrices(
    gt_cam: np.ndarray, dt_cam: np.ndarray, gt_bbox: np.ndarray, dt_bbox: np.ndarray, legacy_103: bool = False
) -> dict[str, np.ndarray]:
    """All devkit overlaps between the detections and the ground truth of one frame.

    Args:
        gt_cam, dt_cam: (G, 7), (D, 7) camera boxes ``x, y, z, l, h, w, ry`` (devkit layout).
        gt_bbox, dt_bbox: (G, 4), (D, 4) image boxes.
        legacy_103: add the vod-tudelft 1.0.3 wheel's ``+0.01`` to the detections' ``rotation_y`` and image box.

    Returns:
        ``{"bev", "3d", "2d"}`` -> (D, G) float64 matrices, oriented as the devkit's ``overlaps[j_det, i_gt]``.
    """
    gt_cam, dt_cam = np.asarray(gt_cam, np.float64), np.asarray(dt_cam, np.float64)
    n_gt, n_dt = len(gt_cam), len(dt_cam)
    di, gi = np.meshgrid(np.arange(n_dt), np.arange(n_gt), indexing="ij")  # (D, G) pair indices
    di, gi = di.reshape(-1), gi.reshape(-1)  # flatten to P = D * G pairs, detection-major
    g7, d7 = gt_cam[gi], detection_boxes_for_iou(dt_cam, legacy_103)[di]
    g5, d5 = g7[:, [0, 2, 3, 5, 6]], d7[:, [0, 2, 3, 5, 6]]  # x, z, l, w, ry
    inter = intersection_area_pairs(g5, d5)
    dt_b = np.asarray(dt_bbox, np.float64) + (0.01 if legacy_103 else 0.0)
    return {  # pairs are detection-major: (D * G,) -> (D, G)
        mn.METRIC_BEV: bev_iou_pairs(g5, d5, inter).reshape(n_dt, n_gt),
        mn.METRIC_3D: iou_3d_pairs(g7, d7, inter).reshape(n_dt, n_gt),
        mn.METRIC_2D: iou_2d_pairs(np.asarray(gt_bbox, np.float64)[gi], dt_b[di]).reshape(n_dt, n_gt),
    }


def detection_boxes_for_iou(dt_cam: np.ndarray, legacy_103: bool) -> np.ndarray:
    """(D, 7) detection camera boxes as the IoU sees them (legacy: ``rotation_y + 0.01`` in float64)."""
    if not legacy_103:
        return dt_cam
    out = np.array(dt_cam, dtype=np.float64, copy=True)
    out[:, 6] = out[:, 6] + 0.01
    return out
