"""Hand-built cases pinning every VoD rule (expected numbers derived by hand from the devkit's semantics).

Most cases repeat one frame pattern over 41 frames: with at least 41 valid objects all found, the devkit
picks 41 thresholds and a perfect detector scores exactly 100 (R11 and R40).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lxl.errors import DataFormatError
from lxl.eval import MissingPredictionsWarning, evaluate_labels

AREA, ROI = "entire_area", "roi"


def s(i: int, base: float = 0.5) -> float:
    """A distinct score per frame."""
    return base + i / 1000


# --- AP formulas and the low-count quirk -----------------------------------------------------------------------
def test_perfect_detector_on_41_objects_scores_100(lab):
    pattern = lambda i: ([g := lab.obj()], [lab.det(g, s(i))])  # noqa: E731
    r11, _ = lab.run(pattern)
    r40, _ = lab.run(pattern, recall_points=40)
    tj4d, _ = lab.run(pattern, recall_points="tj4d")
    for region in (AREA, ROI):
        assert r11[region]["Car_3d"] == r11[region]["Car_bev"] == 100.0
        assert r40[region]["Car_3d"] == 100.0
        assert tj4d[region]["Car_3d"] == 41 / 40 * 100  # the released TJ4D formula exceeds 100
    assert r11[AREA]["mAP_3d"] == (100.0 + 0.0 + 0.0) / 3  # no Pedestrian / Cyclist ground truth: AP 0
    assert r11["meta"]["ap_formula"] == "11" and r40["meta"]["ap_formula"] == "40"


def test_perfect_detector_on_40_objects_is_not_100(lab):
    """40 objects give 40 thresholds: the 41st precision sample stays 0 (devkit behaviour)."""
    pattern = lambda i: ([g := lab.obj()], [lab.det(g, s(i))])  # noqa: E731
    r11, curves = lab.run(pattern, n=40)
    r40, _ = lab.run(pattern, n=40, recall_points=40)
    tj4d, _ = lab.run(pattern, n=40, recall_points="tj4d")
    assert len(curves[(AREA, "Car", "3d")].thresholds) == 40
    assert r11[AREA]["Car_3d"] == 10 / 11 * 100
    assert r40[AREA]["Car_3d"] == 39 / 40 * 100
    assert tj4d[AREA]["Car_3d"] == 40 / 40 * 100


def test_a_class_with_a_single_object_gives_r11_9_09_and_r40_0(lab):
    pattern = lambda i: ([g := lab.obj("Cyclist", hwl=(1.7, 0.7, 1.8))], [lab.det(g, 0.8)])  # noqa: E731
    r11, curves = lab.run(pattern, n=1)
    r40, _ = lab.run(pattern, n=1, recall_points=40)
    assert curves[(AREA, "Cyclist", "3d")].precision.tolist() == [1.0] + [0.0] * 40
    assert r11[AREA]["Cyclist_3d"] == 1.0 / 11 * 100  # 9.0909...
    assert f"{r11[AREA]['Cyclist_3d']:.2f}" == "9.09"
    assert r40[AREA]["Cyclist_3d"] == 0.0


def test_bit_identical_rotated_copy_is_a_miss_as_in_the_devkit(lab):
    """The devkit's float32 intersection of a box with its exact copy is ~0 when rotated."""
    rotated = lambda i: ([g := lab.obj(ry=0.7)], [lab.det(g, s(i))])  # noqa: E731
    nudged = lambda i: ([g := lab.obj(ry=0.7)], [lab.det(g, s(i), ry=0.7001)])  # noqa: E731
    assert lab.run(rotated)[0][AREA]["Car_3d"] == 0.0
    assert lab.run(nudged)[0][AREA]["Car_3d"] == 100.0


