"""Run-time helpers shared by the training and evaluation apps: devices and precisions, torchrun, the
Hydra run context, the MLflow tracker, Ctrl-C handling, the git commit, parameter counts, visualisations."""

from __future__ import annotations

import functools
import logging
import os
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as torch_dist
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from lxl import __version__

log = logging.getLogger("lxl.harness")

PRECISIONS = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}


def native_bf16(device: torch.device) -> bool:
    """Whether ``device`` runs bf16 convolutions and matmuls natively: a CUDA GPU with bf16, or a CPU with the
    AVX512-BF16 or AMX instructions. Elsewhere PyTorch emulates bf16 and is slower than fp32: one 3x3 conv of the
    small preset's height compression (2x240x128x128 -> 48, forward + backward) took 90 s in bf16 against 0.5 s in
    fp32 on an AVX2-only EPYC, and 0.29 s against 0.11 s on an AVX512 Xeon without AVX512-BF16 (where oneDNN still
    reports bf16 as supported, so that report is not the test)."""
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type != "cpu":
        return False
    probes = [getattr(torch.cpu, name, None) for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")]
    return any(bool(probe()) for probe in probes if probe is not None)


def resolve_precision(name: str, device: torch.device) -> str:
    """``trainer.precision`` as it runs on ``device``: ``auto`` is ``bf16`` where it is native (:func:`native_bf16`),
    else ``fp32``; any other name as it is."""
    if name != "auto":
        return name
    return "bf16" if native_bf16(device) else "fp32"


#: the start of the warning torch gives for an op without a deterministic implementation (``warn_only=True``)
NONDETERMINISTIC_WARNING = r".*does not have a deterministic implementation"


def use_determinism(on: bool) -> None:
    """``trainer.deterministic``: torch's deterministic algorithms where it has them, cuDNN's autotuner off and its
    deterministic kernels on, and cuBLAS's fixed workspace (``CUBLAS_WORKSPACE_CONFIG``, read when cuBLAS starts: call
    this before the first CUDA matmul). An op with no deterministic implementation on the device warns rather than
    stops the run (``warn_only``); each such warning is shown once and goes to the run's log (``py.warnings``), so
    ``train.log`` names the ops that keep a run from being bit-exact. On the CPU the ops lxl uses are deterministic
    already (a resumed CPU run equals an uninterrupted one bit for bit); this matters on a GPU."""
    if not on:
        return
    import warnings

    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(True, warn_only=True)
    torch.backends.cudnn.benchmark = False
    torch.backends.cudnn.deterministic = True
    warnings.filterwarnings("default", message=NONDETERMINISTIC_WARNING)
    logging.captureWarnings(True)


class RunInterrupted(BaseException):
    """SIGINT / SIGTERM reached the run (a BaseException, like KeyboardInterrupt: no handler swallows it)."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(signal.Signals(signum).name)


class StopRequest:
    """Ctrl-C / SIGTERM handling. Inside an optimiser step the stop waits for the step to end (the trainer then
    saves ``last.pt`` and stops, so ``resume=true`` continues exactly there); anywhere else, and at a second
    signal, it stops at once (``resume=true`` continues from the last checkpoint)."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.deferred = False
        self._old: dict = {}

    def install(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def uninstall(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old = {}

    def _handler(self, signum, frame) -> None:
        first = self.signum is None
        self.signum = signum
        if not (self.deferred and first):
            raise RunInterrupted(signum)

    def check(self) -> None:
        if self.signum is not None:
            raise RunInterrupted(self.signum)


# ----------------------------------------------------------------------------------------------- helpers ---


@dataclass
class DistInfo:
    rank: int = 0
    world: int = 1
    local_rank: int = 0
    group: bool = False  # under torchrun: a process group (and DDP) even at world size 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed(device_kind: str) -> DistInfo:
    """torchrun environment -> process group (gloo on CPU, NCCL on GPU). Under torchrun (``WORLD_SIZE`` set) the
    group is made at any world size, so that ``torchrun --nproc_per_node=1`` runs the DDP path on one device; a
    plain command runs without one."""
    if "WORLD_SIZE" not in os.environ:
        return DistInfo()
    if not torch_dist.is_initialized():
        torch_dist.init_process_group("nccl" if device_kind == "cuda" else "gloo")
    info = DistInfo(rank=torch_dist.get_rank(), world=int(os.environ["WORLD_SIZE"]),
                    local_rank=int(os.environ.get("LOCAL_RANK", "0")), group=True)
    if info.main:
        log.info("torchrun: process group %s, world size %d", torch_dist.get_backend(), info.world)
    return info


def barrier(d: DistInfo) -> None:
    if d.group:
        torch_dist.barrier()


def run_app(hydra_main) -> None:
    """The console entry of an lxl Hydra app: ``--version`` prints lxl's version, anything else goes to Hydra."""
    if "--version" in sys.argv[1:]:
        print(f"lxl {__version__}")
        return
    # A log record that cannot be written (a full disk under the log file) is dropped instead of printing a
    # traceback per record; the error that filled the disk is reported in one line by the app.
    logging.raiseExceptions = False
    hydra_main()


@functools.cache
def git_commit() -> str:
    """HEAD of the checkout lxl runs from (read once per process), or "unknown"."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, capture_output=True,
                             text=True, timeout=5)
        return out.stdout.strip() if out.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def hydra_choices() -> dict[str, str]:
    try:
        return {k: str(v) for k, v in HydraConfig.get().runtime.choices.items() if not k.startswith("hydra/")}
    except ValueError:  # not under a Hydra app (tests composing by hand)
        return {}


def is_multirun() -> bool:
    try:
        return HydraConfig.get().mode == RunMode.MULTIRUN
    except ValueError:
        return False


def run_dir_of(cfg: DictConfig) -> Path:
    try:
        return Path(HydraConfig.get().runtime.output_dir)
    except ValueError:
        return Path(cfg.paths.output_dir)


def make_tracker(cfg: DictConfig, main: bool):
    from lxl.track.null import NullTracker

    if not main or not cfg.tracking.enabled:
        return NullTracker()
    from lxl.track.mlflow import Tracker

    return Tracker(cfg.tracking.uri, cfg.tracking.experiment, cfg.tracking.artifact_location)


def default_run_name(cfg: DictConfig, run_dir: Path | None = None) -> str:
    """``run_name``, else a sweep job's folder name (``<row>[-<other axes>]-s<seed>``: the report's row name, so that
    LXL-R and LXL, which share a lift, are told apart in the UI), else ``<experiment>-<lift>-s<seed>``."""
    from lxl.harness.sweep_file import ROW_GROUP

    if cfg.run_name:
        return str(cfg.run_name)
    ch = hydra_choices()
    if ch.get(ROW_GROUP) and run_dir is not None:
        return Path(run_dir).name
    return f"{ch.get('experiment', cfg.model.name)}-{cfg.view_transform.name}-s{cfg.seed}"


def visualise(dataset, preds, out_dir: Path, n: int, cfg: DictConfig) -> list[Path]:
    """The image with projected GT and predicted boxes and the BEV with radar points, GT and predictions."""
    if n <= 0:
        return []
    from lxl.build import build_grid
    from lxl.eval.vis import draw_bev, draw_image

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    reader = dataset.reader
    for fid in reader.frame_ids[:n]:
        raw = reader.load(fid)
        p = preds.get(fid)
        boxes = p.boxes if p is not None else None
        scores = p.scores if p is not None else None
        if raw.image is not None:
            paths.append(draw_image(raw, boxes, scores, out_dir / f"{fid}_image.png"))
        paths.append(draw_bev(raw, boxes, scores, build_grid(cfg), out_dir / f"{fid}_bev.png"))
    return paths


def parameter_counts(model: torch.nn.Module) -> dict[str, int]:
    out = {"params/total": sum(p.numel() for p in model.parameters()),
           "params/trainable": sum(p.numel() for p in model.parameters() if p.requires_grad)}
    for name, child in model.named_children():
        out[f"params/{name}"] = sum(p.numel() for p in child.parameters())
    return out
