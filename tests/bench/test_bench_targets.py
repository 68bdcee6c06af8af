"""``lxl.bench.targets``: the thresholds are data (``conf/bench.yaml``, checked when read) and the targets judge a
result against the thresholds they are given."""

import dataclasses

import pytest
import yaml

from lxl.bench.precision import PrecisionTolerance
from lxl.bench.targets import TARGET_KEYS, default_thresholds_path, load_thresholds, targets


def test_the_thresholds_file_holds_every_key(thresholds):
    assert set(thresholds.targets) == set(TARGET_KEYS)
    assert isinstance(thresholds.precision, PrecisionTolerance)
    assert isinstance(thresholds.precision.min_gt_per_class, int)
    assert thresholds.path == str(default_thresholds_path())
    assert thresholds.as_dict()["precision"] == dataclasses.asdict(thresholds.precision)
    assert thresholds.as_dict()["path"] == "conf/bench.yaml"  # the report names no machine's folders


def test_a_report_records_the_thresholds_file_without_machine_folders(thresholds, tmp_path, monkeypatch):
    outside = dataclasses.replace(thresholds, path=str(tmp_path / "mine" / "bench.yaml"))
    monkeypatch.chdir(tmp_path)
    assert outside.as_dict()["path"] == "mine/bench.yaml"  # under the current folder: relative to it
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    assert outside.as_dict()["path"] == "mine/bench.yaml"  # elsewhere: its last two components, never absolute
    assert thresholds.as_dict()["path"] == "conf/bench.yaml"


def test_targets_take_their_thresholds_as_parameters(thresholds):
    res = {"view_transform": {"lxl_occupancy": {"speedup": 12.0}}, "lss_pooling": {"speedup": 25.0},
           "model": {"lxl": {"fp32": {"floor_ratio": 1.4}}}}
    met = {k: v["met"] for k, v in targets(res, thresholds.targets).items()}
    assert all(met.values()) and len(met) == 3
    strict = {"lift_speedup_min": 15.0, "lss_pooling_speedup_min": 30.0, "floor_ratio_max": 1.2,
              "cuda_lxl_fps_min": 30.0, "cuda_lxl_r_fps_min": 200.0}
    out = targets(res, strict)
    assert [v["met"] for v in out.values()] == [False, False, False]
    assert out["LXL fp32 latency / floor"]["need"] == "<= 1.2"


def test_the_smoke_run_is_judged_against_the_file(smoke_bench, thresholds):
    res, _, _ = smoke_bench
    assert res["thresholds"] == thresholds.as_dict()
    t = res["targets"]
    assert t["lss pooling speed-up vs materialise-then-scatter"]["need"] == \
        f">= {thresholds.targets['lss_pooling_speedup_min']}"
    assert t["LXL fp32 latency / floor"]["need"] == f"<= {thresholds.targets['floor_ratio_max']}"


def _write(tmp_path, data):
    path = tmp_path / "bench.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: d["targets"].pop("floor_ratio_max"), r"`targets:`.*missing floor_ratio_max"),
    (lambda d: d["precision"].update(max_ap_dif=0.5), r"`precision:`.*unknown max_ap_dif"),
    (lambda d: d["precision"].update(min_gt_per_class=200.5), r"precision\.min_gt_per_class: expected an integer"),
    (lambda d: d["targets"].update(lift_speedup_min="fast"), r"targets\.lift_speedup_min: expected a finite number"),
    (lambda d: d.pop("precision"), r"expected exactly the sections `targets:` and `precision:`"),
])
def test_a_bad_thresholds_file_names_the_field(tmp_path, thresholds, edit, message):
    data = {"targets": dict(thresholds.targets), "precision": dataclasses.asdict(thresholds.precision)}
    edit(data)
    with pytest.raises(ValueError, match=message):
        load_thresholds(_write(tmp_path, data))


def test_another_thresholds_file_is_read_as_written(tmp_path, thresholds):
    data = {"targets": {**thresholds.targets, "lift_speedup_min": 3.0},
            "precision": {**dataclasses.asdict(thresholds.precision), "max_ap_diff": 0.1}}
    other = load_thresholds(_write(tmp_path, data))
    assert other.targets["lift_speedup_min"] == 3.0 and other.precision.max_ap_diff == 0.1


def test_a_missing_thresholds_file_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.yaml"):
        load_thresholds(tmp_path / "nope.yaml")


def test_a_skipped_section_is_not_judged(thresholds):
    """``--skip lss`` leaves the pooling's speed-up NaN: no target row (it would read as a missed target)."""
    res = {"view_transform": {}, "lss_pooling": {"speedup": float("nan")}, "model": {}}
    assert targets(res, thresholds.targets) == {}


def test_the_gpu_goals_take_the_best_precision_and_only_a_cuda_run_at_the_paper_preset(thresholds):
    def row(fps):
        return {"fps": fps, "floor_ratio": 2.0}

    res = {"view_transform": {}, "lss_pooling": {"speedup": float("nan")},
           "protocol": {"device": "cuda", "preset": "paper", "precisions": ["fp32", "bf16"]},
           "machine": {"device": "NVIDIA H100 80GB HBM3"},
           "model": {"lxl": {"fp32": row(12.0), "bf16": row(21.0), "compiled": {"bf16": row(33.0)}},
                     "lxl_r": {"fp32": row(150.0), "bf16": row(190.0)}}}
    out = targets(res, thresholds.targets)
    lxl = out["LXL paper preset FPS on NVIDIA H100 80GB HBM3 (best: bf16 + torch.compile)"]
    assert lxl == {"value": 33.0, "need": ">= 30.0", "met": True}
    assert out["LXL-R paper preset FPS on NVIDIA H100 80GB HBM3 (best: bf16)"]["met"] is False  # 190 < 200
    for proto in ({"device": "cpu", "preset": "paper"}, {"device": "cuda", "preset": "small"}):
        res["protocol"].update(proto)
        assert not [k for k in targets(res, thresholds.targets) if "FPS" in k]