# --- 2-D height rules ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("height, n_valid", [(40.0, 41), (40.01, 82)])
def test_ground_truth_40_px_or_less_is_ignored(lab, height, n_valid):
    def pattern(i):
        a = lab.obj()
        small = lab.obj(x=6.0, bbox=(100.0, 100.0, 200.0, 100.0 + height))
        return [a, small], [lab.det(a, s(i)), lab.det(small, 0.9, bbox=lab.TALL)]

    res, curves = lab.run(pattern)
    assert res["meta"]["num_valid_gt"][AREA]["Car"] == n_valid
    # Ignored: the detection on it is neither TP nor FP. Valid: it is a TP (all found either way).
    assert res[AREA]["Car_3d"] == 100.0
    assert curves[(AREA, "Car", "3d")].recall[0] == 1.0


def test_undetected_small_ground_truth_only_counts_when_above_40_px(lab):
    def pattern(h):
        return lambda i: ([a := lab.obj(), lab.obj(x=6.0, bbox=(0.0, 0.0, 50.0, h))], [lab.det(a, s(i))])

    ignored, _ = lab.run(pattern(40.0))
    counted, curves = lab.run(pattern(40.01))
    assert ignored[AREA]["Car_3d"] == 100.0
    assert curves[(AREA, "Car", "3d")].recall.max() == 0.5
    assert counted[AREA]["Car_3d"] < 60.0


@pytest.mark.parametrize("height, fp", [(39.99, False), (40.0, True)])
def test_detection_below_40_px_is_ignored(lab, height, fp):
    def pattern(i):
        a = lab.obj()
        stray = lab.obj(x=8.0, bbox=(0.0, 0.0, 50.0, height), score=0.99)  # no ground truth here
        return [a], [lab.det(a, s(i)), stray]

    res, curves = lab.run(pattern)
    if fp:  # at the lowest threshold 41 TP and 41 high-scoring FP: the monotone curve is 0.5 throughout
        assert curves[(AREA, "Car", "3d")].precision[:41].tolist() == [0.5] * 41
        assert res[AREA]["Car_3d"] == 50.0
    else:
        assert res[AREA]["Car_3d"] == 100.0


def test_small_detection_of_another_class_absorbs_a_ground_truth(lab):
    """Height test first: a < 40 px Pedestrian detection is *ignored* for Car, so it may take a Car."""

    def pattern(ped_height):
        def p(i):
            a, b = lab.obj(), lab.obj(x=6.0)
            ped = lab.det(b, 0.99, name="Pedestrian", bbox=(0.0, 0.0, 50.0, ped_height))
            return [a, b], [lab.det(a, s(i)), ped]

        return p

    small, c_small = lab.run(pattern(30.0))
    tall, c_tall = lab.run(pattern(100.0))
    assert c_small[(AREA, "Car", "3d")].recall[0] == 1.0  # b absorbed: neither TP nor FN
    assert c_tall[(AREA, "Car", "3d")].recall[0] == 0.5  # a tall Pedestrian box is no Car: b is a FN
    assert small[AREA]["Car_3d"] == tall[AREA]["Car_3d"]  # FN do not enter AP, only the thresholds
    assert small["meta"]["num_valid_gt"][AREA]["Car"] == tall["meta"]["num_valid_gt"][AREA]["Car"] == 82


def test_tall_detection_of_another_class_over_a_small_ground_truth_is_its_own_class_fp(lab):
    def pattern(i):
        p = lab.obj("Pedestrian", hwl=(1.7, 0.6, 0.7))
        small_car = lab.obj(x=6.0, bbox=(0.0, 0.0, 50.0, 30.0))
        return [p, small_car], [lab.det(p, s(i)), lab.det(small_car, 0.99, name="Pedestrian", bbox=lab.TALL)]

    res, curves = lab.run(pattern)
    assert res["meta"]["num_valid_gt"][AREA]["Car"] == 0
    assert curves[(AREA, "Pedestrian", "3d")].precision[0] == 0.5
    assert res[AREA]["Pedestrian_3d"] == 50.0


