"""The devkit's float32 rotated IoU, 3-D IoU and 2-D IoU, bit for bit (goldens from the devkit itself); the
exact float64 rotated IoU of ``iou="exact"`` against hand-computed areas and an exact rational oracle."""

from __future__ import annotations

import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from lxl.eval import iou

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def pairs():
    return np.load(DATA / "iou_pairs.npz")


def test_overlaps_equal_the_devkit_bit_for_bit(pairs):
    m = iou.overlap_matrices(pairs["gt"], pairs["dt"], pairs["gt_bbox"], pairs["dt_bbox"])
    assert iou.EXACT_TRIG, "C cosf/sinf not loadable: the rotated IoU is then only ~99% bit-exact"
    for key, ref in (("bev", "bev"), ("3d", "d3"), ("2d", "d2")):
        want = pairs[ref].astype(np.float64)
        assert m[key].shape == want.shape == (60, 40)
        np.testing.assert_array_equal(m[key], want, err_msg=key)
    assert (pairs["bev"] > 0).sum() > 40  # the fixture has real overlaps, not just zeros


def test_identical_rotated_boxes_reproduce_the_float32_quirk(pairs):
    """Two bit-identical rotated boxes get an IoU of 0 or 1/3 from the devkit (float32 corners fall just
    outside each other); axis-aligned ones about 1, even slightly above. We reproduce both."""
    gt, dt = pairs["gt"], pairs["dt"]
    m = iou.overlap_matrices(gt, dt, pairs["gt_bbox"], pairs["dt_bbox"])
    same = [(j, i) for j in range(len(dt)) for i in range(len(gt)) if np.array_equal(dt[j], gt[i])]
    assert len(same) >= 10
    rotated = [m["bev"][j, i] for j, i in same if gt[i, 6] != 0]
    aligned = [m["bev"][j, i] for j, i in same if gt[i, 6] == 0]
    assert rotated and all(v < 0.5 for v in rotated)  # the quirk: a copied box is not a match
    assert aligned and all(abs(v - 1) < 1e-5 for v in aligned) and max(aligned) > 1.0


def box(x=0.0, z=10.0, l=4.0, w=2.0, ry=0.0, y=1.5, h=1.5):
    """Devkit camera box ``x, y, z, l, h, w, ry``."""
    return np.array([x, y, z, l, h, w, ry])


@pytest.mark.parametrize(
    "shift, l, want",
    [(1.0, 3.0, 0.5), (3.0, 5.0, 0.25), (2.0, 4.0, 1.0 / 3.0), (0.0, 4.0, 1.0), (10.0, 4.0, 0.0)],
)
def test_axis_aligned_shift_gives_the_exact_ratio(shift, l, want):
    g, d = box(l=l, w=1.0), box(x=shift, l=l, w=1.0)
    m = iou.overlap_matrices(g[None], d[None], np.zeros((1, 4)), np.zeros((1, 4)))
    assert m["bev"][0, 0] == np.float32(want)
    assert m["3d"][0, 0] == np.float32(want)  # same heights and bottoms: 3-D equals BEV


def test_3d_iou_uses_the_bottom_centre_and_height():
    g = box(y=2.0, h=2.0)  # spans y in [0, 2]
    d = box(y=3.0, h=2.0)  # spans [1, 3]: half the height overlaps
    m = iou.overlap_matrices(g[None], d[None], np.zeros((1, 4)), np.zeros((1, 4)))
    assert m["bev"][0, 0] == 1.0
    assert m["3d"][0, 0] == np.float32(1.0 / 3.0)  # inter 8*1, union 16+16-8
    far = iou.overlap_matrices(g[None], box(y=5.0, h=2.0)[None], np.zeros((1, 4)), np.zeros((1, 4)))
    assert far["3d"][0, 0] == 0.0


def test_2d_iou_is_float64_and_legacy_shifts_the_detection():
    gt = np.array([[0.0, 0.0, 10.0, 10.0]])
    dt = np.array([[5.0, 0.0, 15.0, 10.0]])
    g7 = box()[None]
    head = iou.overlap_matrices(g7, g7, gt, dt)["2d"][0, 0]
    assert head == 50.0 / 150.0
    legacy = iou.overlap_matrices(g7, g7, gt, dt, legacy_103=True)["2d"][0, 0]
    b = dt[0] + 0.01
    iw, ih = 10.0 - b[0], 10.0 - b[1]
    assert legacy == iw * ih / ((b[2] - b[0]) * (b[3] - b[1]) + 100.0 - iw * ih)


