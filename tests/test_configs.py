"""Every experiment composes with every view transform, and the CPU-sized ones build."""

import pytest

from lxl.api import build_model, compose, config_dir
from lxl.harness.config import check_run_config
from lxl.view_transform import VIEW_TRANSFORMS

EXPERIMENTS = sorted(p.stem for p in (config_dir() / "experiment").glob("*.yaml"))


@pytest.mark.parametrize("experiment", EXPERIMENTS)
@pytest.mark.parametrize("vt", VIEW_TRANSFORMS.names())
def test_compose(experiment, vt):
    cfg = compose([f"experiment={experiment}", f"view_transform={vt}"])
    assert cfg.view_transform.name == vt
    assert cfg.model.name == ("lxl_r" if "_r_" in experiment else "lxl")


def test_paper_preset_values():
    cfg = compose(["experiment=lxl_vod"])
    assert list(cfg.grid.pcr) == [0.0, -25.6, -3.0, 51.2, 25.6, 2.0]
    assert cfg.image.channels == 384 and cfg.fusion.out_channels == 384 and cfg.grid.z_bins == 5
    assert cfg.grid.depth_bins == 60 and list(cfg.dataset.image_size) == [1936, 1216]
    assert cfg.view_transform.name == "lxl_occupancy"
    tj = compose(["experiment=lxl_tj4d"])
    assert list(tj.grid.pcr) == [0.0, -39.68, -4.0, 69.12, 39.68, 2.0]
    assert list(tj.dataset.classes) == ["Car", "Pedestrian", "Cyclist", "Truck"]


@pytest.mark.parametrize("experiment", ["small", "smoke", "lxl_r_vod", "lxl_r_tj4d"])
def test_build(experiment):
    cfg = compose([f"experiment={experiment}"])
    model = build_model(cfg)
    assert (model.camera is None) == ("_r_" in experiment)


def test_unknown_view_transform_lists_the_available_ones():
    cfg = compose(["experiment=smoke"])
    cfg.view_transform.name = "warp_drive"
    with pytest.raises(KeyError, match="available: .*lxl_occupancy.*sampling"):
        build_model(cfg)


REAL = {"vod": "lxl_vod lxl_r_vod small smoke", "tj4d": "lxl_tj4d lxl_r_tj4d small smoke"}


@pytest.mark.parametrize("dataset,experiment", [(d, e) for d, es in REAL.items() for e in es.split()])
def test_every_preset_composes_with_real_data(dataset, experiment, tmp_path):
    """``experiment=<preset> dataset=vod dataset.root=DIR`` reads the real dataset: no synthetic settings leak in
    (the smoke preset's synthetic frame count applies to the synthetic datasets only)."""
    cfg = compose([f"experiment={experiment}", f"dataset={dataset}", f"dataset.root={tmp_path}"])
    assert cfg.dataset.synth is None and cfg.dataset.kind == dataset and cfg.dataset.root == str(tmp_path)


def test_the_smoke_preset_shrinks_the_synthetic_datasets():
    assert compose(["experiment=smoke"]).dataset.synth.frames == 12
    assert compose(["experiment=smoke", "dataset=tj4d_synth"]).dataset.synth.frames == 12
    assert compose(["experiment=small"]).dataset.synth.frames == 300


def _sweep_jobs():
    from omegaconf import OmegaConf

    for f in sorted((config_dir().parent / "sweeps").glob("*.yaml")):
        spec = OmegaConf.load(f)
        for name, p in spec.presets.items():
            for axis, values in spec.axes.items():
                for v in values:
                    yield f.stem, name, [f"experiment={p.experiment}", *map(str, p.get("overrides", [])),
                                         f"{axis}={v}"]


@pytest.mark.parametrize("sweep,preset,overrides", list(_sweep_jobs()), ids=lambda x: x if isinstance(x, str) else "")
def test_every_job_of_every_sweep_passes_the_run_check(sweep, preset, overrides):
    """Each job a sweep file describes is a valid run (e.g. its pillar grid fits the radar backbone's strides),
    so no sweep fails at its first training step."""
    check_run_config(compose(overrides))