def test_height_is_signed_for_ground_truth_and_absolute_for_detections(lab):
    flipped = (100.0, 200.0, 200.0, 100.0)  # y1 > y2
    res, _ = lab.run(lambda i: ([a := lab.obj(bbox=flipped)], [lab.det(a, s(i))]))
    assert res["meta"]["num_valid_gt"][AREA]["Car"] == 0  # y2 - y1 = -100 <= 40
    res, _ = lab.run(lambda i: ([a := lab.obj()], [lab.det(a, s(i), bbox=flipped)]))
    assert res[AREA]["Car_3d"] == 100.0  # |y2 - y1| = 100


# --- driving corridor ----------------------------------------------------------------------------------------------
def test_corridor_bounds_are_strict_and_have_no_near_limit(lab):
    places = [(4.0, 10.0, True), (4.0001, 12.0, False), (-4.0, 14.0, True), (-4.0001, 16.0, False),
              (0.0, 25.0, True), (0.0, 25.0001, False), (0.0, 0.5, True)]
    gts = [lab.obj(x=x, z=z) for x, z, _ in places]
    res, _ = lab.run(lambda i: (gts, [lab.det(g, s(i)) for g in gts]), n=1)
    assert res["meta"]["num_valid_gt"][ROI]["Car"] == sum(inside for *_, inside in places) == 4
    assert res["meta"]["num_valid_gt"][AREA]["Car"] == 7


def test_objects_outside_the_corridor_are_ignored_not_removed(lab):
    def pattern(i):
        a, b = lab.obj(), lab.obj(x=6.0)
        return [a, b], [lab.det(a, s(i)), lab.det(b, 0.9)]

    res, _ = lab.run(pattern)
    assert res["meta"]["num_valid_gt"][ROI]["Car"] == 41
    assert res[ROI]["Car_3d"] == 100.0  # b's detection is matched to an ignored object: not a FP
    assert res[AREA]["Car_3d"] == 100.0


def test_detection_outside_the_corridor_is_never_a_fp_there(lab):
    def pattern(i):
        a = lab.obj()
        return [a], [lab.det(a, s(i)), lab.obj(x=-6.0, score=0.95)]

    res, _ = lab.run(pattern)
    assert res[ROI]["Car_3d"] == 100.0
    assert res[AREA]["Car_3d"] < 60.0


def test_objects_straddling_the_corridor(lab):
    def inside_gt_outside_det(i):
        a, b = lab.obj(), lab.obj(x=3.9, z=15.0)
        return [a, b], [lab.det(a, s(i)), lab.det(b, 0.99, x=4.1)]

    res, curves = lab.run(inside_gt_outside_det)
    assert res["meta"]["num_valid_gt"][ROI]["Car"] == 82
    assert curves[(ROI, "Car", "3d")].recall[0] == 1.0  # b taken by an ignored detection: not a FN
    assert len(curves[(ROI, "Car", "3d")].thresholds) < 41  # ... but b still counts in the thresholds
    assert curves[(AREA, "Car", "3d")].recall[0] == 1.0

    def outside_gt_inside_det(i):
        a, b = lab.obj(), lab.obj(x=4.1, z=15.0)
        return [a, b], [lab.det(a, s(i)), lab.det(b, 0.99, x=3.9)]

    res, _ = lab.run(outside_gt_inside_det)
    assert res["meta"]["num_valid_gt"][ROI]["Car"] == 41
    assert res[ROI]["Car_3d"] == 100.0  # the inside detection matched an ignored object: not a FP


# --- classes ---------------------------------------------------------------------------------------------------------
def test_no_class_merging(lab):
    def pattern(other):
        def p(i):
            c = lab.obj("Cyclist", hwl=(1.7, 0.7, 1.8))
            o = lab.obj(other, x=6.0, hwl=(1.7, 0.7, 1.8))
            return [c, o], [lab.det(c, s(i)), lab.det(o, 0.9, name="Cyclist")]

        return p

    for other in ("rider", "bicycle", "moped_scooter"):
        res, _ = lab.run(pattern(other))
        assert res[AREA]["Cyclist_3d"] == 50.0, other  # the Cyclist box on it is a FP
    res, _ = lab.run(lambda i: ([a := lab.obj(), t := lab.obj("truck", x=6.0)], [lab.det(a, s(i)),
                                                                               lab.det(t, 0.9, name="Car")]))
    assert res[AREA]["Car_3d"] == 50.0


