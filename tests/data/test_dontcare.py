"""KITTI ``DontCare`` lines (ignored image regions) in label files: never a box, counted by ``lxl-data check``."""

import shutil

import numpy as np
import pytest

from lxl.data import open_dataset
from lxl.data.cli import main as lxl_data

# The standard KITTI DontCare line (15 columns) with VoD's 16th column.
DONTCARE_LINES = [
    "DontCare -1 -1 -10 503.89 169.71 590.74 190.13 -1 -1 -1 -1000 -1000 -1000 -10 1",
    "DontCare -1 -1 -10 1100.0 500.0 1200.5 560.0 -1 -1 -1 -1000 -1000 -1000 -10 1",
]


@pytest.fixture()
def real_with_dontcare(real_vod, tmp_path):
    dst = tmp_path / "view_of_delft_PUBLIC"
    shutil.copytree(real_vod, dst, symlinks=True)
    label = dst / "lidar" / "training" / "label_2" / "00549.txt"
    text = label.read_text()
    lines = text.splitlines()
    # one region between the objects, one at the end
    lines = lines[:3] + DONTCARE_LINES[:1] + lines[3:] + DONTCARE_LINES[1:]
    label.write_text("\n".join(lines) + "\n")
    return dst


def test_dontcare_regions_never_become_boxes(real_vod, real_with_dontcare):
    plain = open_dataset(real_vod, "vod", split="train", radar="radar").load("00549")
    ds = open_dataset(real_with_dontcare, "vod", split="train", radar="radar")
    s = ds.load("00549")
    assert "DontCare" not in s.names
    assert s.names == plain.names and len(s.names) == 15
    np.testing.assert_array_equal(s.boxes, plain.boxes)
    assert np.all(np.abs(s.boxes[:, :3]) < 200) and np.all(s.boxes[:, 3:6] > 0)
    # the label file itself (read_labels) still has them, e.g. for the evaluation's ignored regions
    labels = ds.read_labels("00549")
    assert sum(n == "DontCare" for n in labels.names) == 2 and len(labels) == 17


def test_check_accepts_and_counts_dontcare_regions(real_with_dontcare, capsys):
    code = lxl_data(["check", "--root", str(real_with_dontcare), "--dataset", "vod", "--radar", "radar", "--quiet"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "DontCare  regions: 2 (ignored image areas, not boxes)" in out
    assert "DontCare" not in next(line for line in out.splitlines() if line.startswith("boxes"))
    assert "boxes     " in out
    assert out.strip().endswith("ok")


def test_check_says_zero_dontcare_regions_without_any(real_vod, capsys):
    assert lxl_data(["check", "--root", str(real_vod), "--dataset", "vod", "--radar", "radar", "--quiet"]) == 0
    assert "DontCare  regions: 0" in capsys.readouterr().out
