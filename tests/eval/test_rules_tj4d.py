"""Hand-built cases pinning the TJ4DRadSet rules of its released ``docs/eval.py``."""

from __future__ import annotations

import numpy as np
import pytest

from lxl.eval.core import ap_tj4d

R50, R70, ALL = "within_50m", "within_70m", "all"
CLASSES = ("Pedestrian", "Cyclist", "Car", "Truck")


def s(i: int, base: float = 0.5) -> float:
    return base + i / 1000


def test_range_bins_use_the_3d_norm_of_the_camera_location(lab):
    places = [((30.0, 0.0, 40.0), 0), ((0.0, 30.0, 40.0), 0), ((0.0, 40.0, 40.0), 1), ((0.0, 0.0, 50.0000001), 1),
              ((0.0, 0.0, 70.0), 1), ((0.0, 0.0, 70.0001), 2), ((0.0, 0.0, 0.0), 2), ((0.0, 1.5, 100.0), 2)]
    gts = [lab.obj(x=x, y=y, z=z) for (x, y, z), _ in places]
    res, _ = lab.run(lambda i: (gts, []), n=1, protocol="tj4d")
    n = res["meta"]["num_valid_gt"]
    assert [n[r]["Car"] for r in (R50, R70, ALL)] == [2, 5, 8]  # r == 0 falls in the last bin, as released
    assert list(res)[:3] == [R50, R70, ALL]


def test_detections_are_never_range_filtered(lab):
    res, curves = lab.run(lambda i: ([g := lab.obj()], [lab.det(g, s(i)), lab.obj(z=100.0, score=0.99)]),
                          protocol="tj4d")
    assert curves[(R50, "Car", "3d")].precision[:41].tolist() == [0.5] * 41  # the 100 m box is a FP
    assert res[R50]["Car_3d"] == res[ALL]["Car_3d"] == ap_tj4d(np.full(41, 0.5))


def test_ground_truth_beyond_the_level_is_ignored_not_removed(lab):
    def pattern(i):
        near, far = lab.obj(), lab.obj(z=60.0)
        return [near, far], [lab.det(near, s(i)), lab.det(far, 0.9)]

    res, _ = lab.run(pattern, protocol="tj4d")
    assert res["meta"]["num_valid_gt"][R50]["Car"] == 41
    assert res[R50]["Car_3d"] == 41 / 40 * 100  # the far detection matched an ignored object: not a FP
    assert res[R70]["Car_3d"] == res[ALL]["Car_3d"] == 41 / 40 * 100


def test_no_height_rule(lab):
    tiny = (10.0, 10.0, 12.0, 12.0)
    res, _ = lab.run(lambda i: ([g := lab.obj(bbox=tiny)], [lab.det(g, s(i))]), protocol="tj4d")
    assert res["meta"]["num_valid_gt"][ALL]["Car"] == 41
    assert res[ALL]["Car_3d"] == 41 / 40 * 100


@pytest.mark.parametrize("recall_points, want", [(None, 41 / 40 * 100), ("tj4d", 41 / 40 * 100), (40, 100.0),
                                                 (11, 100.0)])
def test_ap_formula_default_and_alternatives(lab, recall_points, want):
    res, _ = lab.run(lambda i: ([g := lab.obj("Truck", hwl=(3.2, 2.5, 9.0))], [lab.det(g, s(i))]),
                     protocol="tj4d", recall_points=recall_points)
    assert res[ALL]["Truck_3d"] == res[ALL]["Truck_bev"] == want
    assert res["meta"]["ap_formula"] == ("tj4d" if recall_points is None else str(recall_points))


@pytest.mark.parametrize("cls, hits_at_one_third", [("Car", False), ("Truck", False), ("Pedestrian", True),
                                                     ("Cyclist", True)])
def test_per_class_iou(lab, cls, hits_at_one_third):
    """Car / Truck at 0.5, Pedestrian / Cyclist at 0.25; an exactly-0.5 box never matches (strict)."""
    hwl = (1.5, 1.0, 3.0)
    third, _ = lab.run(lambda i: ([g := lab.obj(cls, hwl=hwl)], [lab.det(g, s(i), x=1.5)]), protocol="tj4d")
    half, _ = lab.run(lambda i: ([g := lab.obj(cls, hwl=hwl)], [lab.det(g, s(i), x=1.0)]), protocol="tj4d")
    assert third[ALL][f"{cls}_3d"] == (41 / 40 * 100 if hits_at_one_third else 0.0)
    assert half[ALL][f"{cls}_3d"] == (41 / 40 * 100 if hits_at_one_third else 0.0)
    assert third["meta"]["iou_thresholds"]["3d"][cls] == (0.25 if hits_at_one_third else 0.5)


def test_class_mean_in_the_released_overall_order(lab):
    def pattern(i):
        objs = [lab.obj("Car"), lab.obj("pedestrian", x=5.0, hwl=(1.7, 0.6, 0.7)),
                lab.obj("Cyclist", x=-5.0, hwl=(1.7, 0.7, 1.8)), lab.obj("TRUCK", x=10.0, hwl=(3.2, 2.5, 9.0)),
                lab.obj("Other", x=-10.0)]
        dets = [lab.det(o, s(i)) for o in objs[:3]] + [lab.det(objs[3], s(i), x=14.0)]  # Truck IoU 0.38
        return objs, dets + [lab.obj("Cyclist", x=-20.0, z=30.0, score=0.99)]  # a Cyclist FP

    res, _ = lab.run(pattern, n=45, protocol="tj4d")
    r = res[ALL]
    assert list(r) == [f"{c}_{m}" for c in CLASSES for m in ("3d", "bev")] + ["mAP_3d", "mAP_bev"]
    assert r["mAP_3d"] == (((r["Pedestrian_3d"] + r["Cyclist_3d"]) + r["Car_3d"]) + r["Truck_3d"]) / 4
    assert r["mAP_3d"] == float(np.mean([r[f"{c}_3d"] for c in CLASSES]))  # the released .mean()
    assert r["Truck_3d"] == 0.0 and r["Cyclist_3d"] == ap_tj4d(np.full(41, 0.5))
    assert r["Car_3d"] == r["Pedestrian_3d"] == 41 / 40 * 100
    assert "Other_3d" not in r


def test_distance_bins_and_tags_build_on_the_all_level(lab):
    def pattern(i):
        near, far = lab.obj(z=10.0), lab.obj(z=60.0)
        return [near, far], [lab.det(near, s(i)), lab.det(far, s(i))]

    res, _ = lab.run(pattern, protocol="tj4d", distance_bins=True)
    n = res["meta"]["num_valid_gt"]
    assert (n["dist_0_25"]["Car"], n["dist_25_50"]["Car"], n["dist_50_70"]["Car"]) == (41, 0, 41)
    assert res["dist_50_70"]["Car_3d"] == 41 / 40 * 100


def test_legacy_vod_flag_is_refused(lab):
    with pytest.raises(ValueError, match="legacy_vod_tudelft_103"):
        lab.run(lambda i: ([], []), n=1, protocol="tj4d", legacy_vod_tudelft_103=True)