@pytest.mark.parametrize("cls, other", [("Car", "Van"), ("Pedestrian", "Person_sitting")])
def test_devkit_neighbour_names_are_ignored_not_merged(lab, cls, other):
    def pattern(i):
        a, n = lab.obj(cls), lab.obj(other, x=6.0)
        return [a, n], [lab.det(a, s(i)), lab.det(n, 0.9, name=cls)]

    res, _ = lab.run(pattern)
    assert res["meta"]["num_valid_gt"][AREA][cls] == 41  # not merged
    assert res[AREA][f"{cls}_3d"] == 100.0  # the detection on it is not a FP


def test_names_are_case_insensitive(lab):
    res, _ = lab.run(lambda i: ([a := lab.obj("car")], [lab.det(a, s(i), name="CAR")]))
    assert res[AREA]["Car_3d"] == 100.0


# --- matching --------------------------------------------------------------------------------------------------------
def test_pass_one_takes_the_highest_score(lab):
    """Thresholds come from the best-scoring match, so a better-overlapping low-score duplicate never counts."""
    res, curves = lab.run(lambda i: ([g := lab.obj()], [lab.det(g, s(i, 0.9), x=0.4), lab.det(g, 0.3)]))
    assert curves[(AREA, "Car", "3d")].thresholds.min() > 0.3
    assert res[AREA]["Car_3d"] == 100.0


def test_pass_one_lets_an_ignored_detection_take_the_object(lab):
    """A higher-scoring ignored (< 40 px) detection takes the object in pass 1: no TP score, AP 0."""
    res, curves = lab.run(lambda i: ([g := lab.obj()], [lab.det(g, s(i), x=0.4),
                                                        lab.det(g, 0.9, bbox=(0.0, 0.0, 50.0, 30.0))]))
    assert len(curves[(AREA, "Car", "3d")].thresholds) == 0
    assert res[AREA]["Car_3d"] == 0.0


def test_pass_two_prefers_a_valid_detection_over_a_better_ignored_one(lab):
    def pattern(i):
        g = lab.obj()
        valid = lab.det(g, s(i, 0.6), x=0.4)  # IoU 0.82
        ignored = lab.det(g, s(i, 0.6) - 0.0001, bbox=(0.0, 0.0, 50.0, 30.0))  # IoU 1, < 40 px
        return [g], [valid, ignored]

    res, _ = lab.run(pattern)
    assert res[AREA]["Car_3d"] == 100.0


def test_pass_two_takes_the_largest_overlap(lab):
    """g overlaps A by 0.90 and B by 0.60; h overlaps only A (0.67). Pass 2 gives g the better-overlapping
    A (not the higher-scoring B), so h is missed and B is a FP; by score, both would have been found."""

    def pattern(i):
        g, h = lab.obj(), lab.obj(x=1.0)
        return [g, h], [lab.det(g, s(i), x=0.2), lab.det(g, s(i, 0.9), x=-1.0)]

    res, curves = lab.run(pattern)
    c = curves[(AREA, "Car", "3d")]
    assert c.precision[len(c.thresholds) - 1] == 0.5  # lowest threshold: 41 TP (g-A), 41 FP (B)
    assert res[AREA]["Car_3d"] < 100.0


@pytest.mark.parametrize("cls, hwl, shift, thr", [("Car", (1.5, 1.0, 3.0), 1.0, 0.5),
                                                   ("Pedestrian", (1.5, 1.0, 5.0), 3.0, 0.25),
                                                   ("Cyclist", (1.5, 1.0, 5.0), 3.0, 0.25)])
