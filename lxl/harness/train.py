"""``lxl-train``: the Hydra training app (``conf/train.yaml``).

    lxl-train experiment=small view_transform=sampling
    lxl-train -m experiment=small view_transform=sampling,lxl_occupancy seed=0,1 hydra/launcher=joblib
    torchrun --standalone --nproc_per_node=2 -m lxl.harness.train experiment=small paths.output_dir=outputs/ddp

Every run writes under one root (``paths.output_dir``; a multirun job under ``<root>/<job number>``): Hydra's
config, the log, ``checkpoints/{last,best}.pt`` (atomic; weights-only loadable), ``predictions/`` (KITTI files of
the best checkpoint), ``vis/`` and ``final_metrics.json``; the MLflow sqlite store and artifacts live at the
root. ``resume=true`` continues exactly from the latest checkpoint. A run that raises is recorded as FAILED in
MLflow; inside a multirun the other jobs go on.
"""


from __future__ import annotations

import logging
import sys

import hydra
import torch.distributed as torch_dist
from omegaconf import DictConfig

from lxl.api import config_dir
from lxl.errors import DataFormatError, NoSpaceError, is_disk_full
from lxl.harness import pretrain, rundir
from lxl.harness.config import ConfigError, check_run_config, config_hash, flatten, resolved_container
from lxl.harness.runtime import (
    DistInfo,
    RunInterrupted,
    default_run_name,
    hydra_choices,
    init_distributed,
    is_multirun,
    make_tracker,
    pick_device,
    run_app,
    run_dir_of,
)
from lxl.harness.sweep_file import ROW_GROUP
from lxl.harness.trainer import Trainer
from lxl.io import write_text_atomic
from lxl.track.ui import ROW_TAG

log = logging.getLogger("lxl.harness.train")

# User mistakes and bad input: reported in one line (exit status 2), never as a traceback.
USER_ERRORS = (ConfigError, DataFormatError, rundir.RunDirError, NoSpaceError)


# ---------------------------------------------------------------------------------------------------- app ---



def _one_line(e: BaseException) -> str:
    return str(e).splitlines()[0] if str(e) else type(e).__name__


def run(cfg: DictConfig) -> dict | None:
    """Train one configuration (the body of the Hydra task).

    User mistakes (bad configuration values, malformed data, a folder that must not be written) end the command
    with one line on stderr and exit status 2; under a multirun the job is recorded FAILED and the others go on.
    SIGINT / SIGTERM mark the run KILLED (exit status 130 / 143); ``resume=true`` continues it.
    """
    multirun = is_multirun()
    run_dir = run_dir_of(cfg)
    dist, tracker, stop = DistInfo(), None, None
    try:
        check_run_config(pretrain.checkable(cfg))  # image.checkpoint=pretrain: its recipe checked, its file made later
        rundir.claim(run_dir, bool(cfg.resume))
        device = pick_device(cfg.trainer.device)
        dist = init_distributed(device.type)
        tracker = make_tracker(cfg, dist.main)
        h = config_hash(cfg)
        if dist.main and cfg.tracking.skip_finished:
            done = tracker.find_finished(h)
            if done is not None:
                log.info("skipping: run %s already FINISHED with this configuration (hash %s)", done, h)
                if cfg.tracking.get("parent_run_id"):  # a sweep's cell: its run is that one, wherever it was written
                    tracker.record_reuse(str(cfg.tracking.parent_run_id), run_dir.name, done)
                print(f"lxl-train: skipped: MLflow run {done} already FINISHED with this configuration "
                      f"(config hash {h}); nothing to do (to train it again anyway, add "
                      f"tracking.skip_finished=false)", flush=True)
                return {"skipped": done}
        trainer = Trainer(cfg, run_dir, tracker, dist)
        stop = trainer.stop.install()
        final = trainer.fit()
        tracker.finish("FINISHED")
        return final
    except RunInterrupted as e:
        if tracker is not None:
            tracker.finish("KILLED")
        msg = f"lxl-train: interrupted by {e}; the run is marked KILLED; continue it with resume=true " \
              f"paths.output_dir={cfg.paths.output_dir if not multirun else run_dir}"
        log.warning(msg)
        print(msg, file=sys.stderr, flush=True)
        raise SystemExit(128 + e.signum) from None
    except Exception as e:
        if is_disk_full(e, run_dir) and not isinstance(e, NoSpaceError):  # a write that named no file of ours
            e = NoSpaceError(getattr(e, "filename", None) or run_dir / "(a file of the run)")
        user_error = isinstance(e, USER_ERRORS)
        if not user_error:
            log.exception("run failed: %s", e)
        elif multirun:  # a single run's user error is the one line printed below
            log.error("run failed: %s", e)
        record_failure(cfg, tracker, dist, e)
        # the error beside the run: a crash, or any failure of a multirun job (whose stderr nobody reads); a
        # single run's user error is the one line on stderr (and never lands in a folder that holds a run)
        if dist.main and (not user_error or multirun) and not isinstance(e, (rundir.RunDirError, NoSpaceError)):
            try:
                run_dir.mkdir(parents=True, exist_ok=True)
                write_text_atomic(run_dir / "error.txt", f"{type(e).__name__}: {e}\n")
            except OSError as w:  # the error itself is still reported below
                log.error("could not write %s: %s", run_dir / "error.txt", w)
        if multirun:  # the rest of the sweep goes on
            return {"failed": f"{type(e).__name__}: {e}"}
        if user_error:
            print(f"lxl-train: error: {_one_line(e)}", file=sys.stderr, flush=True)
            raise SystemExit(2) from None
        raise
    finally:
        if stop is not None:
            stop.uninstall()
        rundir.release(run_dir)
        if dist.group and torch_dist.is_initialized():
            torch_dist.destroy_process_group()


def record_failure(cfg: DictConfig, tracker, dist: DistInfo, e: BaseException) -> None:
    """Mark the run FAILED in MLflow; a run that failed before it was opened is recorded as a new FAILED run
    (with its sweep tag), so that no job of a sweep goes missing."""
    if not dist.main or not cfg.tracking.enabled or isinstance(e, rundir.RunDirError):
        return
    try:
        if tracker is None or tracker.run_id is None:
            from lxl.track.mlflow import Tracker

            tracker = tracker if tracker is not None and hasattr(tracker, "client") else Tracker(
                cfg.tracking.uri, cfg.tracking.experiment, cfg.tracking.artifact_location)
            tags = {"kind": "train", "config_hash": config_hash(cfg), "run_dir": str(run_dir_of(cfg))}
            if cfg.tracking.get("sweep"):
                tags["sweep"] = cfg.tracking.sweep
            choices = hydra_choices()
            if choices.get(ROW_GROUP):
                tags[ROW_TAG] = choices[ROW_GROUP]
            tracker.start(default_run_name(cfg, run_dir_of(cfg)), tags=tags,
                          parent_run_id=cfg.tracking.get("parent_run_id"))
            tracker.log_params({**flatten(resolved_container(cfg)), "view_transform": cfg.view_transform.name})
        tracker.finish("FAILED", error=e)
    except Exception:  # noqa: BLE001  (the store itself is unusable: the error is still reported)
        log.warning("could not record the failure in MLflow")


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="train")
def _hydra_main(cfg: DictConfig):
    return run(cfg)


def main() -> None:
    run_app(_hydra_main)


if __name__ == "__main__":
    # Run the task function from the importable module ``lxl.harness.train`` rather than from ``__main__``, so that
    # process-based launchers (joblib, submitit) pickle it by reference.
    from lxl.harness.train import main as _main

    _main()
