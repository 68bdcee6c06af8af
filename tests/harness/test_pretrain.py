"""lxl-pretrain at smoke sizes: the mmdet-format checkpoint, loading it frozen, the cache, the lock, resuming, the
provenance tags, one-line errors, and a training run that gets it with image.checkpoint=pretrain."""

import logging
import shutil
import threading
import time

import pytest
import torch

from lxl.api import build_model, compose, config_dir
from lxl.harness import pretrain
from lxl.image import YOLOXPAFPN, CSPDarknet, load_yolox_checkpoint
from lxl.testing import make_batch

TINY = ["pretrain.data.frames=8", "pretrain.epochs=2", "pretrain.batch_size=2", "pretrain.warmup_steps=2",
        "pretrain.progress=false"]


def tiny(tmp, data, *extra):
    """The smoke preset's pretraining, tiny: 8 frames, 2 epochs of batch 2, in a cache of its own."""
    return pretrain.compose_pretrain(["experiment=smoke", f"paths.data_dir={data}", f"paths.cache_dir={tmp}/cache",
                                      *TINY, *extra])


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return tmp_path_factory.mktemp("pretrain_data")


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory, data):
    """(config, checkpoint path) of one tiny pretraining."""
    cfg = tiny(tmp_path_factory.mktemp("pretrained"), data)
    path, made = pretrain.ensure_pretrained(cfg)
    assert made
    return cfg, path


def smoke_modules(cfg):
    im = cfg.image
    backbone = CSPDarknet(deepen_factor=im.deepen_factor, widen_factor=im.widen_factor)
    return backbone, YOLOXPAFPN(backbone.out_channels, im.neck_channels, num_csp_blocks=im.num_csp_blocks)