def test_iou_thresholds_are_strict(lab, cls, hwl, shift, thr):
    """Boxes whose float32 IoU is exactly the class threshold do not match; a hair closer they do."""
    at, _ = lab.run(lambda i: ([g := lab.obj(cls, hwl=hwl)], [lab.det(g, s(i), x=shift)]))
    above, _ = lab.run(lambda i: ([g := lab.obj(cls, hwl=hwl)], [lab.det(g, s(i), x=shift - 0.01)]))
    assert at[AREA][f"{cls}_3d"] == at[AREA][f"{cls}_bev"] == 0.0
    assert above[AREA][f"{cls}_3d"] == above[AREA][f"{cls}_bev"] == 100.0
    assert at["meta"]["iou_thresholds"]["3d"][cls] == thr
    # Both passes are strict: an at-threshold box among good matches is a FP (and its object a FN).
    mixed, c = lab.run(lambda i: ([g := lab.obj(cls, hwl=hwl)], [lab.det(g, s(i) if i else 0.99,
                                                                          x=shift if i == 0 else 0.0)]), n=42)
    assert c[(AREA, cls, "3d")].precision[0] == 41 / 42


def test_aos_uses_alpha(lab):
    same, _ = lab.run(lambda i: ([g := lab.obj(alpha=0.3)], [lab.det(g, s(i))]), with_2d=True)
    flipped, _ = lab.run(lambda i: ([g := lab.obj(alpha=0.3)], [lab.det(g, s(i), alpha=0.3 + math.pi)]),
                         with_2d=True)
    assert same[AREA]["Car_2d"] == same[AREA]["Car_aos"] == 100.0
    assert flipped[AREA]["Car_2d"] == 100.0 and flipped[AREA]["Car_aos"] < 1e-12


def test_dontcare_forgives_2d_false_positives_only(lab):
    dc = lab.obj("DontCare", x=-50.0, bbox=(0.0, 0.0, 400.0, 400.0))

    def pattern(i):
        g = lab.obj(bbox=(500.0, 100.0, 600.0, 200.0))
        fp = lab.obj(x=8.0, bbox=(10.0, 10.0, 110.0, 110.0), score=0.99)  # inside the DontCare box
        return [g, dc], [lab.det(g, s(i)), fp]

    res, _ = lab.run(pattern, with_2d=True)
    assert res[AREA]["Car_2d"] == 100.0
    assert res[AREA]["Car_3d"] < 60.0


def _standard_dontcare(bbox, score=None):
    """A DontCare line as KITTI writes it: -1 sizes, -1000 location, -10 angles (a score in predictions)."""
    return dict(name="DontCare", loc=(-1000.0, -1000.0, -1000.0), hwl=(-1.0, -1.0, -1.0), ry=-10.0, bbox=bbox,
                score=score, occluded=-1, alpha=-10.0)


def test_standard_dontcare_ground_truth_is_never_an_object(lab):
    """A DontCare region over a ground-truth object's detection changes nothing; it is no class's object."""
    def pattern(i):
        g = lab.obj(bbox=(500.0, 100.0, 600.0, 200.0))
        return [_standard_dontcare((490.0, 90.0, 610.0, 210.0)), g], [lab.det(g, s(i))]

    res, _ = lab.run(pattern, with_2d=True)
    assert all(res[r][k] == 100.0 for r in (AREA, ROI) for k in ("Car_3d", "Car_bev", "Car_2d"))
    assert res["meta"]["num_valid_gt"][AREA] == {"Car": 41, "Pedestrian": 0, "Cyclist": 0}


