"""The shared KITTI label parser: ``DontCare`` regions (GT and predictions), value checks, lazy ``lxl.data``."""

from __future__ import annotations

import numpy as np
import pytest

from lxl.data.kitti import DONTCARE, KittiLabels, parse_label_file
from lxl.errors import DataFormatError

# KITTI's standard ignored-region line, and two objects.
DC = "DontCare -1 -1 -10 503.89 169.71 590.74 190.13 -1 -1 -1 -1000 -1000 -1000 -10"
CAR = "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59"
PED = "Pedestrian 0.00 1 0.21 423.17 173.67 433.17 224.03 1.60 0.38 0.30 -5.87 1.63 23.11 -0.03"


def _write(tmp_path, lines, name="000000.txt"):
    path = tmp_path / name
    path.write_text("".join(line + "\n" for line in lines))
    return path


def test_standard_dontcare_lines_are_kept_as_written(tmp_path):
    lab = parse_label_file(_write(tmp_path, [DC, CAR, DC.replace("503.89", "10"), PED]))
    assert lab.names == ("DontCare", "Car", "DontCare", "Pedestrian")
    assert lab.dontcare.tolist() == [True, False, True, False]
    np.testing.assert_array_equal(lab.dims_hwl[0], [-1.0, -1.0, -1.0])
    np.testing.assert_array_equal(lab.location[0], [-1000.0, -1000.0, -1000.0])
    np.testing.assert_array_equal(lab.bbox[0], [503.89, 169.71, 590.74, 190.13])
    assert lab.rotation_y[0] == -10.0 and lab.alpha[0] == -10.0 and lab.occluded[0] == -1
    assert lab.bbox[2, 0] == 10.0
    objects = lab.without_dontcare()
    assert objects.names == ("Car", "Pedestrian")
    np.testing.assert_array_equal(objects.lines, [2, 4])  # file line numbers survive the selection
    np.testing.assert_array_equal(objects.dims_hwl, [[1.65, 1.67, 3.64], [1.60, 0.38, 0.30]])
    assert objects.without_dontcare() is objects  # nothing to drop: the same object
    assert not objects.dontcare.any()


def test_dontcare_with_a_16th_column_in_ground_truth_and_predictions(tmp_path):
    gt = parse_label_file(_write(tmp_path, [DC + " 1", CAR + " 1"]))  # VoD writes a trailing 1 on GT lines
    assert gt.names == ("DontCare", "Car") and gt.score.tolist() == [1.0, 1.0]
    pred = parse_label_file(_write(tmp_path, [CAR + " 0.9", DC + " 0.25"], "p.txt"), require_score=True)
    assert pred.dontcare.tolist() == [False, True] and pred.score.tolist() == [0.9, 0.25]
    # every line of a file has the same column count, DontCare included (the devkit would crash otherwise)
    with pytest.raises(DataFormatError, match=r"p2\.txt:2: columns: expected the same column count on every "
                                              r"line \(16\), got 15"):
        parse_label_file(_write(tmp_path, [CAR + " 0.9", DC], "p2.txt"), require_score=True)


def test_dontcare_passes_the_class_check_other_names_do_not(tmp_path):
    classes = ("Car", "Pedestrian", "Cyclist")
    lab = parse_label_file(_write(tmp_path, [CAR, DC]), classes=classes)
    assert lab.names == ("Car", "DontCare")
    with pytest.raises(DataFormatError, match=r"000000\.txt:1: type: expected one of \['Car', 'Pedestrian', "
                                              r"'Cyclist'\] \(or DontCare\), got 'Van'"):
        parse_label_file(_write(tmp_path, [CAR.replace("Car", "Van")]), classes=classes)
    # the exemption is for the KITTI spelling only (the devkit compares it case-sensitively)
    with pytest.raises(DataFormatError, match=r":1: h: expected a non-negative size, got -1\.0"):
        parse_label_file(_write(tmp_path, [DC.replace("DontCare", "dontcare")]))


@pytest.mark.parametrize("line, lineno, message", [
    (CAR.replace("1.67", "-1.67"), 2, "w: expected a non-negative size, got -1.67"),
    (CAR.replace("-0.65", "nan"), 2, "x: expected a finite number, got 'nan'"),
    (CAR.replace("0.00 0", "0.00 0.5"), 2, "occluded: expected an integer, got '0.5'"),
    (CAR.replace("173.33", "abc"), 2, "y1: expected a number, got 'abc'"),
    (CAR + " 0.5 7", 2, "columns: expected 15 or 16 columns"),
])
def test_object_lines_are_still_checked(tmp_path, line, lineno, message):
    path = _write(tmp_path, [DC, line])
    with pytest.raises(DataFormatError) as e:
        parse_label_file(path)
    assert str(e.value).startswith(f"{path}:{lineno}: {message}")


def test_the_first_bad_line_is_named(tmp_path):
    path = _write(tmp_path, [CAR, CAR.replace("1.65", "-2"), CAR.replace("-0.65", "inf")])
    with pytest.raises(DataFormatError, match=r":2: h: expected a non-negative size"):
        parse_label_file(path)
    path = _write(tmp_path, [CAR.replace("-0.65", "inf"), CAR.replace("1.65", "-2")])
    with pytest.raises(DataFormatError, match=r":1: x: expected a finite number, got 'inf'"):
        parse_label_file(path)


def test_empty_and_missing_files(tmp_path):
    assert len(parse_label_file(_write(tmp_path, []))) == 0
    assert parse_label_file(_write(tmp_path, []), require_score=True).score.shape == (0,)
    assert KittiLabels.empty().without_dontcare().names == ()
    with pytest.raises(DataFormatError, match="expected an existing KITTI label file, got missing"):
        parse_label_file(tmp_path / "nope.txt")
    assert DONTCARE == "DontCare"


def test_lxl_data_names_load_on_first_use():
    import lxl.data

    assert callable(lxl.data.open_dataset) and "Car" in lxl.data.VOD_CLASSES
    assert "open_dataset" in dir(lxl.data)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        lxl.data.nope  # noqa: B018


def test_blank_lines_keep_the_file_line_numbers(tmp_path):
    path = tmp_path / "b.txt"
    path.write_text(f"\n{CAR}\n   \n{DC}\n\n")
    lab = parse_label_file(path)
    assert lab.names == ("Car", "DontCare") and lab.lines.tolist() == [2, 4]
    path.write_text(f"{CAR}\n\n{CAR.replace('1.65', '-1')}\n")
    with pytest.raises(DataFormatError, match=r"b\.txt:3: h: expected a non-negative size"):
        parse_label_file(path)


def test_column_counts_that_add_up_are_still_caught(tmp_path):
    # 15 + 17 + 13 columns = 3 x 15 tokens: every line is checked, not the total
    path = _write(tmp_path, [CAR, CAR + " 1 2", " ".join(CAR.split()[:13])])
    with pytest.raises(DataFormatError, match=r":2: columns: expected 15 or 16 columns"):
        parse_label_file(path)
