"""Run folders: never write into a folder lxl did not create, never over a finished run, one process at a time.

Rules for ``paths.output_dir`` (checked before anything is written there):

* a missing or empty folder is made a run folder;
* a folder that holds a run (``checkpoints/``, ``predictions/`` or ``final_metrics.json``) is only continued
  with ``resume=true``; without it the command stops with one line (the earlier run stays as it is);
* a non-empty folder that is not an lxl/Hydra run folder (no ``.hydra/``, no lock file) is refused: it is
  somebody's data;
* a run folder is locked (``fcntl.flock`` on ``.lxl.lock``, released by the OS when the process ends, even when
  it is killed) by the process writing it; a second process gets "in use by PID ...".

For a single run the Hydra callback :class:`OutputDirGuard` applies the rules in ``on_run_start``, i.e. before
Hydra writes ``.hydra/`` and the log into the folder. For a multirun it checks the sweep folder in
``on_multirun_start``; each job then checks and locks its own sub-folder inside the task (:func:`claim`), where a
refusal is recorded as a FAILED job and the other jobs go on.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

LOCK_FILE = ".lxl.lock"
RESULT_MARKERS = ("checkpoints", "predictions", "final_metrics.json")
RUN_MARKERS = (".hydra", LOCK_FILE)
FIELD = "paths.output_dir"

_held: dict[str, object] = {}  # resolved folder -> open lock file (kept open for the life of the process)


class RunDirError(Exception):
    """A user-facing, one-line refusal (the folder and what was expected)."""


def is_main_rank() -> bool:
    """False on the non-zero ranks of a torchrun job (rank 0 guards the shared folder for all)."""
    return os.environ.get("RANK", "0") == "0"


def holds_results(folder: Path) -> bool:
    return any((folder / m).exists() for m in RESULT_MARKERS)


def holds_job_results(folder: Path) -> bool:
    """Whether a sweep folder holds a job folder with results (``<folder>/<n>/checkpoints`` ...)."""
    return folder.is_dir() and any(d.is_dir() and holds_results(d) for d in folder.iterdir())


def check(folder: str | Path, resume: bool, multirun: bool = False, field: str = FIELD) -> Path:
    """Apply the rules above to ``folder`` (a run folder, or with ``multirun`` a sweep folder of job folders)."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise RunDirError(f"{field} {folder}: is a file; expected a folder for the run's outputs")
    if not folder.exists() or not any(folder.iterdir()):
        return folder
    used = holds_job_results(folder) if multirun else holds_results(folder)
    ours = any((folder / m).exists() for m in RUN_MARKERS) or (multirun and (folder / "multirun.yaml").exists())
    if multirun and not ours:
        ours = any((d / ".hydra").is_dir() for d in folder.iterdir() if d.is_dir())
    if not ours:
        raise RunDirError(f"{field} {folder}: a non-empty folder that is not an lxl run folder; expected a new or "
                          f"empty folder (lxl does not write into folders it did not create)")
    if used and not resume:
        what = "runs" if multirun else "a run"
        raise RunDirError(f"{field} {folder}: holds {what} already (checkpoints, predictions, final_metrics.json); "
                          f"expected a new folder: pass resume=true to continue, or choose another {field}")
    return folder


def lock(folder: str | Path, field: str = FIELD) -> None:
    """Take the folder's lock for the life of this process (a no-op if this process holds it already)."""
    folder = Path(folder)
    key = str(folder.resolve())
    if key in _held:
        return
    folder.mkdir(parents=True, exist_ok=True)
    f = open(folder / LOCK_FILE, "a+")  # noqa: SIM115  (kept open: the lock lives as long as the file is open)
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        pid = f.read().strip() or "?"
        f.close()
        raise RunDirError(f"{field} {folder}: in use by PID {pid} (another lxl command writes there); wait for it "
                          f"to end or choose another {field}") from None
    f.seek(0)
    f.truncate()
    f.write(f"{os.getpid()}\n")
    f.flush()
    _held[key] = f


def release(folder: str | Path) -> None:
    f = _held.pop(str(Path(folder).resolve()), None)
    if f is not None:
        fcntl.flock(f, fcntl.LOCK_UN)
        f.close()


def claim(folder: str | Path, resume: bool) -> Path:
    """Check and lock a run folder (rank 0 only); raises :class:`RunDirError`."""
    folder = Path(folder)
    if not is_main_rank() or str(folder.resolve()) in _held:
        return folder
    check(folder, resume)
    lock(folder)
    return folder


def check_resumable(folder: Path, config: DictConfig) -> None:
    """``resume=true`` over a folder whose checkpoint another configuration wrote is refused before Hydra
    rewrites the folder's ``.hydra/`` record of the earlier run."""
    from omegaconf import OmegaConf

    from lxl.harness import checkpoint as ckpt
    from lxl.harness.config import config_hash, resume_mismatch

    last = ckpt.last_path(folder)
    if last.is_file():
        task = OmegaConf.to_container(config, resolve=False)
        task.pop("hydra", None)  # the task's config, as the run itself hashes it (Hydra's node does not resolve yet)
        stored, current = ckpt.load(last).get("config_hash"), config_hash(OmegaConf.create(task))
        if stored != current:
            raise resume_mismatch(last, stored, current)


def _refuse(e: Exception) -> None:
    import sys

    print(f"lxl: error: {e}", file=sys.stderr)
    raise SystemExit(2)


class OutputDirGuard(Callback):
    """Hydra callback (``hydra.callbacks.output_guard`` in ``conf/train.yaml``): the rules above, applied before
    Hydra writes into the folder. Refusals print one line and exit with status 2."""

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        if not is_main_rank():
            return
        try:
            folder = claim(config.hydra.run.dir, bool(config.get("resume", False)))
            if config.get("resume", False):
                check_resumable(folder, config)
        except (RunDirError, ValueError) as e:
            release(config.hydra.run.dir)
            _refuse(e)

    def on_run_end(self, config: DictConfig, **kwargs) -> None:
        release(config.hydra.run.dir)

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        try:
            check(config.hydra.sweep.dir, bool(config.get("resume", False)), multirun=True)
        except RunDirError as e:
            _refuse(e)
