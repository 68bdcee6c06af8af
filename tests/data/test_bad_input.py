"""Every malformed input fails with one clear message naming the file (and line) and what was expected."""

import shutil

import numpy as np
import pytest

from lxl.data import open_dataset
from lxl.data.cli import main as lxl_data
from lxl.errors import DataFormatError


@pytest.fixture()
def vod(synth_vod, tmp_path):
    """A private, writable copy of the synthetic VoD dataset (symlinks kept)."""
    dst = tmp_path / "vod"
    shutil.copytree(synth_vod, dst, symlinks=True)
    return dst


FID = "00000"


def _velodyne(root, variant="radar_5frames"):
    return root / variant / "training" / "velodyne" / f"{FID}.bin"


def _check(root, capsys, *extra):
    code = lxl_data(["check", "--root", str(root), "--dataset", "vod", "--quiet", *extra])
    err = capsys.readouterr().err.strip()
    return code, err


def _corrupt_and_expect(root, capsys, pattern, *extra):
    with pytest.raises(DataFormatError, match=pattern):
        open_dataset(root, "vod", split="train", images="--no-images" not in extra).load(FID)
    code, err = _check(root, capsys, *extra)
    assert code == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert err.startswith("lxl-data check: error: ")
    return err


def test_truncated_bin(vod, capsys):
    p = _velodyne(vod)
    p.write_bytes(p.read_bytes()[:-6])
    err = _corrupt_and_expect(vod, capsys, r"velodyne/00000\.bin: size: expected a multiple of 28 bytes")
    assert "truncated or wrong width" in err


def test_wrong_width_bin(vod, capsys):
    # 8 float32 columns (a TJ4D-like file) whose byte size happens to divide by 28 too
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(1, 30, (7, 3)), rng.uniform(-5, 5, (7, 5))]).astype(np.float32)
    _velodyne(vod).write_bytes(pts.tobytes())
    _corrupt_and_expect(vod, capsys, r"00000\.bin: point \d+ field 'time' \(column 7\): expected an integer scan index")


def test_non_finite_points(vod, capsys):
    p = _velodyne(vod)
    pts = np.fromfile(p, dtype=np.float32).reshape(-1, 7)
    pts[3, 4] = np.nan
    p.write_bytes(pts.tobytes())
    _corrupt_and_expect(vod, capsys, r"00000\.bin: point 3 field 'v_r': expected a finite float32, got nan")


def test_zero_points_is_valid(vod):
    _velodyne(vod).write_bytes(b"")
    s = open_dataset(vod, "vod", split="train").load(FID)
    assert s.points.shape == (0, 7)


def test_malformed_calib_line(vod, capsys):
    p = vod / "radar_5frames" / "training" / "calib" / f"{FID}.txt"
    lines = p.read_text().splitlines()
    lines[5] = "Tr_velo_to_cam: 1 0 0 0 0 1 0 0 0 0 1"  # 11 numbers
    p.write_text("\n".join(lines) + "\n")
    _corrupt_and_expect(vod, capsys, r"calib/00000\.txt:6: Tr_velo_to_cam: expected 12 numbers, got 11")


def test_non_numeric_calib(vod, capsys):
    p = vod / "radar_5frames" / "training" / "calib" / f"{FID}.txt"
    lines = p.read_text().splitlines()
    lines[2] = lines[2].replace(lines[2].split()[3], "abc", 1)
    p.write_text("\n".join(lines) + "\n")
    _corrupt_and_expect(vod, capsys, r"calib/00000\.txt:3: P2: expected a number, got 'abc'")


def test_missing_calib_lines(vod, capsys):
    p = vod / "radar_5frames" / "training" / "calib" / f"{FID}.txt"
    p.write_text("\n".join(p.read_text().splitlines()[:4]) + "\n")
    _corrupt_and_expect(vod, capsys, r"calib/00000\.txt: lines: expected at least 6 lines")


def test_calib_line_out_of_order(vod, capsys):
    p = vod / "radar_5frames" / "training" / "calib" / f"{FID}.txt"
    lines = p.read_text().splitlines()
    lines[4], lines[5] = lines[5], lines[4]
    p.write_text("\n".join(lines) + "\n")
    _corrupt_and_expect(vod, capsys, r"calib/00000\.txt:5: line 5 key: expected 'R0_rect:'")


