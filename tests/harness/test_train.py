"""lxl-train end to end at the smoke preset: outputs, MLflow, exact resume after SIGKILL, failures, DDP."""

import json
import subprocess
import sys

import pytest
import torch

from lxl.harness import checkpoint as ckpt
from lxl.testing import kill_at_step
from lxl.track.mlflow import runs_of_experiment

PY = sys.executable


def train(args, env, timeout=600, check=True):
    p = subprocess.run([PY, "-m", "lxl.harness.train", *args], env=env, capture_output=True, text=True, timeout=timeout)
    if check and p.returncode != 0:
        raise AssertionError(
            f"lxl-train {' '.join(args)} failed ({p.returncode}):\n{p.stdout[-3000:]}\n{p.stderr[-5000:]}")
    return p


def smoke_args(out, data, *extra):
    # paths.root: where the MLflow store lives (by default one store, outputs/mlflow.db, for every command)
    return ["experiment=smoke", f"paths.root={out}", f"paths.output_dir={out}", f"paths.data_dir={data}", *extra]


def uri(out):
    return f"sqlite:///{out}/mlflow.db"


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory, smoke_data, lxl_env):
    out = tmp_path_factory.mktemp("run") / "a"
    train(smoke_args(out, smoke_data), lxl_env)
    return out


def test_a_run_writes_everything_under_its_output_dir(smoke_run):
    out = smoke_run
    for rel in ("checkpoints/last.pt", "checkpoints/best.pt", "final_metrics.json", "config_resolved.yaml",
                ".hydra/config.yaml", "train.log", "mlflow.db", "vis/00009_image.png", "vis/00009_bev.png"):
        assert (out / rel).is_file(), rel
    preds = sorted(p.name for p in (out / "predictions").iterdir())
    assert preds == ["00009.txt", "00010.txt", "00011.txt"]  # one file per validation frame, empty ones too
    final = json.loads((out / "final_metrics.json").read_text())
    for region in ("entire_area", "roi", "dist_0_25", "lighting_standard"):
        assert {"Car_3d", "Car_bev", "Pedestrian_3d", "Cyclist_bev", "mAP_3d", "mAP_bev"} <= set(final[region])
    assert final["meta"]["ap_formula"] and "loss/loss" in final["losses"] and final["epochs"] == 2
    assert not list(out.rglob("*.tmp"))


def test_the_run_is_tracked_in_mlflow(smoke_run):
    runs = runs_of_experiment(uri(smoke_run), "lxl")
    assert len(runs) == 1
    r = runs[0]
    assert r.info.status == "FINISHED"
    p = r.data.params
    assert p["view_transform"] == "lxl_occupancy" and p["choice/view_transform"] == "lxl_occupancy"
    assert p["choice/experiment"] == "smoke" and p["seed"] == "0" and int(p["params/total"]) > 1000
    assert p["grid.pcr"].startswith("[0.0, -25.6")
    assert r.data.tags["git_commit"] and r.data.tags["config_hash"]
    m = r.data.metrics
    assert {"final/entire_area/mAP_3d", "final/roi/Car_bev", "val/entire_area/Pedestrian_3d",
            "train/loss", "epoch/loss"} <= set(m)
    from mlflow.tracking import MlflowClient

    arts = {a.path for a in MlflowClient(uri(smoke_run)).list_artifacts(r.info.run_id)}
    assert {"config_resolved.yaml", "final_metrics.json", "checkpoints", "predictions", "vis"} <= arts


def test_checkpoints_load_weights_only(smoke_run):
    c = torch.load(smoke_run / "checkpoints" / "last.pt", map_location="cpu", weights_only=True)
    assert {"model", "optimizer", "scheduler", "rng", "epoch", "global_step", "config_hash"} <= set(c)
    assert c["epoch"] == 2 and c["global_step"] == 10


