"""The devkit's float32 rotated IoU, 3-D IoU and 2-D IoU, bit for bit (goldens from the devkit itself)."""

from __future__ import annotations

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