def test_label_wrong_column_count(vod, capsys):
    p = vod / "lidar" / "training" / "label_2" / f"{FID}.txt"
    lines = p.read_text().splitlines()
    lines[1] = " ".join(lines[1].split()[:12])
    p.write_text("\n".join(lines) + "\n")
    _corrupt_and_expect(vod, capsys, r"label_2/00000\.txt:2: columns: expected 15 or 16 columns")


def test_label_unknown_class(vod, capsys):
    p = vod / "lidar" / "training" / "label_2" / f"{FID}.txt"
    lines = p.read_text().splitlines()
    lines[0] = "Spaceship " + lines[0].split(" ", 1)[1]
    p.write_text("\n".join(lines) + "\n")
    err = _corrupt_and_expect(vod, capsys, r"label_2/00000\.txt:1: type: expected one of \['Car'")
    assert "'Spaceship'" in err


def test_label_negative_size(vod, capsys):
    p = vod / "lidar" / "training" / "label_2" / f"{FID}.txt"
    lines = p.read_text().splitlines()
    parts = lines[0].split()
    parts[9] = "-1.5"
    lines[0] = " ".join(parts)
    p.write_text("\n".join(lines) + "\n")
    _corrupt_and_expect(vod, capsys, r"label_2/00000\.txt:1: w: expected a non-negative size")


def test_missing_image(vod, capsys):
    (vod / "lidar" / "training" / "image_2" / f"{FID}.jpg").unlink()
    err = _corrupt_and_expect(vod, capsys, r"image_2/00000\.jpg: image: expected an existing \.jpg")
    assert "--no-images" in err
    # radar-only mode does not need it
    assert lxl_data(["check", "--root", str(vod), "--dataset", "vod", "--quiet", "--no-images"]) == 0


def test_corrupt_image(vod, capsys):
    (vod / "lidar" / "training" / "image_2" / f"{FID}.jpg").write_bytes(b"not a jpeg")
    _corrupt_and_expect(vod, capsys, r"image_2/00000\.jpg: image: expected a decodable \.jpg image")


def test_missing_split_file(vod, capsys):
    (vod / "lidar" / "ImageSets" / "train.txt").unlink()
    with pytest.raises(DataFormatError, match=r"ImageSets/train\.txt: split file: expected an existing"):
        open_dataset(vod, "vod", split="train")
    code, err = _check(vod, capsys)
    assert code == 2 and "ImageSets/train.txt" in err


def test_bad_split_id(vod, capsys):
    (vod / "lidar" / "ImageSets" / "train.txt").write_text("00000\nabc\n")
    with pytest.raises(DataFormatError, match=r"train\.txt:2: frame id: expected an integer id"):
        open_dataset(vod, "vod", split="train")


def test_bad_tags_file(vod, capsys):
    (vod / "lidar" / "training" / "tags" / f"{FID}.json").write_text("{lighting: dark")
    _corrupt_and_expect(vod, capsys, r"tags/00000\.json:1: tags: expected a JSON object")


def test_tj4d_wrong_width_is_caught_by_the_range_column(synth_tj4d, tmp_path):
    root = tmp_path / "t"
    shutil.copytree(synth_tj4d, root, symlinks=True)
    p = root / "training" / "velodyne" / "000000.bin"
    pts = np.fromfile(p, dtype=np.float32).reshape(-1, 8)
    rows = (len(pts) // 8) * 8  # 7-column rows whose float count divides by 8 as well
    p.write_bytes(np.ascontiguousarray(pts[:rows, :7]).tobytes())
    # reading 7-column data as 8 columns shifts the columns: Range no longer equals |xyz|
    with pytest.raises(DataFormatError, match=r"000000\.bin: point \d+ field 'Range' \(column 5\)"):
        open_dataset(root, "tj4d", split="train").load("000000")


def test_check_prints_a_summary(synth_vod, capsys):
    assert lxl_data(["check", "--root", str(synth_vod), "--dataset", "vod", "--split", "val", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "frames    3" in out and "points    per frame" in out and "484x304 (3 frames)" in out
    assert "Car" in out and out.strip().endswith("ok")
