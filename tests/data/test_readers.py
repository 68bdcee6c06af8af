"""Both readers on the real samples and on generated datasets."""

import numpy as np
import pytest

from lxl.data import TJ4D_POINT_FEATURES, VOD_CLASSES, VOD_POINT_FEATURES, open_dataset
from lxl.data.kitti import parse_label_file
from lxl.errors import DataFormatError
from lxl.geometry import points_in_boxes, project_to_image, radar_to_camera_boxes


def _points_in_label_boxes(sample, labels, min_points=3, margin=15.0):
    """Fraction of the radar points inside each 3-D box (slightly enlarged) that project into its 2-D box."""
    fractions = []
    grown = sample.boxes.copy()
    grown[:, 3:6] += 0.4
    inside = points_in_boxes(sample.points[:, :3], grown)
    for k in range(len(sample.boxes)):
        p = sample.points[inside[:, k], :3]
        if len(p) < min_points:
            continue
        uv, d = project_to_image(p, sample.img_T_cam, sample.cam_T_radar)
        x1, y1, x2, y2 = labels.bbox[k]
        ok = (d > 0) & (uv[:, 0] > x1 - margin) & (uv[:, 0] < x2 + margin) & (uv[:, 1] > y1 - margin) & (
            uv[:, 1] < y2 + margin)
        fractions.append(ok.mean())
    return np.asarray(fractions)


def test_real_vod_loads_with_16_column_labels_and_all_classes(real_vod):
    ds = open_dataset(real_vod, "vod", split="train", radar="radar")
    assert ds.frame_ids == ["00549", "01047", "01201"]
    s = ds[0]
    assert s.frame_id == "00549" and s.dataset == "vod"
    assert s.point_features == VOD_POINT_FEATURES and s.points.dtype == np.float32 and s.points.shape[1] == 7
    assert s.image.shape == (1216, 1936, 3) and s.image_size == (1936, 1216)
    assert s.boxes.shape == (15, 7) and len(s.names) == 15
    assert set(s.names) <= set(VOD_CLASSES) and "bicycle_rack" in s.names and "rider" in s.names
    assert s.cam_T_radar.shape == (4, 4) and s.img_T_cam.shape == (3, 4)
    np.testing.assert_allclose(s.img_T_cam[0, 0], 1495.468642)
    # the radar calibration (not the lidar one) was read: line 6 of radar/training/calib
    np.testing.assert_allclose(s.cam_T_radar[0, 3], 0.05283124)


def test_real_vod_radar_points_of_objects_project_inside_their_2d_boxes(real_vod):
    ds = open_dataset(real_vod, "vod", split="train", radar="radar")
    fr = []
    for i, fid in enumerate(ds.frame_ids):
        labels = parse_label_file(real_vod / "lidar" / "training" / "label_2" / f"{fid}.txt")
        fr.append(_points_in_label_boxes(ds[i], labels, min_points=2))
    fr = np.concatenate(fr)
    assert len(fr) >= 5
    assert np.median(fr) == 1.0 and fr.mean() > 0.9


def test_real_vod_box_camera_radar_camera_is_unchanged(real_vod):
    ds = open_dataset(real_vod, "vod", split="val", radar="radar")
    for s in ds:
        lab = parse_label_file(real_vod / "lidar" / "training" / "label_2" / f"{s.frame_id}.txt")
        loc, hwl, ry = radar_to_camera_boxes(s.boxes, s.cam_T_radar)
        np.testing.assert_allclose(loc, lab.location, atol=1e-9)
        np.testing.assert_allclose(hwl, lab.dims_hwl, atol=1e-12)


def test_real_vod_default_variant_missing_is_a_clear_error(real_vod):
    ds = open_dataset(real_vod, "vod")  # radar_5frames is not in the example set
    with pytest.raises(DataFormatError, match=r"radar_5frames/training/velodyne/00549\.bin"):
        ds[0]


def test_unknown_radar_variant_lists_the_valid_ones(real_vod):
    with pytest.raises(ValueError, match="radar_3frames"):
        open_dataset(real_vod, "vod", radar="radar_7frames")


