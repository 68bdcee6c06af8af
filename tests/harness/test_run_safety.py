"""lxl-train never loses a user's data or result: finished runs, foreign folders, locks, signals, umask, one-line
errors, the MLflow store shared by parallel jobs, and TJ4D runs (whose headline region is not VoD's)."""

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lxl.harness import checkpoint as ckpt
from lxl.harness import rundir
from lxl.track.mlflow import runs_of_experiment

PY = sys.executable


def train(args, env, timeout=600):
    return subprocess.run([PY, "-m", "lxl.harness.train", *args], env=env, capture_output=True, text=True,
                          timeout=timeout)


def smoke(out, data, *extra, root=None):
    return ["experiment=smoke", f"paths.root={root or out}", f"paths.output_dir={out}", f"paths.data_dir={data}",
            *extra]


def uri(root):
    return f"sqlite:///{root}/mlflow.db"


def digest(folder: Path) -> dict[str, str]:
    """md5 of every file under a folder (hidden ones included; not lxl's lock file, which holds the PID of the
    last process that looked)."""
    return {str(p.relative_to(folder)): hashlib.md5(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != rundir.LOCK_FILE}


def one_line_error(p, *needles):
    """Exit status 2, exactly one non-empty line on stderr, naming what it must, and no traceback anywhere."""
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert p.returncode == 2, (p.returncode, p.stdout[-2000:], p.stderr[-2000:])
    assert len(lines) == 1, p.stderr
    assert "Traceback" not in p.stdout + p.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def finished(tmp_path_factory, smoke_data, lxl_env):
    """A finished smoke run (2 steps) and its store root."""
    root = tmp_path_factory.mktemp("finished")
    out = root / "run"
    p = train(smoke(out, smoke_data, "trainer.max_steps=2", "trainer.visualise_frames=0", root=root), lxl_env)
    assert p.returncode == 0, p.stderr[-3000:]
    return root, out, p.stdout


def test_the_end_of_a_run_says_where_everything_is(finished):
    root, out, text = finished
    runs = runs_of_experiment(uri(root), "lxl")
    assert len(runs) == 1
    for needle in ("entire_area", "roi", "Pedestrian", "mAP", "best epoch: 1", f"run folder: {out}",
                   f"MLflow run: {runs[0].info.run_id}", f"#/experiments/{runs[0].info.experiment_id}",
                   "--workers 1"):
        assert needle in text, needle
    final = json.loads((out / "final_metrics.json").read_text())
    assert final["meta"]["valid_box_filter"] is True and runs[0].data.tags["valid_box_filter"] == "True"


def test_a_second_run_into_a_used_folder_is_refused_and_touches_nothing(finished, smoke_data, lxl_env):
    root, out, _ = finished
    before = digest(out)
    p = train(smoke(out, smoke_data, "trainer.max_steps=2", root=root), lxl_env)
    one_line_error(p, "paths.output_dir", str(out), "resume=true")
    assert digest(out) == before
    assert [r.info.status for r in runs_of_experiment(uri(root), "lxl")] == ["FINISHED"]


def test_resume_with_another_configuration_leaves_the_finished_run_alone(finished, smoke_data, lxl_env):
    root, out, _ = finished
    before = digest(out)
    p = train(smoke(out, smoke_data, "trainer.max_steps=2", "resume=true", "seed=5", root=root), lxl_env)
    one_line_error(p, "resume=true", "config hash")
    assert digest(out) == before  # not even Hydra's record of the run (.hydra/) was rewritten
    assert [r.info.status for r in runs_of_experiment(uri(root), "lxl")] == ["FINISHED"]


def test_resume_of_a_finished_run_does_nothing(finished, smoke_data, lxl_env):
    root, out, _ = finished
    ckpts = {k: v for k, v in digest(out).items() if not k.startswith(".hydra") and k != "train.log"}
    p = train(smoke(out, smoke_data, "trainer.max_steps=2", "trainer.visualise_frames=0", "resume=true",
                    root=root), lxl_env)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "nothing to do" in p.stdout
    assert {k: v for k, v in digest(out).items() if k in ckpts} == ckpts
    assert [r.info.status for r in runs_of_experiment(uri(root), "lxl")] == ["FINISHED"]


def test_the_skip_message_names_the_override_that_trains_again(finished, tmp_path, smoke_data, lxl_env):
    root, _, _ = finished
    run_id = runs_of_experiment(uri(root), "lxl")[0].info.run_id
    again = smoke(tmp_path / "again", smoke_data, "trainer.max_steps=2", "trainer.visualise_frames=0", root=root)
    p = train(again, lxl_env)
    assert p.returncode == 0, p.stderr[-2000:]
    assert f"lxl-train: skipped: MLflow run {run_id} already FINISHED with this configuration" in p.stdout
    assert "to train it again anyway, add tracking.skip_finished=false" in p.stdout
    assert not (tmp_path / "again" / "final_metrics.json").exists()
    p = train([*again, "tracking.skip_finished=false"], lxl_env)  # what it says, done: it trains
    assert p.returncode == 0, p.stderr[-2000:]
    assert (tmp_path / "again" / "final_metrics.json").is_file()
    assert len(runs_of_experiment(uri(root), "lxl")) == 2


def test_a_folder_lxl_did_not_create_is_refused(tmp_path, smoke_data, lxl_env):
    mine = tmp_path / "my_project"
    mine.mkdir()
    (mine / "notes.txt").write_text("precious\n")
    before = digest(mine)
    p = train(smoke(mine, smoke_data, "trainer.max_steps=1", root=tmp_path), lxl_env)
    one_line_error(p, "paths.output_dir", str(mine), "not an lxl run folder")
    assert digest(mine) == before and sorted(x.name for x in mine.iterdir()) == ["notes.txt"]


def test_a_folder_in_use_is_refused_with_the_pid(tmp_path, smoke_data, lxl_env):
    out = tmp_path / "busy"
    rundir.lock(out)  # this process writes there
    try:
        p = train(smoke(out, smoke_data, "trainer.max_steps=1", root=tmp_path), lxl_env)
    finally:
        rundir.release(out)
    one_line_error(p, "in use by PID", str(os.getpid()))
    assert sorted(x.name for x in out.iterdir()) == [rundir.LOCK_FILE]


@pytest.mark.parametrize("override,needle", [
    ("trainer.precision=fp8", "trainer.precision"),
    ("trainer.final_checkpoint=worst", "trainer.final_checkpoint"),
    ("trainer.batch_size=0", "trainer.batch_size"),
    ("trainer.eval_batch_size=0", "trainer.eval_batch_size"),
    ("trainer.epochs=0", "trainer.epochs"),
    ("trainer.max_steps=-1", "trainer.max_steps"),
    ("trainer.num_workers=-2", "trainer.num_workers"),
    ("trainer.grad_clip=0", "trainer.grad_clip"),
    ("trainer.device=tpu", "trainer.device"),
    ("trainer.distance_bins=[0,50,25]", "trainer.distance_bins"),
    ("image.checkpoint=/nonexistent/yolox_s.pth", "image.checkpoint"),
    ("grid.pillar_size=[0.6,0.6]", "grid.pillar_size"),
])
def test_configuration_mistakes_are_one_line(tmp_path, smoke_data, lxl_env, override, needle):
    t0 = time.time()
    p = train(smoke(tmp_path / "run", smoke_data, override), lxl_env)
    one_line_error(p, needle, "expected")
    assert time.time() - t0 < 60  # refused up front, not after loading data and building the model
    assert not (tmp_path / "run" / "checkpoints").exists()


def test_a_real_dataset_that_does_not_exist_is_one_line(tmp_path, smoke_data, lxl_env):
    p = train(smoke(tmp_path / "run", smoke_data, "dataset=vod", f"dataset.root={tmp_path}/nowhere"), lxl_env)
    one_line_error(p, "dataset.root", "nowhere")
    assert not (tmp_path / "nowhere").exists()


def test_sigterm_stops_cleanly_and_resume_continues_exactly(tmp_path, smoke_data, lxl_env):
    ref = tmp_path / "ref"
    assert train(smoke(ref, smoke_data, "trainer.visualise_frames=0"), lxl_env).returncode == 0
    out = tmp_path / "stopped"
    args = smoke(out, smoke_data, "trainer.visualise_frames=0", "trainer.checkpoint_every=100")
    proc = subprocess.Popen([PY, "-m", "lxl.harness.train", *args], env=lxl_env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    last = out / "checkpoints" / "last.pt"
    deadline = time.time() + 300
    while not last.exists() and time.time() < deadline:  # the end of epoch 1 (5 steps) writes last.pt
        assert proc.poll() is None, "the run ended before it could be stopped"
        time.sleep(0.05)
    # stopped at once: epoch 2's five smoke steps took under 0.5 s on an AVX512 EPYC, so a pause here let the run
    # finish its last epoch before the signal; stopped between step 5 and 10 (a step inside epoch 2 where the
    # machine is slow enough, the end of epoch 1 otherwise), the resumed run must end with the reference's weights
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, stderr[-2000:]
    assert "Traceback" not in stdout + stderr and "KILLED" in stderr and "resume=true" in stderr
    runs = runs_of_experiment(uri(out), "lxl")
    assert [r.info.status for r in runs] == ["KILLED"]
    step = ckpt.load(last)["global_step"]
    assert 5 <= step < 10
    p = train(args + ["resume=true"], lxl_env)
    assert p.returncode == 0, p.stderr[-3000:]
    import torch

    a = torch.load(ref / "checkpoints" / "last.pt", weights_only=True)
    b = torch.load(last, weights_only=True)
    assert a["global_step"] == b["global_step"] == 10
    for k, v in a["model"].items():  # the stopped-and-continued run ends with the uninterrupted run's weights
        assert torch.equal(b["model"][k], v), k
    runs = runs_of_experiment(uri(out), "lxl")
    assert [r.info.status for r in runs] == ["FINISHED"]  # the KILLED run was continued, not duplicated


def test_files_follow_the_umask(tmp_path):
    code = (
        "import os, sys, torch\n"
        "os.umask(int(sys.argv[2], 8))\n"
        "from pathlib import Path\n"
        "from lxl.io import write_json_atomic, write_text_atomic\n"
        "from lxl.harness.checkpoint import save_atomic\n"
        "d = Path(sys.argv[1])\n"
        "write_json_atomic(d / 'a.json', {'x': 1}); write_text_atomic(d / 'b.md', 'x')\n"
        "save_atomic({'w': torch.zeros(2)}, d / 'c.pt')\n"
    )
    for mask, mode in (("022", 0o644), ("027", 0o640), ("002", 0o664)):
        d = tmp_path / mask
        d.mkdir()
        subprocess.run([PY, "-c", code, str(d), mask], check=True)
        assert {p.name: p.stat().st_mode & 0o777 for p in d.iterdir()} == {n: mode for n in ("a.json", "b.md", "c.pt")}


def test_a_run_writes_files_with_the_umask(finished):
    _, out, _ = finished
    mask = 0o022
    old = os.umask(mask)
    os.umask(old)
    want = 0o666 & ~old
    for rel in ("final_metrics.json", "checkpoints/last.pt", "checkpoints/best.pt", "config_resolved.yaml"):
        assert (out / rel).stat().st_mode & 0o777 == want, rel
    assert all(p.stat().st_mode & 0o777 == want for p in (out / "predictions").iterdir())


@pytest.mark.slow
def test_a_joblib_multirun_records_every_job(tmp_path, smoke_data, lxl_env):
    """The README's multirun: 4 joblib jobs start together on a fresh store and all 4 runs end FINISHED (the
    store is created once, under a lock)."""
    out = tmp_path / "multi"
    p = train(["-m", *smoke(out, smoke_data, "trainer.max_steps=1", "trainer.visualise_frames=0",
                            "trainer.distance_bins=null", "trainer.tag_key=null", "seed=0,1,2,3",
                            "hydra/launcher=joblib", "hydra.launcher.n_jobs=4", root=tmp_path)], lxl_env, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    runs = runs_of_experiment(uri(tmp_path), "lxl")
    assert sorted(r.data.params["seed"] for r in runs) == ["0", "1", "2", "3"]
    assert [r.info.status for r in runs] == ["FINISHED"] * 4


def test_a_multirun_into_used_folders_is_refused(finished, smoke_data, lxl_env, tmp_path):
    root, out, _ = finished
    sweep = out.parent
    before = digest(out)
    p = train(["-m", *smoke(sweep, smoke_data, "trainer.max_steps=1", "seed=0,1", root=root)], lxl_env)
    one_line_error(p, "paths.output_dir", "holds runs")
    assert digest(out) == before


@pytest.mark.slow
def test_tj4d_trains_and_picks_its_best_checkpoint_by_its_own_region(tmp_path, lxl_env):
    """TJ4D results have within_50m / within_70m / all (no entire_area): training selects by within_70m."""
    out = tmp_path / "tj4d"
    p = train(["experiment=smoke", "dataset=tj4d_synth", "grid=tj4d", "grid.pillar_size=[0.32,0.32]",
               f"paths.root={tmp_path}",
               f"paths.output_dir={out}", f"paths.data_dir={tmp_path}/data", "dataset.synth.image_size=[320,240]",
               "dataset.image_scale=0.5", "trainer.max_steps=3", "trainer.epochs=2"], lxl_env)
    assert p.returncode == 0, p.stderr[-3000:]
    final = json.loads((out / "final_metrics.json").read_text())
    assert {"within_50m", "within_70m", "all"} <= set(final) and "entire_area" not in final
    assert set(final["meta"]["classes"]) == {"Car", "Pedestrian", "Cyclist", "Truck"}
    c = ckpt.load(out / "checkpoints" / "best.pt")
    assert c["best_epoch"] >= 1 and c["best_metric"] >= 0
    assert "within_70m" in p.stdout  # the closing table


@pytest.fixture()
def small_disk(tmp_path):
    """A 3 MB tmpfs mounted for the test (needs root and the mount syscall; skipped otherwise), unmounted after."""
    if os.geteuid() != 0:
        pytest.skip("a full disk is tested on a tmpfs, which only root can mount")
    mnt = tmp_path / "small_disk"
    mnt.mkdir()
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if p.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {p.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_a_disk_that_fills_during_training_is_one_line_and_a_failed_run(small_disk, tmp_path, smoke_data, lxl_env):
    out = small_disk / "run"
    # the store beside (so that the FAILED record can be read), the run folder on the small disk, which the
    # checkpoints (about 1 MB each, every epoch) fill during training
    p = train(smoke(out, smoke_data, "trainer.epochs=6", "trainer.visualise_frames=0", root=tmp_path), lxl_env)
    line = one_line_error(p, "no space left on ", " while writing ")
    assert line.startswith("lxl-train: error: no space left on "), line
    assert str(small_disk) in line
    runs = runs_of_experiment(uri(tmp_path), "lxl")
    assert len(runs) == 1 and runs[0].info.status == "FAILED"
    left = [q.name for q in small_disk.rglob("*") if q.is_file()]
    assert not [n for n in left if n.endswith(".tmp")], left  # no half-written file
    for name in left:  # what is there is complete: every checkpoint loads
        if name.endswith(".pt"):
            ckpt.load(next(small_disk.rglob(name)))


def test_the_atomic_writers_turn_a_full_disk_into_one_line_and_leave_no_temporary_file(tmp_path, monkeypatch):
    import errno as errno_mod
    import tempfile

    from lxl.errors import NoSpaceError, is_disk_full
    from lxl.io import write_text_atomic

    real = tempfile.mkstemp

    def full_disk_mkstemp(*a, **k):  # the temporary file is made, but its writes go to /dev/full (ENOSPC)
        fd, name = real(*a, **k)
        os.close(fd)
        return os.open("/dev/full", os.O_WRONLY), name

    monkeypatch.setattr(tempfile, "mkstemp", full_disk_mkstemp)
    target = tmp_path / "out.json"
    with pytest.raises(NoSpaceError) as info:
        write_text_atomic(target, "x" * 100_000)
    assert str(info.value) == f"no space left on {tmp_path} while writing out.json"
    assert info.value.errno == errno_mod.ENOSPC and is_disk_full(info.value)
    assert list(tmp_path.iterdir()) == []  # neither the target nor a temporary file
    assert not is_disk_full(RuntimeError("some other failure"), tmp_path)  # this disk has room
    assert is_disk_full(OSError(errno_mod.EDQUOT, "Disk quota exceeded"))
    assert not is_disk_full(OSError(errno_mod.EACCES, "Permission denied"))