def test_dontcare_predictions_follow_the_devkit_rules_for_other_classes(lab):
    """A DontCare line in a prediction file is a detection of a class nobody evaluates. The devkit's height
    test comes first: under 40 px it is an *ignored* detection of every class, which in pass 1 takes the
    ground truth it overlaps (highest score) without recording a TP score: every 2-D threshold is lost and the
    2-D AP drops from 100 to 0. At -1000 m it overlaps nothing in 3-D / BEV: those stay at 100."""
    def small(i):
        g = lab.obj(bbox=(100.0, 100.0, 200.0, 142.0))  # 42 px: a valid object
        return [g], [lab.det(g, s(i)), _standard_dontcare((100.0, 101.0, 200.0, 140.5), score=0.99)]  # 39.5 px

    def tall(i):
        g = lab.obj(bbox=(100.0, 100.0, 200.0, 200.0))
        return [g], [lab.det(g, s(i)), _standard_dontcare((100.0, 100.0, 200.0, 199.0), score=0.99)]

    res, _ = lab.run(small, with_2d=True)
    assert res[AREA]["Car_2d"] == 0.0 and res[ROI]["Car_2d"] == 0.0
    assert res[AREA]["Car_3d"] == res[AREA]["Car_bev"] == res[ROI]["Car_3d"] == 100.0
    # 40 px or more: not ignored in the entire area (another class: no effect); in the corridor region its
    # -1000 location is outside the corridor, so it is ignored there and takes the object again
    res, _ = lab.run(tall, with_2d=True)
    assert res[AREA]["Car_2d"] == 100.0 and res[ROI]["Car_2d"] == 0.0
    assert res[ROI]["Car_3d"] == res[ROI]["Car_bev"] == 100.0
    # the same lines with a lower score than the real detection change nothing
    res, _ = lab.run(lambda i: (small(i)[0], [small(i)[1][0], dict(small(i)[1][1], score=0.001)]), with_2d=True)
    assert res[AREA]["Car_2d"] == 100.0


# --- frames ----------------------------------------------------------------------------------------------------------
def test_empty_frames(lab):
    def base(i):
        g = lab.obj()
        return [g], [lab.det(g, s(i))]

    ref, _ = lab.run(base)
    with_empty, _ = lab.run(lambda i: base(i) if i < 41 else ([], []), n=46)
    assert {k: v for k, v in with_empty.items() if k != "meta"} == {k: v for k, v in ref.items() if k != "meta"}
    fn_frames, c = lab.run(lambda i: base(i) if i < 41 else ([lab.obj()], []), n=46)
    assert c[(AREA, "Car", "3d")].recall.max() == 41 / 46
    fp_frames, c = lab.run(lambda i: base(i) if i < 41 else ([], [lab.obj(score=0.99)]), n=46)
    assert c[(AREA, "Car", "3d")].precision[0] == 41 / 46


def test_ground_truth_frame_without_prediction_warns_and_keeps_the_official_numbers(lab):
    gt, pred = lab.sets(lambda i: ([g := lab.obj()], [lab.det(g, s(i))]), 43)
    for fid in ("00007", "00042"):
        del pred[fid]
    with pytest.warns(MissingPredictionsWarning, match=r"2 of 43 ground-truth frames .*00007, 00042"):
        res = evaluate_labels(gt, pred)
    official = evaluate_labels({k: v for k, v in gt.items() if k in pred}, pred)
    assert {k: v for k, v in res.items() if k != "meta"} == {k: v for k, v in official.items() if k != "meta"}
    assert res["meta"]["gt_frames_without_prediction"] == ["00007", "00042"]
    with pytest.raises(DataFormatError, match="2 of 43 ground-truth frames"):
        evaluate_labels(gt, pred, strict=True)


def test_predictions_need_ground_truth_and_scores(lab):
    gt, pred = lab.sets(lambda i: ([g := lab.obj()], [lab.det(g, s(i))]), 2)
    with pytest.raises(DataFormatError, match="frame 00001"):
        evaluate_labels({"00000": gt["00000"]}, pred)
    with pytest.raises(DataFormatError, match="score"):
        evaluate_labels(gt, {"00000": gt["00000"]})


def test_legacy_offsets_change_a_near_threshold_match(lab):
    """IoU just above 0.5 at equal headings drops below it once the wheel rotates the detection by 0.01."""
    res_head, _ = lab.run(lambda i: ([g := lab.obj(hwl=(1.5, 1.0, 3.0))], [lab.det(g, s(i), x=0.99)]))
    res_legacy, _ = lab.run(lambda i: ([g := lab.obj(hwl=(1.5, 1.0, 3.0))], [lab.det(g, s(i), x=0.99)]),
                            legacy_vod_tudelft_103=True)
    assert res_head[AREA]["Car_bev"] == 100.0
    assert res_legacy[AREA]["Car_bev"] == 0.0
    assert res_legacy["meta"]["legacy_vod_tudelft_103"] is True