def test_checkpoints_carry_the_feature_statistics(smoke_run, smoke_data, lxl_env, monkeypatch):
    """lxl-predict / lxl-export need the train split's normalisation away from the dataset: the checkpoint holds
    the statistics the run normalised with."""
    from lxl.api import compose
    from lxl.data.pipeline import feature_stats

    monkeypatch.setenv("LXL_CACHE_DIR", lxl_env["LXL_CACHE_DIR"])
    c = torch.load(smoke_run / "checkpoints" / "best.pt", map_location="cpu", weights_only=True)
    stored = json.loads(c["feature_stats"])
    ref = feature_stats(compose(["experiment=smoke", f"paths.data_dir={smoke_data}"]))
    assert stored["mean"] == ref["mean"] and stored["std"] == ref["std"]
    assert any(v != 0 for v in stored["mean"].values())


def test_same_seed_same_metrics(smoke_run, tmp_path, smoke_data, lxl_env):
    out = tmp_path / "b"
    train(smoke_args(out, smoke_data), lxl_env)
    a = json.loads((smoke_run / "final_metrics.json").read_text())
    b = json.loads((out / "final_metrics.json").read_text())
    assert a["entire_area"] == b["entire_area"] and a["losses"] == b["losses"]


def test_resume_after_sigkill_is_exact(smoke_run, tmp_path, smoke_data, lxl_env):
    out = tmp_path / "killed"
    args = smoke_args(out, smoke_data)
    proc = subprocess.Popen([PY, "-m", "lxl.harness.train", *args], env=lxl_env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    last = out / "checkpoints" / "last.pt"
    step = kill_at_step(proc, last, 7)  # mid-epoch 2, after a few optimiser steps
    assert 7 <= step < 10
    train(args + ["resume=true"], lxl_env)
    ref = torch.load(smoke_run / "checkpoints" / "last.pt", weights_only=True)
    got = torch.load(last, weights_only=True)
    assert got["global_step"] == ref["global_step"] == 10
    for k, v in ref["model"].items():
        assert torch.equal(got["model"][k], v), k
    a = json.loads((smoke_run / "final_metrics.json").read_text())
    b = json.loads((out / "final_metrics.json").read_text())
    assert a["entire_area"] == b["entire_area"] and a["roi"] == b["roi"]
    runs = runs_of_experiment(uri(out), "lxl")
    assert len(runs) == 1 and runs[0].info.status == "FINISHED"  # the resumed run continued its MLflow run


def test_resume_refuses_another_configuration(smoke_run, lxl_env, smoke_data):
    p = train(smoke_args(smoke_run, smoke_data, "resume=true", "seed=5"), lxl_env, check=False)
    assert p.returncode == 2 and "resume=true: expected the configuration that wrote" in p.stderr


def test_a_failing_run_is_recorded_failed(tmp_path, lxl_env, smoke_data):
    out = tmp_path / "fail"
    p = train(smoke_args(out, smoke_data, "dataset.synth=null", "dataset.image_size=[1936,1216]",
                         f"dataset.root={tmp_path}/nowhere"), lxl_env, check=False)
    assert p.returncode == 2
    runs = runs_of_experiment(uri(out), "lxl")
    assert len(runs) == 1 and runs[0].info.status == "FAILED"
    assert "ConfigError" in runs[0].data.tags["error"] and "nowhere" in runs[0].data.tags["error"]


def test_multirun_goes_on_after_a_failing_job(tmp_path, lxl_env, smoke_data):
    out = tmp_path / "multi"
    # job 1 (batch size 0) raises inside the training; job 0 must still run and the sweep exit 0
    p = train(["-m", *smoke_args(out, smoke_data, "trainer.max_steps=2", "trainer.batch_size=2,0",
                                 "trainer.visualise_frames=0")], lxl_env, check=False)
    assert p.returncode == 0, p.stderr[-3000:]
    runs = {r.data.params["trainer.batch_size"]: r for r in runs_of_experiment(uri(out), "lxl")}
    assert runs["2"].info.status == "FINISHED"
    assert runs["0"].info.status == "FAILED" and "batch_size" in runs["0"].data.tags["error"]
    assert (out / "0" / "final_metrics.json").exists() and (out / "1" / "error.txt").exists()


@pytest.mark.slow
def test_ddp_two_ranks(tmp_path, lxl_env, smoke_data):
    out = tmp_path / "ddp"
    env = dict(lxl_env, OMP_NUM_THREADS="1")
    p = subprocess.run(
        [PY, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m", "lxl.harness.train",
         *smoke_args(out, smoke_data, "trainer.max_steps=3", "trainer.visualise_frames=0")],
        env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-4000:]
    c = ckpt.load(out / "checkpoints" / "last.pt")
    # 9 training frames over 2 ranks at batch 2: 3 steps per epoch, so 3 steps end the first epoch
    assert c["global_step"] == 3 and c["epoch"] == 1
    assert (out / "final_metrics.json").is_file()
    runs = runs_of_experiment(uri(out), "lxl")
    assert len(runs) == 1 and runs[0].info.status == "FINISHED"  # rank 0 alone logs
    assert not [d for d in out.iterdir() if d.is_dir() and d.name.isdigit()]  # one run dir for all ranks


def test_lxl_eval_reproduces_the_final_metrics(smoke_run, tmp_path, lxl_env):
    out = tmp_path / "eval"
    p = subprocess.run([PY, "-m", "lxl.harness.evaluate", f"checkpoint={smoke_run}/checkpoints/best.pt",
                        f"paths.output_dir={out}", f"paths.root={out}"], env=lxl_env, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "entire_area" in p.stdout or "Entire" in p.stdout  # the official table is printed
    a = json.loads((smoke_run / "final_metrics.json").read_text())
    b = json.loads((out / "final_metrics.json").read_text())
    assert a["entire_area"] == b["entire_area"] and a["roi"] == b["roi"]
    assert sorted(x.name for x in (out / "predictions").iterdir()) == ["00009.txt", "00010.txt", "00011.txt"]
    for f in ("00009.txt", "00010.txt"):
        assert (out / "predictions" / f).read_text() == (smoke_run / "predictions" / f).read_text()
    runs = runs_of_experiment(f"sqlite:///{out}/mlflow.db", "lxl_eval")
    assert len(runs) == 1 and runs[0].info.status == "FINISHED" and runs[0].data.tags["kind"] == "eval"
    assert "final/entire_area/mAP_3d" in runs[0].data.metrics


def test_the_final_evaluation_reuses_the_best_epochs_predictions_and_equals_lxl_eval(tmp_path, smoke_data, lxl_env):
    out = tmp_path / "r"
    p = train(smoke_args(out, smoke_data, "trainer.val_every=0"), lxl_env)  # validated after the last epoch only
    log = p.stdout + p.stderr + (out / "train.log").read_text()
    assert "final evaluation: the predictions of epoch 2, the best checkpoint's" in log
    ev = tmp_path / "eval"
    q = subprocess.run([PY, "-m", "lxl.harness.evaluate", f"checkpoint={out}/checkpoints/best.pt",
                        f"paths.output_dir={ev}", f"paths.root={ev}"], env=lxl_env, capture_output=True, text=True,
                       timeout=600)
    assert q.returncode == 0, q.stderr[-3000:]
    a = json.loads((out / "final_metrics.json").read_text())
    b = json.loads((ev / "final_metrics.json").read_text())
    assert a["entire_area"] == b["entire_area"] and a["roi"] == b["roi"]
    for f in sorted(x.name for x in (out / "predictions").iterdir()):
        assert (ev / "predictions" / f).read_text() == (out / "predictions" / f).read_text()


def test_final_checkpoint_last_evaluates_the_end_not_the_best_validation(tmp_path, smoke_data, lxl_env):
    """Validated after every epoch with trainer.final_checkpoint=last: the kept checkpoint is the last epoch's and
    the final evaluation reuses that epoch's predictions, whatever the epochs' scores."""
    out = tmp_path / "r"
    p = train(smoke_args(out, smoke_data, "trainer.val_every=1", "trainer.final_checkpoint=last"), lxl_env)
    assert p.returncode == 0, p.stderr[-3000:]
    log = p.stdout + p.stderr + (out / "train.log").read_text()
    assert "final evaluation: the predictions of epoch 2, the best checkpoint's" in log
    final = json.loads((out / "final_metrics.json").read_text())
    assert final["best_epoch"] == final["epochs"] == 2
    assert ckpt.load(out / "checkpoints" / "best.pt")["best_epoch"] == 2


def test_keeps_checkpoint_best_and_last():
    from lxl.harness.trainer import keeps_checkpoint

    scores = [4.0, 7.0, 5.0, 6.0]  # validations in order
    for mode, want in (("best", [0, 1]), ("last", [0, 1, 2, 3])):
        best, kept = -1.0, []
        for i, x in enumerate(scores):
            if keeps_checkpoint(x, best, mode):
                best = x
                kept.append(i)
        assert kept == want, mode


def test_lxl_eval_refuses_an_override_that_conflicts_with_the_checkpoint(smoke_run, tmp_path, lxl_env):
    from omegaconf import OmegaConf

    theirs = OmegaConf.create(ckpt.load(smoke_run / "checkpoints" / "best.pt")["config"]).view_transform.name
    other = "lss_splat" if theirs != "lss_splat" else "sampling"
    out = tmp_path / "eval"
    p = subprocess.run([PY, "-m", "lxl.harness.evaluate", f"checkpoint={smoke_run}/checkpoints/best.pt",
                        f"view_transform={other}", f"paths.output_dir={out}", f"paths.root={out}"], env=lxl_env,
                       capture_output=True, text=True, timeout=600)
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert p.returncode == 2 and len(lines) == 1, p.stderr[-3000:]
    assert lines[0].startswith("lxl-eval: error: view_transform: expected the checkpoint's value "
                               f"'{theirs}' or no override"), lines[0]
    assert f"got '{other}'" in lines[0] and "best.pt" in lines[0]
    assert not (out / "final_metrics.json").exists() and not (out / "mlflow.db").exists()  # nothing evaluated


def test_eval_overrides_that_agree_with_the_checkpoint_or_are_evals_own_pass(smoke_run):
    from omegaconf import OmegaConf

    from lxl.api import compose
    from lxl.harness.evaluate import conflicting_overrides, eval_config

    stored = OmegaConf.create(ckpt.load(smoke_run / "checkpoints" / "best.pt")["config"])
    vt, lr = stored.view_transform.name, stored.optim.optimizer.lr
    own = ["split=train", "trainer.device=cpu", "trainer.eval_batch_size=3", "tracking.experiment=x",
           f"view_transform={vt}", f"optim.optimizer.lr={lr}", "evaluation.exact_iou=true"]
    cfg = compose(["experiment=smoke", *own], config_name="eval")
    assert conflicting_overrides(cfg, eval_config(cfg, stored), own) == []
    bad = [f"optim.optimizer.lr={lr * 2}", "trainer.max_steps=7", "~head"]
    cfg = compose(["experiment=smoke", *bad[:2]], config_name="eval")
    clash = conflicting_overrides(cfg, eval_config(cfg, stored), bad)
    assert [c[0] for c in clash] == ["optim.optimizer.lr", "trainer.max_steps", "head"]
    assert clash[0][1:] == (str(lr * 2), str(lr)) and clash[2][1] == "(deleted)"


@pytest.mark.parametrize("arg,needle", [(None, "checkpoint: expected the path of a checkpoint"),
                                        ("checkpoint={tmp}/nope.pt", "nope.pt: no such checkpoint"),
                                        ("checkpoint={tmp}", "an existing checkpoint file"),
                                        ("checkpoint={tmp}/junk.pt", "an lxl checkpoint")])
def test_lxl_eval_checkpoint_mistakes_are_one_line(tmp_path, lxl_env, arg, needle):
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    args = [arg.format(tmp=tmp_path)] if arg else []
    p = subprocess.run([PY, "-m", "lxl.harness.evaluate", *args, f"paths.output_dir={tmp_path}/out",
                        f"paths.root={tmp_path}"],
                       env=lxl_env, capture_output=True, text=True, timeout=120)
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert p.returncode == 2 and len(lines) == 1 and needle in lines[0], p.stderr
    assert "Traceback" not in p.stdout + p.stderr


def test_version_and_help_name_lxl(lxl_env):
    from lxl import __version__

    for mod in ("lxl.harness.train", "lxl.harness.evaluate"):
        p = subprocess.run([PY, "-m", mod, "--version"], env=lxl_env, capture_output=True, text=True, timeout=60)
        assert p.returncode == 0 and p.stdout.strip() == f"lxl {__version__}"
    p = subprocess.run([PY, "-m", "lxl.harness.train", "--help"], env=lxl_env, capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 0 and "lxl-train" in p.stdout and f"lxl {__version__}" in p.stdout
    assert "powered by Hydra" not in p.stdout