def test_the_checkpoint_holds_exactly_backbone_and_neck_in_mmdet_names_and_its_provenance(pretrained):
    cfg, path = pretrained
    c = torch.load(path, map_location="cpu", weights_only=True)
    assert set(c) == {"meta", "state_dict"}
    backbone, neck = smoke_modules(cfg)
    want = {f"backbone.{k}" for k in backbone.state_dict()} | {f"neck.{k}" for k in neck.state_dict()}
    assert set(c["state_dict"]) == want  # the 2-D head's weights are not saved
    report = load_yolox_checkpoint(backbone, neck, path)  # the strict loader of a real COCO file
    assert report.ok and sum(report.skipped.values()) == 0
    assert torch.equal(backbone.stem.conv.conv.weight, c["state_dict"]["backbone.stem.conv.conv.weight"])
    meta = c["meta"]["lxl_pretrain"]
    ds = meta["dataset"]
    assert ds["seed"] == 1000 and ds["frames"] == 8 and ds["manifest"]["seed"] == 1000
    assert ds["image_size"] == [1936, 1216] and ds["image_scale"] == cfg.dataset.image_scale
    assert ds["input_size"] == [242, 152] and ds["train_frames"] + ds["val_frames"] >= 8
    assert meta["epochs"] == 2 and meta["steps"] == 2 * -(-ds["train_frames"] // 2)
    assert meta["head_weights"] == "not saved" and "2-D boxes" in meta["task"]
    ap = meta["val_ap_2d"]
    assert 0 <= ap["mAP"] <= 100 and set(ap["per_class"]) == {"Car", "Pedestrian", "Cyclist"}
    assert "IoU Car 0.7" in ap["protocol"] and "held-out val split" in ap["protocol"]
    assert (path.parent / "meta.json").is_file() and not (path.parent / "state.pt").exists()
    # the pretraining set is its own: another seed, in its own folder, not the detector's dataset
    train_cfg = compose(["experiment=smoke", f"paths.data_dir={cfg.paths.data_dir}"])
    assert str(pretrain.job_of(cfg).root) != train_cfg.dataset.root and train_cfg.dataset.synth.seed != 1000


def test_a_model_from_the_file_has_its_weights_and_keeps_them_and_its_bn_statistics_frozen(pretrained):
    _, path = pretrained
    state = torch.load(path, map_location="cpu", weights_only=True)["state_dict"]
    for norm_eval in (True, False):
        cfg = compose(["experiment=smoke", f"image.checkpoint={path}", f"image.norm_eval={str(norm_eval).lower()}"])
        torch.manual_seed(0)
        model = build_model(cfg).train()
        enc = model.camera.encoder
        loaded = {**{f"backbone.{k}": v for k, v in enc.backbone.state_dict().items()},
                  **{f"neck.{k}": v for k, v in enc.neck.state_dict().items()}}
        assert loaded.keys() == state.keys() and all(torch.equal(loaded[k], state[k]) for k in state)
        before = {k: v.clone() for k, v in model.state_dict().items()}
        opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-2)
        loss = model.loss(make_batch(cfg, batch_size=2))["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        after = model.state_dict()
        changed = {k for k in before if not torch.equal(before[k], after[k])}
        image = {k for k in changed if k.startswith(("camera.encoder.backbone.", "camera.encoder.neck."))}
        assert not any(k.endswith((".weight", ".bias")) for k in image)  # frozen weights either way
        if norm_eval:  # BatchNorm statistics frozen too: the backbone and neck are exactly the file
            assert image == set()
        else:  # LXL's published behaviour: the frozen BatchNorms keep updating their running statistics
            assert any(k.endswith("running_mean") for k in image)
        assert any(k.startswith("camera.encoder.proj.") for k in changed)  # the projection trains
        assert any(k.startswith("head.") for k in changed)


def test_a_second_call_returns_the_cached_file_without_training(pretrained, monkeypatch):
    cfg, path = pretrained
    mtime = path.stat().st_mtime_ns

    def no_training(*a, **k):
        raise AssertionError("trained again")

    monkeypatch.setattr(pretrain, "train", no_training)
    monkeypatch.setattr("lxl.data.synthetic.generate_dataset", no_training)
    t0 = time.perf_counter()
    assert pretrain.ensure_pretrained(cfg) == (path, False)
    assert time.perf_counter() - t0 < 2 and path.stat().st_mtime_ns == mtime
    # the training run's way to it: image.checkpoint=pretrain with this recipe resolves to the same file
    assert pretrain.job_of(cfg).checkpoint == path
    # another recipe or another encoder size is another file
    assert pretrain.job_of(tiny(path.parents[3], cfg.paths.data_dir, "pretrain.epochs=3")).hash != path.parent.name
    assert pretrain.job_of(tiny(path.parents[3], cfg.paths.data_dir, "image.neck_channels=8")).hash != \
        path.parent.name
    # where and how it runs is not part of the hash
    assert pretrain.job_of(tiny(path.parents[3], cfg.paths.data_dir, "pretrain.checkpoint_every=7")).hash == \
        path.parent.name


def test_an_interrupted_pretraining_continues_from_its_checkpoint_to_the_same_weights(tmp_path, data):
    full = tiny(tmp_path / "full", data, "pretrain.checkpoint_every=2")
    path_full, _ = pretrain.ensure_pretrained(full)
    cut = tiny(tmp_path / "cut", data, "pretrain.checkpoint_every=2")
    job = pretrain.job_of(cut)

    def interrupt(step):
        if step == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        pretrain.ensure_pretrained(cut, on_step=interrupt)
    assert not job.checkpoint.exists()
    assert torch.load(job.state, weights_only=True)["step"] == 3  # kept at the stop (not only every 2 steps)
    seen = []
    path_cut, made = pretrain.ensure_pretrained(cut, on_step=seen.append)
    total = torch.load(path_cut, weights_only=True)["meta"]["lxl_pretrain"]["steps"]
    assert made and seen == list(range(4, total + 1))  # continued at step 4, not from the start
    a = torch.load(path_full, weights_only=True)["state_dict"]
    b = torch.load(path_cut, weights_only=True)["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)  # exactly the uninterrupted run's weights
    assert not job.state.exists()


def test_a_second_process_waits_for_the_one_that_trains(pretrained, tmp_path):
    src_cfg, src = pretrained
    cfg = tiny(tmp_path, src_cfg.paths.data_dir)
    job = pretrain.job_of(cfg)
    result = {}
    with pretrain.locked(job.out_dir / pretrain.LOCK_NAME):  # "another process" holds the lock and trains
        waiter = threading.Thread(target=lambda: result.update(r=pretrain.ensure_pretrained(cfg)))
        waiter.start()
        time.sleep(1.0)
        assert waiter.is_alive() and not result  # waiting, not training beside it
        shutil.copy(src, job.checkpoint)  # the other one finishes
    waiter.join(timeout=60)
    assert result["r"] == (job.checkpoint, False)  # found the finished file, trained nothing


class Recorder:
    def __init__(self):
        self.tags = {}

    def set_tags(self, tags):
        self.tags.update(tags)


def test_the_paper_preset_without_a_checkpoint_is_tagged_and_warned_as_not_the_paper_setting(caplog):
    cfg = compose(["experiment=lxl_vod"])
    model = build_model(cfg)
    tracker = Recorder()
    with caplog.at_level(logging.INFO, logger="lxl.harness.pretrain"):
        pretrain.report_encoder(cfg, model, tracker)
    assert tracker.tags["not_paper_setting"] == "image encoder not pretrained"
    assert tracker.tags["image_encoder"] == "random init, trained"
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "NOT THE PAPER'S SETTING" in warnings[0].getMessage()
    small = compose(["experiment=smoke"])
    tags = pretrain.encoder_tags(small, build_model(small))
    assert "not_paper_setting" not in tags and tags["image_encoder"] == "random init, trained"
    radar_only = compose(["experiment=lxl_r_vod"])
    assert pretrain.encoder_tags(radar_only, build_model(radar_only)) == {"image_encoder": "none (radar-only model)"}


def test_the_provenance_line_of_a_pretrained_encoder(pretrained):
    _, path = pretrained
    for norm_eval, how in (("true", "frozen, BN frozen"), ("false", "frozen, BN statistics updating")):
        cfg = compose(["experiment=smoke", f"image.checkpoint={path}", f"image.norm_eval={norm_eval}"])
        tags = pretrain.encoder_tags(cfg, build_model(cfg))
        line = tags["image_encoder"]
        assert line.startswith("lxl-pretrain synthetic 2-D (seed 1000, 8 frames at 242x152, 2 epochs, val 2-D AP ")
        assert line.endswith(f" %), {how}") and tags["image_checkpoint"] == str(path)
    foreign = path.parent / "foreign.pth"
    torch.save({"state_dict": torch.load(path, weights_only=True)["state_dict"]}, foreign)
    cfg = compose(["experiment=smoke", f"image.checkpoint={foreign}"])
    assert pretrain.encoder_tags(cfg, build_model(cfg))["image_encoder"] == \
        f"checkpoint {foreign}, frozen, BN statistics updating"


@pytest.mark.parametrize("override,message", [
    ("pretrain.epochs=0", "pretrain.epochs: expected an integer >= 1, got 0"),
    ("pretrain.data.seed=0", "pretrain.data.seed: expected a seed other than the detector's dataset.synth.seed 0"),
    ("pretrain.flip_prob=2", "pretrain.flip_prob: expected a number in [0, 1], got 2.0"),
    ("pretrain.epoch=3", "pretrain.epoch"),
    ("pretrain.batch_size=two", "pretrain.batch_size"),
])
def test_a_bad_recipe_is_one_line_naming_the_key(override, message, tmp_path, capsys):
    rc = pretrain.main(["experiment=smoke", f"paths.data_dir={tmp_path}", f"paths.cache_dir={tmp_path}", override])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("lxl-pretrain: error: ") and message in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # nothing was written


def test_path_prints_where_the_file_is_without_training(pretrained, capsys):
    cfg, path = pretrained
    ov = ["experiment=smoke", f"paths.data_dir={cfg.paths.data_dir}", f"paths.cache_dir={cfg.paths.cache_dir}", *TINY]
    assert pretrain.main([*ov, "--path"]) == 0
    assert capsys.readouterr().out.strip() == str(path)
    assert pretrain.main(ov) == 0
    out = capsys.readouterr().out
    assert f"{path} (cached; held-out 2-D mAP" in out and f"image.checkpoint={path}" in out


def test_a_training_run_gets_the_file_with_image_checkpoint_pretrain(tmp_path, pretrained, smoke_data, monkeypatch,
                                                                     caplog):
    """lxl-train's task in-process on the smoke preset, the recipe of conf/pretrain.yaml made tiny (LXL_CONF_DIR):
    the file is made on first use, the backbone and neck of the trained model are exactly the file's (frozen, BN
    frozen), the run is tagged, and the stored config names the file (what lxl-eval builds the model from)."""
    from omegaconf import OmegaConf

    from lxl.harness import checkpoint as ckpt
    from lxl.harness.config import check_run_config
    from lxl.harness.evaluate import eval_config
    from lxl.harness.train import run
    from lxl.track.mlflow import runs_of_experiment

    conf = tmp_path / "conf"
    shutil.copytree(config_dir(), conf)
    recipe = OmegaConf.load(conf / "pretrain.yaml")
    p = recipe.pretrain
    p.data.frames, p.epochs, p.batch_size, p.warmup_steps, p.progress = 8, 2, 2, 2, False  # TINY
    p.data.root = str(pretrain.job_of(pretrained[0]).root)  # the tiny pretraining set made already
    OmegaConf.save(recipe, conf / "pretrain.yaml")
    monkeypatch.setenv("LXL_CONF_DIR", str(conf))
    out = tmp_path / "run"
    cfg = compose(["experiment=smoke", "image.checkpoint=pretrain", "image.norm_eval=true", f"paths.root={out}",
                   f"paths.output_dir={out}", f"paths.data_dir={smoke_data}", f"paths.cache_dir={tmp_path}/cache",
                   "trainer.epochs=1", "trainer.visualise_frames=0"])
    job = pretrain.job_of(cfg)
    assert not job.checkpoint.exists()
    with caplog.at_level(logging.INFO):
        run(cfg)
    state = torch.load(job.checkpoint, weights_only=True)["state_dict"]
    last = ckpt.load(out / "checkpoints" / "last.pt")
    model = last["model"]
    assert all(torch.equal(model[f"camera.encoder.{k}"], v) for k, v in state.items())  # after training, too
    stored = OmegaConf.create(last["config"])
    assert stored.image.checkpoint == str(job.checkpoint.resolve())
    ecfg = compose(["checkpoint=x.pt", f"paths.root={out}"], config_name="eval")
    check_run_config(eval_config(ecfg, stored))  # lxl-eval finds the file the model was built from
    r = runs_of_experiment(f"sqlite:///{out}/mlflow.db", "lxl")[0]
    line = r.data.tags["image_encoder"]
    assert line.startswith("lxl-pretrain synthetic 2-D (seed 1000, 8 frames") and line.endswith("frozen, BN frozen")
    assert r.data.params["image.checkpoint"] == "pretrain" and "not_paper_setting" not in r.data.tags
    assert f"image encoder: {line}" in caplog.text


def test_the_sweep_makes_the_file_once_before_its_jobs(smoke_data, tmp_path, monkeypatch):
    from lxl.harness import sweep

    calls = []
    monkeypatch.setattr(pretrain, "ensure_pretrained", lambda cfg, **k: calls.append(cfg) or (tmp_path, True))
    monkeypatch.setenv("LXL_CACHE_DIR", str(tmp_path))
    sweep.prepare(["experiment=smoke", "image.checkpoint=pretrain", f"paths.data_dir={smoke_data}",
                   "view_transform=sampling"])
    assert len(calls) == 1 and calls[0].image.checkpoint == "pretrain"
    sweep.prepare(["experiment=smoke", f"paths.data_dir={smoke_data}"])
    assert len(calls) == 1  # no pretraining asked for, none made


def test_the_pretraining_split_is_its_own():
    """The pretraining set takes the detector's world knobs but its own held-out share (pretrain.data.val_fraction):
    a preset that validates on half its clips (the small preset) does not halve the pretraining set's training part."""
    job = pretrain.job_of(pretrain.compose_pretrain(["experiment=smoke", "dataset.synth.val_fraction=0.5",
                                                     "dataset.synth.road_grade=0.03"]))
    assert job.synth.val_fraction == job.recipe["data"]["val_fraction"] == 0.25
    assert job.synth.road_grade == 0.03  # a world knob still follows the detector's dataset
    assert pretrain.job_of(pretrain.compose_pretrain(["experiment=smoke", "dataset.synth.val_fraction=0.5",
                                                      "dataset.synth.road_grade=0.03",
                                                      "pretrain.data.val_fraction=0.5"])).hash != job.hash