# --- breakdowns ------------------------------------------------------------------------------------------------------
def test_distance_bins(lab):
    def pattern(i):
        near, mid, far = lab.obj(z=10.0), lab.obj(z=30.0), lab.obj(z=60.0)
        edge = lab.obj(z=24.9)  # 24.95 m from the camera (y = 1.5 counts)
        dets = [lab.det(near, s(i)), lab.det(mid, s(i)), lab.det(far, s(i)), lab.det(edge, 0.99, z=25.3)]
        return [near, mid, far, edge], dets + [lab.obj(x=-6.0, z=40.0, score=0.98)]  # a FP at 40 m

    res, curves = lab.run(pattern, distance_bins=True)
    n = res["meta"]["num_valid_gt"]
    assert res["meta"]["regions"] == [AREA, ROI, "dist_0_25", "dist_25_50", "dist_50_70"]
    assert (n["dist_0_25"]["Car"], n["dist_25_50"]["Car"], n["dist_50_70"]["Car"]) == (82, 41, 41)
    assert curves[("dist_0_25", "Car", "3d")].recall[0] == 1.0  # edge: taken by the (ignored) 25.3 m box
    assert res["dist_50_70"]["Car_3d"] == 100.0
    assert res["dist_25_50"]["Car_3d"] < 60.0  # the FP at 40 m counts in its own bin only
    custom, _ = lab.run(pattern, distance_bins=[0, 12.5, 80])
    assert custom["meta"]["regions"][2:] == ["dist_0_12p5", "dist_12p5_80"]


def test_tag_subsets_equal_evaluating_those_frames_alone(lab):
    pattern = lambda i: ([g := lab.obj(), lab.obj(x=5.0)], [lab.det(g, s(i)), lab.obj(x=-5.0, score=0.6)])  # noqa
    gt, pred = lab.sets(pattern, 60)
    tags = {f: {"lighting": "dark" if int(f) % 3 == 0 else "standard"} for f in gt}
    tags["00001"] = {}
    res = evaluate_labels(gt, pred, tags=tags, tag_key="lighting")
    assert res["meta"]["regions"][2:] == ["lighting_dark", "lighting_standard"]
    assert res["meta"]["frames_without_tag"] == {"lighting": 1}
    for value in ("dark", "standard"):
        keep = [f for f in gt if tags[f].get("lighting") == value]
        alone = evaluate_labels({f: gt[f] for f in keep}, {f: pred[f] for f in keep})
        assert res[f"lighting_{value}"] == alone[AREA], value


def test_classes_subset_and_errors(lab):
    res, _ = lab.run(lambda i: ([g := lab.obj()], [lab.det(g, s(i))]), classes=["car"])
    assert set(res[AREA]) == {"Car_3d", "Car_bev", "mAP_3d", "mAP_bev"}
    assert res[AREA]["mAP_3d"] == 100.0
    with pytest.raises(ValueError, match="Truck"):
        lab.run(lambda i: ([], []), n=1, classes=["Truck"])
    with pytest.raises(ValueError, match="recall_points"):
        lab.run(lambda i: ([], []), n=1, recall_points=12)
    with pytest.raises(ValueError, match="protocol"):
        lab.run(lambda i: ([], []), n=1, protocol="kitti")


def test_result_layout(lab):
    res, _ = lab.run(lambda i: ([g := lab.obj()], [lab.det(g, s(i))]))
    assert list(res) == [AREA, ROI, "meta"]
    keys = [f"{c}_{m}" for c in ("Car", "Pedestrian", "Cyclist") for m in ("3d", "bev")] + ["mAP_3d", "mAP_bev"]
    assert list(res[AREA]) == keys
    assert all(isinstance(v, float) for v in res[AREA].values())
    assert np.isclose(res[AREA]["mAP_bev"], sum(res[AREA][f"{c}_bev"] for c in ("Car", "Pedestrian", "Cyclist")) / 3)
