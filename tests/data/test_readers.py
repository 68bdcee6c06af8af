"""Both readers on the real samples and on generated datasets."""

import cv2
import numpy as np
import pytest

from lxl.data import TJ4D_POINT_FEATURES, VOD_CLASSES, VOD_POINT_FEATURES, open_dataset
from lxl.data.kitti import parse_label_file
from lxl.errors import DataFormatError
from lxl.geometry import points_in_boxes, project_to_image, radar_to_camera_boxes


def _points_in_label_boxes(sample, labels, min_points=3, margin=15.0, in_image=False):
    """Fraction of the radar points inside each 3-D box (slightly enlarged) that project into its 2-D box
    (``in_image``: of those that project into the image, to which a VoD 2-D box is clipped)."""
    fractions = []
    grown = sample.boxes.copy()
    grown[:, 3:6] += 0.4
    inside = points_in_boxes(sample.points[:, :3], grown)
    w, h = sample.image_size
    for k in range(len(sample.boxes)):
        p = sample.points[inside[:, k], :3]
        uv, d = project_to_image(p, sample.img_T_cam, sample.cam_T_radar)
        if in_image:
            seen = (d > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= w) & (uv[:, 1] >= 0) & (uv[:, 1] <= h)
            uv, d = uv[seen], d[seen]
        if len(d) < min_points:
            continue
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
        # objects persist while the ego approaches them: near ones are often cut by the image border, where
        # their 2-D box is clipped, so only the points the camera sees are compared
        fr.append(_points_in_label_boxes(s, labels, margin=4.0, in_image=True))
        classes |= set(s.names)
    fr = np.concatenate(fr)
    assert len(fr) >= 20 and np.median(fr) == 1.0 and fr.mean() > 0.9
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
    ds = open_dataset(synth_vod, "vod", split="val")  # the second clip (frames 10-11) of the 12-frame fixture
    assert [s.frame_id for s in ds] == ds.frame_ids == ["00010", "00011"]


@pytest.mark.parametrize("fixture,kind", [("synth_vod", "vod"), ("synth_tj4d", "tj4d")])
def test_depth_maps_load_only_when_asked_at_the_image_size_over_an_integer(fixture, kind, request):
    root = request.getfixturevalue(fixture)
    assert open_dataset(root, kind, split="val")[0].depth_map is None
    s = open_dataset(root, kind, split="val", depth_maps=True)[0]
    w, h = s.image_size
    f = w // s.depth_map.shape[1]
    assert s.depth_map.dtype == np.float32 and f == 4 and s.depth_map.shape == (h // f, w // f)
    raw = cv2.imread(str(root / ("lidar/training" if kind == "vod" else "training") / "depth_2"
                         / f"{s.frame_id}.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16
    np.testing.assert_array_equal(s.depth_map, raw.astype(np.float32) / 256)  # KITTI: metres x 256, 0 = none
    assert (s.depth_map == 0).any() and 1.0 < s.depth_map[s.depth_map > 0].min() < s.depth_map.max() < 256
    # radar-only reading keeps them (the size comes from the image header)
    assert open_dataset(root, kind, split="val", images=False, depth_maps=True)[0].depth_map.shape == (h // f, w // f)


def test_depth_maps_asked_of_a_real_dataset_are_one_clear_error(real_vod, real_tj4d):
    with pytest.raises(DataFormatError, match=rf"^{real_vod}/lidar/training/depth_2: depth maps: expected an "
                       r"existing depth_2 folder .*, got missing$"):
        open_dataset(real_vod, "vod", radar="radar", depth_maps=True)
    with pytest.raises(DataFormatError, match=r"TJ4DRadSet_4DRadar/training/depth_2: depth maps: expected"):
        open_dataset(real_tj4d, "tj4d", images=False, depth_maps=True)


@pytest.mark.parametrize(("write", "got"), [
    (lambda p: p.write_bytes(p.read_bytes()[:-20]), r"a truncated PNG"),
    (lambda p: cv2.imwrite(str(p), np.zeros((10, 10), np.uint16)), r"got 10x10$"),
    (lambda p: cv2.imwrite(str(p), np.zeros((76, 121, 3), np.uint8)), r"got a uint8 image of shape \(76, 121, 3\)$"),
    (lambda p: p.unlink(), r"expected an existing depth_2 PNG .*, got missing$"),
])
def test_a_bad_depth_map_names_its_file(synth_vod, tmp_path, write, got):
    import shutil

    root = tmp_path / "vod"
    shutil.copytree(synth_vod, root, symlinks=True)
    path = root / "lidar/training/depth_2/00010.png"
    write(path)
    with pytest.raises(DataFormatError, match=rf"^{path}: depth map: .*{got}"):
        open_dataset(root, "vod", split="val", depth_maps=True).load("00010")


def test_the_readers_import_without_torch():
    import subprocess
    import sys

    code = "import sys, lxl.data.readers; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0
