"""evaluate_predictions: LXL's valid-box filter before the official AP (a config switch), and exact-IoU AP."""

import numpy as np
import pytest

from lxl.data import open_dataset
from lxl.data.readers import read_image_size
from lxl.eval.export import FramePredictions
from lxl.harness.predict import evaluate_predictions

PCR = (0.0, -25.6, -3.0, 51.2, 25.6, 2.0)
CLASSES = ("Car", "Pedestrian", "Cyclist")


def _predictions(reader, with_ghost: bool) -> dict[str, FramePredictions]:
    """The ground truth as detections (score 0.9), plus optionally one large 'ghost' car per frame that projects
    into the image but floats above the point-cloud range (bottom centre at z = 2.5 m > 2 m)."""
    out = {}
    for fid in reader.frame_ids:
        s = reader.load(fid)
        keep = np.array([n in CLASSES for n in s.names], bool)
        boxes, names = s.boxes[keep], [n for n in s.names if n in CLASSES]
        scores = np.full(len(boxes), 0.9)
        if with_ghost:
            ghost = np.array([[9.0, 0.0, 2.5 + 0.75, 4.0, 1.8, 1.5, 0.0]])  # centre z: bottom 2.5 + h/2
            boxes, scores, names = np.vstack([boxes, ghost]), np.append(scores, 0.95), [*names, "Car"]
        calib = reader.read_calib(fid)
        out[fid] = FramePredictions(boxes, scores, names, calib.img_T_cam, calib.cam_T_radar,
                                    read_image_size(reader.image_path(fid)))
    return out


@pytest.fixture(scope="module")
def reader(synth_vod):
    return open_dataset(synth_vod, dataset="vod", split="train", images=False)


def test_the_valid_box_filter_drops_what_lxl_drops(reader, tmp_path):
    plain = evaluate_predictions(_predictions(reader, False), reader)
    ghosts = evaluate_predictions(_predictions(reader, True), reader, out_dir=tmp_path / "raw")
    filtered = evaluate_predictions(_predictions(reader, True), reader, valid_box_range=PCR,
                                    out_dir=tmp_path / "filtered")
    # the ghosts are high-scoring false positives without the filter; the filter removes exactly them
    assert ghosts["entire_area"]["Car_3d"] < plain["entire_area"]["Car_3d"]
    assert filtered["entire_area"] == plain["entire_area"] and filtered["roi"] == plain["roi"]
    fid = reader.frame_ids[0]
    raw = (tmp_path / "raw" / f"{fid}.txt").read_text().splitlines()
    kept = (tmp_path / "filtered" / f"{fid}.txt").read_text().splitlines()
    assert len(raw) == len(kept) + 1


def test_exact_iou_reports_beside_the_official_numbers(reader):
    official = evaluate_predictions(_predictions(reader, False), reader)
    both = evaluate_predictions(_predictions(reader, False), reader, exact_iou=True)
    assert both["entire_area"]["Car_3d"] == official["entire_area"]["Car_3d"]  # official keys unchanged
    exact_keys = [k for k in both["entire_area"] if k.endswith("_exact")]
    assert exact_keys and all(k.replace("_exact", "") in official["entire_area"] for k in exact_keys)