def test_real_tj4d_loads_radar_only(real_tj4d):
    ds = open_dataset(real_tj4d, "tj4d", split="val", images=False)
    assert len(ds) == 41 and ds.frame_ids[0] == "070070"
    s = ds[0]
    assert s.point_features == TJ4D_POINT_FEATURES and s.points.shape[1] == 8
    assert s.image is None and s.image_size == (1280, 960)
    assert s.names.count("Car") == len(s.names) == 4
    np.testing.assert_allclose(s.img_T_cam[0, 0], 1110.42)


def test_real_tj4d_points_project_inside_label_boxes(real_tj4d):
    ds = open_dataset(real_tj4d, "tj4d", split="train", images=False)
    fr = []
    for i in range(0, 41, 4):
        s = ds[i]
        labels = parse_label_file(real_tj4d / "training" / "label_2" / f"{s.frame_id}.txt")
        fr.append(_points_in_label_boxes(s, labels))
    fr = np.concatenate(fr)
    assert len(fr) >= 10 and np.median(fr) == 1.0


def test_real_tj4d_with_images_requires_them(real_tj4d):
    ds = open_dataset(real_tj4d, "tj4d", split="train", images=True)
    with pytest.raises(DataFormatError, match=r"image_2/070070\.png: image: expected an existing \.png"):
        ds[0]


def test_dataset_root_may_be_the_parent_folder(real_vod, real_tj4d):
    assert len(open_dataset(real_vod.parent, "vod", radar="radar")) == 3
    assert len(open_dataset(real_tj4d.parent, "tj4d", images=False)) == 41


@pytest.mark.parametrize("variant,scans", [("radar", 1), ("radar_3frames", 3), ("radar_5frames", 5)])
def test_synthetic_vod_variants(synth_vod, variant, scans):
    s = open_dataset(synth_vod, "vod", split="train", radar=variant)[0]
    assert set(np.unique(s.feature("time")).tolist()) == {-float(k) for k in range(scans)}
    assert s.image.shape == (304, 484, 3) and s.tags["lighting"] in ("dark", "standard", "shiny")


def test_synthetic_vod_objects_are_seen_by_both_sensors(synth_vod):
    ds = open_dataset(synth_vod, "vod", split="train")
    fr, classes = [], set()
    for s in ds:
        labels = parse_label_file(synth_vod / "lidar" / "training" / "label_2" / f"{s.frame_id}.txt")
        assert len(labels.names[0]) and labels.score is not None  # 16 columns, like the real files
        fr.append(_points_in_label_boxes(s, labels, margin=4.0))
        classes |= set(s.names)
    fr = np.concatenate(fr)
    assert np.median(fr) == 1.0 and fr.mean() > 0.9
    assert {"Car", "Pedestrian", "Cyclist"} <= classes


def test_synthetic_tj4d_reads_with_the_tj4d_reader(synth_tj4d):
    ds = open_dataset(synth_tj4d, "tj4d", split="train")
    s = ds[0]
    assert s.image.shape == (240, 320, 3) and s.points.shape[1] == 8
    np.testing.assert_allclose(s.feature("range"), np.linalg.norm(s.points[:, :3], axis=1), atol=1e-3)
    names = set()
    for s in ds:
        names |= set(s.names)
    assert names <= {"Car", "Pedestrian", "Cyclist", "Truck"}
    lab = parse_label_file(synth_tj4d / "training" / "label_2" / f"{ds.frame_ids[0]}.txt")
    assert lab.score is None and np.all(lab.alpha == 0)  # 15 columns, alpha unused, as in TJ4DRadSet


def test_radar_only_mode_reads_the_image_size_from_the_header(synth_vod):
    s = open_dataset(synth_vod, "vod", split="val", images=False)[0]
    assert s.image is None and s.image_size == (484, 304)


def test_samples_come_in_split_file_order(synth_vod):
    ds = open_dataset(synth_vod, "vod", split="val")
    assert [s.frame_id for s in ds] == ds.frame_ids == ["00009", "00010", "00011"]


def test_the_readers_import_without_torch():
    import subprocess
    import sys

    code = "import sys, lxl.data.readers; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0
