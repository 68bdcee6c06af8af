"""A sweep file (one paper table in ``sweeps/``) and where its sweep writes: what ``lxl-sweep`` runs and
``lxl-report`` reads, so that both apps agree without importing each other."""

from __future__ import annotations

import os
import shlex
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

RUNS = "runs"  # the jobs' folder under the sweep's output
# The config group lxl-sweep generates for a sweep, one option per table row (the row's overrides): every job selects
# one, so every run records its row as the param ``choice/<ROW_GROUP>`` (lxl-train logs each Hydra choice).
ROW_GROUP = "sweep_row"


class SweepFileError(ValueError):
    pass


def load_sweep(path: str | Path) -> DictConfig:
    """Read and check a sweep file (clear errors naming the file and the missing field)."""
    path = Path(path)
    if not path.is_file():
        raise SweepFileError(f"{path}: no such sweep file")
    spec = OmegaConf.load(path)
    for key in ("name", "mlflow_experiment", "presets", "axes", "seeds", "table"):
        if key not in spec:
            raise SweepFileError(f"{path}: field {key!r}: expected it in the sweep file")
    for name, p in spec.presets.items():
        if "experiment" not in p:
            raise SweepFileError(f"{path}: presets.{name}.experiment: expected the base experiment's name")
    if not spec.axes:
        raise SweepFileError(f"{path}: axes: expected at least one axis (e.g. view_transform: [...])")
    return spec


def preset_of(spec: DictConfig, preset: str | None, path: Path) -> tuple[str, DictConfig]:
    name = preset or spec.get("default_preset") or next(iter(spec.presets))
    if name not in spec.presets:
        raise SweepFileError(f"{path}: presets: no preset {name!r}; available: {', '.join(spec.presets)}")
    return name, spec.presets[name]


def default_output(sweep: Path, preset_name: str, output: Path | None = None) -> Path:
    """The sweep's output root: ``output`` if given, else ``outputs/<sweep stem>_<preset>`` (lxl-sweep writes there
    and lxl-report reads from there, so both take it from here)."""
    return (output or Path("outputs") / f"{Path(sweep).stem}_{preset_name}").resolve()


def default_report(output: Path, stem: str) -> Path:
    """Where ``lxl-report`` writes by default: ``<output>/<sweep stem>.md``, inside the sweep's output folder (never
    over a file of ``reports/``)."""
    return Path(output) / f"{stem}.md"


def shown_path(path: Path) -> str:
    """A path for a console hint: relative to the working directory when below it, else absolute."""
    path = Path(path).resolve()
    try:
        return os.path.relpath(path) if path.is_relative_to(Path.cwd()) else str(path)
    except ValueError:
        return str(path)


def run_in(run, output: Path) -> bool:
    """Whether an MLflow run belongs to the sweep written under ``output``: its ``run_dir`` tag lies there (the
    store is shared by every command, and may hold the same sweep written to other folders)."""
    d = run.data.tags.get("run_dir")
    return d is None or Path(d).resolve().is_relative_to(Path(output).resolve())


def report_command(sweep: Path, preset_name: str, output: Path, output_given: bool, uri: str | None = None) -> str:
    """The ``lxl-report`` command line that reports this sweep (printed by ``lxl-sweep`` to be copied);
    ``--tracking-uri`` appears when the store is not the default one."""
    from lxl.harness.config import default_tracking_uri

    cmd = ["lxl-report", str(sweep), "--preset", preset_name]
    if output_given:
        cmd += ["--output", shown_path(output)]
    if uri and uri != default_tracking_uri():
        cmd += ["--tracking-uri", uri]
    cmd += ["--report", shown_path(default_report(output, Path(sweep).stem))]
    return shlex.join(cmd)