def test_legacy_adds_001_to_the_detection_rotation():
    g = box(l=4.0, w=2.0, ry=0.0)
    d = box(x=0.3, l=4.0, w=2.0, ry=0.0)
    head = iou.overlap_matrices(g[None], d[None], np.zeros((1, 4)), np.zeros((1, 4)))["bev"][0, 0]
    legacy = iou.overlap_matrices(g[None], d[None], np.zeros((1, 4)), np.zeros((1, 4)), legacy_103=True)
    rot = iou.overlap_matrices(g[None], box(x=0.3, ry=0.01)[None], np.zeros((1, 4)), np.zeros((1, 4)))
    assert legacy["bev"][0, 0] == rot["bev"][0, 0] != head


def test_zero_area_boxes_give_zero_not_a_division_error():
    g = box(l=0.0, w=0.0)
    m = iou.overlap_matrices(g[None], g[None], np.zeros((1, 4)), np.zeros((1, 4)))
    assert m["bev"][0, 0] == 0.0


def test_cos_sin_match_c_float32():
    a = np.linspace(-7, 7, 1001, dtype=np.float32)
    c, s = iou.cos_sin_f32(a)
    assert c.dtype == np.float32 and s.dtype == np.float32
    np.testing.assert_allclose(c, np.cos(a.astype(np.float64)), atol=1e-7)
    np.testing.assert_allclose(s, np.sin(a.astype(np.float64)), atol=1e-7)


# --- the exact rotated IoU (iou="exact"), against hand-computed areas and an exact rational oracle -------------
def _corners_exact(b5) -> list[tuple[Fraction, Fraction]]:
    """The 4 footprint corners of ``(x, z, l, w, ry)`` with the devkit's convention, as exact fractions of the
    float64 values (the only rounding is in these corners)."""
    x, z, l, w, ry = (float(v) for v in b5)
    c, s = math.cos(ry), math.sin(ry)
    out = []
    for dx, dz in ((-l / 2, -w / 2), (-l / 2, w / 2), (l / 2, w / 2), (l / 2, -w / 2)):
        out.append((Fraction(x + (c * dx + s * dz)), Fraction(z + (-s * dx + c * dz))))
    return out


def _cross(o, a, b) -> Fraction:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _inside(p, quad) -> bool:
    """p in the closed convex quadrilateral (either orientation)."""
    signs = [_cross(quad[i], quad[(i + 1) % 4], p) for i in range(4)]
    return all(v >= 0 for v in signs) or all(v <= 0 for v in signs)


def _segment_points(a, b, c, d):
    """Crossing point(s) of segments ab and cd (non-parallel ones only: collinear overlaps end at corners that
    the inside tests already collect)."""
    den = (b[0] - a[0]) * (d[1] - c[1]) - (b[1] - a[1]) * (d[0] - c[0])
    if den == 0:
        return []
    t = ((c[0] - a[0]) * (d[1] - c[1]) - (c[1] - a[1]) * (d[0] - c[0])) / den
    u = ((c[0] - a[0]) * (b[1] - a[1]) - (c[1] - a[1]) * (b[0] - a[0])) / den
    if 0 <= t <= 1 and 0 <= u <= 1:
        return [(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))]
    return []


def oracle_intersection_area(b1, b2) -> float:
    """Exact area of the intersection of two rectangles' footprints: the convex hull (monotone chain) of the
    corners inside the other rectangle and of the edge crossings, in rational arithmetic."""
    p, q = _corners_exact(b1), _corners_exact(b2)
    pts = {v for v in p if _inside(v, q)} | {v for v in q if _inside(v, p)}
    for i in range(4):
        for j in range(4):
            pts.update(_segment_points(p[i], p[(i + 1) % 4], q[j], q[(j + 1) % 4]))
    pts = sorted(pts)
    if len(pts) < 3:
        return 0.0
    lower, upper = [], []
    for v in pts:
        while len(lower) >= 2 and _cross(lower[-2], lower[-1], v) <= 0:
            lower.pop()
        lower.append(v)
    for v in reversed(pts):
        while len(upper) >= 2 and _cross(upper[-2], upper[-1], v) <= 0:
            upper.pop()
        upper.append(v)
    hull = lower[:-1] + upper[:-1]
    area = sum(hull[i][0] * hull[(i + 1) % len(hull)][1] - hull[(i + 1) % len(hull)][0] * hull[i][1]
               for i in range(len(hull)))
    return float(abs(area) / 2)


def test_exact_intersection_equals_a_rational_oracle():
    rng = np.random.default_rng(11)
    g = np.column_stack([rng.uniform(-20, 20, 400), rng.uniform(2, 60, 400), rng.uniform(0.3, 6, 400),
                         rng.uniform(0.3, 3, 400), rng.uniform(-math.pi, math.pi, 400)])
    d = g + rng.normal(0, 1, (400, 5)) * np.array([0.8, 0.8, 0.5, 0.3, 0.5])
    d[:, 2:4] = np.abs(d[:, 2:4]) + 0.05
    d[:40] = g[:40]  # identical boxes (the devkit's float32 quirk)
    d[40:60, 4] = g[40:60, 4] + math.pi / 2  # same centre, turned a quarter
    d[60:80, :2] = g[60:80, :2]  # same centre, other size and angle
    d[80:100, 2:4] = g[80:100, 2:4] * 0.3  # nested: a small box at the same place
    d[80:100, :2] = g[80:100, :2]
    got = iou.exact_intersection_area_pairs(g, d)
    want = np.array([oracle_intersection_area(a, b) for a, b in zip(g, d)])
    assert (want > 0).sum() > 250 and (want == 0).sum() > 10  # overlapping and disjoint pairs
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got[:40], g[:40, 2] * g[:40, 3], rtol=1e-12)  # identical: the full area


@pytest.mark.parametrize("ry", [0.0, 0.3, -1.2, math.pi / 4, 2.9])
def test_exact_iou_of_hand_computed_rotated_rectangles(ry):
    def b5(x=0.0, z=10.0, l=4.0, w=2.0, r=ry):
        return np.array([[x, z, l, w, r]])

    # two unit squares, one turned 45 degrees about the same centre: a regular octagon, area 2(sqrt(2) - 1)
    oct_area = 2 * (math.sqrt(2) - 1)
    a = iou.exact_intersection_area_pairs(b5(l=1.0, w=1.0), b5(l=1.0, w=1.0, r=ry + math.pi / 4))
    assert a[0] == pytest.approx(oct_area, abs=1e-12)
    assert iou.exact_bev_iou_pairs(b5(l=1.0, w=1.0), b5(l=1.0, w=1.0, r=ry + math.pi / 4))[0] == pytest.approx(
        oct_area / (2 - oct_area), abs=1e-12)
    # the same box moved by s along its own length: overlap (l - s) * w, IoU (l - s) / (l + s)
    for s in (0.5, 1.0, 3.0):
        moved = b5(x=s * math.cos(ry), z=10.0 - s * math.sin(ry))  # the devkit's heading is (cos, -sin)
        assert iou.exact_bev_iou_pairs(b5(), moved)[0] == pytest.approx((4 - s) / (4 + s), abs=1e-12)
    # identical: exactly-1 up to rounding; nested: the small area; apart: 0
    assert iou.exact_bev_iou_pairs(b5(), b5())[0] == pytest.approx(1.0, abs=1e-13)
    assert iou.exact_intersection_area_pairs(b5(), b5(l=1.0, w=0.5, r=ry + 0.4))[0] == pytest.approx(0.5, abs=1e-12)
    assert iou.exact_bev_iou_pairs(b5(), b5(x=6.0))[0] == 0.0
    # 3-D: same footprint, the detection half a height higher: 1 / 3 (inter 0.5 v, union 1.5 v)
    g7 = np.array([[0.0, 2.0, 10.0, 4.0, 2.0, 2.0, ry]])  # x, y (bottom), z, l, h, w, ry: spans y in [0, 2]
    d7 = g7.copy()
    d7[0, 1] = 3.0
    assert iou.exact_iou_3d_pairs(g7, d7)[0] == pytest.approx(1 / 3, abs=1e-12)
    d7[0, 1] = 5.0
    assert iou.exact_iou_3d_pairs(g7, d7)[0] == 0.0


def test_exact_iou_fixes_the_identical_box_quirk(pairs):
    gt, dt = pairs["gt"], pairs["dt"]
    official = iou.overlap_matrices(gt, dt, pairs["gt_bbox"], pairs["dt_bbox"])
    exact = iou.exact_overlap_matrices(gt, dt)
    assert exact["bev_exact"].shape == exact["3d_exact"].shape == (60, 40)
    same = [(j, i) for j in range(len(dt)) for i in range(len(gt)) if np.array_equal(dt[j], gt[i])]
    assert same and all(official["bev"][j, i] < 0.5 for j, i in same if gt[i, 6] != 0)
    for j, i in same:
        assert exact["bev_exact"][j, i] == pytest.approx(1.0, abs=1e-12)
        assert exact["3d_exact"][j, i] == pytest.approx(1.0, abs=1e-12)
    # elsewhere the two agree to float32 precision (the official value rounds float32 corners)
    other = np.ones_like(official["bev"], bool)
    for j, i in same:
        other[j, i] = False
    np.testing.assert_allclose(exact["bev_exact"][other], official["bev"][other], atol=5e-3)
    assert (exact["bev_exact"][other] > 0).sum() > 30


def test_exact_iou_of_dontcare_sized_boxes_is_finite():
    dc = np.array([[-1000.0, -1000.0, -1.0, -1.0, -10.0]])  # x, z, l, w, ry of a standard DontCare line
    assert iou.exact_intersection_area_pairs(dc, dc)[0] == pytest.approx(1.0)
    assert iou.exact_bev_iou_pairs(dc, np.array([[0.0, 10.0, 4.0, 2.0, 0.0]]))[0] == 0.0
