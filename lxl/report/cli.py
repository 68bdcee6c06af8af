"""``lxl-report``: regenerate a paper table from the MLflow runs of a sweep.

    lxl-report sweeps/ablation.yaml --preset small [--output DIR] [--report PATH] [--overwrite]

Reads the sweep's FINISHED runs from the MLflow store under ``--output`` (the folder ``lxl-sweep`` wrote; it prints
this command when it ends). The preset and the dataset a table reports are read from the runs' tags and params,
never assumed: ``--preset`` picks the runs of one preset of the sweep file; without it the runs must all have one
preset. A table never mixes presets or datasets. Writes ``<output>/<sweep>.md`` (or ``--report``) and a PNG plot
next to it, atomically; an existing file outside the output folder, or one tracked by git (e.g. a committed
``reports/<sweep>.md``), is replaced only with ``--overwrite``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from lxl.eval.metric_names import AP_FORMULAS, R11, R40, TJ4D_AP, primary_region
from lxl.harness.config import default_tracking_uri
from lxl.harness.sweep_file import SweepFileError, default_output, default_report, load_sweep, preset_of, run_in
from lxl.io import write_text_atomic
from lxl.report.runs import ReportError, RunIdentity, select_runs
from lxl.report.tables import plot, records_from_runs, render_report

PROTOCOL_NAMES = {"vod": "View-of-Delft", "tj4d": "TJ4DRadSet"}
FORMULA_NAMES = {R11: "R11", R40: "R40", TJ4D_AP: "TJ4D released formula"}
DEFAULT_FORMULA = {"vod": R11, "tj4d": TJ4D_AP}


def display_path(path: Path) -> str:
    """A path fit for a committed report: relative to the working directory when below it, else the last two
    components (``sweeps/ablation.yaml``, ``ablation_small/mlflow.db``); never the machine's absolute path."""
    path = Path(path).resolve()
    cwd = Path.cwd().resolve()
    if path.is_relative_to(cwd):
        return path.relative_to(cwd).as_posix()
    return Path(*path.parts[-2:]).as_posix()


def _ap_formula(runs, protocol: str) -> str:
    """The AP formula the runs' final evaluation recorded (``final_metrics.json`` meta), else the protocol's."""
    formula = DEFAULT_FORMULA.get(protocol, "?")
    for r in runs:
        run_dir = r.data.tags.get("run_dir")
        f = Path(run_dir) / "final_metrics.json" if run_dir else None
        if f is not None and f.is_file():
            try:
                formula = str(json.loads(f.read_text()).get("meta", {}).get("ap_formula", formula))
            except (OSError, ValueError):
                continue
            break
    return FORMULA_NAMES.get(formula, formula) if formula in AP_FORMULAS else formula


def _provenance(command: str, store: str, runs, ident: RunIdentity, preset) -> dict:
    tags = runs[0].data.tags if runs else {}
    overrides = " ".join(str(o) for o in preset.get("overrides") or [])
    return {
        "command": command, "store": store, "date": time.strftime("%Y-%m-%d %H:%M"),
        "dataset": ident.dataset, "protocol": PROTOCOL_NAMES.get(ident.protocol, ident.protocol),
        "primary_region": primary_region(ident.protocol), "ap_formula": _ap_formula(runs, ident.protocol),
        "preset": f"`{ident.presets[0]}` (experiment `{preset.experiment}`" + (f", overrides `{overrides}`"
                                                                             if overrides else "")
                  + "; read from the runs' tags and params)",
        "git_commit": tags.get("git_commit", "unknown"),
        "prediction_filter": _prediction_filter(runs),
    }


def _prediction_filter(runs) -> str:
    """Whether the runs' predictions went through LXL's valid-box filter before evaluation (their tag)."""
    seen = {r.data.tags.get("valid_box_filter", "unknown") for r in runs}
    if seen == {"True"}:
        return ("LXL's valid-box filter (`convert_valid_bboxes`: centre inside the point-cloud range, projected "
                "box overlapping the image), as the authors' evaluation")
    if seen == {"False"}:
        return "none (every prediction evaluated)"
    return "mixed or unknown across runs (" + ", ".join(sorted(seen)) + ")"


def tracked_by_git(path: Path) -> bool:
    """Whether ``path`` is a file git tracks (committed or staged) in the repository holding it."""
    try:
        p = subprocess.run(["git", "ls-files", "--error-unmatch", "--", path.name], cwd=path.parent,
                           capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return False
    return p.returncode == 0


def check_writable(paths: list[Path], output: Path, overwrite: bool) -> None:
    """Refuse to replace an existing file outside the sweep's output folder, or a git-tracked one, unless
    ``overwrite``."""
    if overwrite:
        return
    for p in paths:
        if not p.exists():
            continue
        inside = p.resolve().is_relative_to(output.resolve())
        if not inside or tracked_by_git(p.resolve()):
            where = "is tracked by git" if inside else "exists outside the sweep's output folder"
            raise ReportError(f"--report {p}: {where}; pass --overwrite to replace it (or choose another --report)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lxl-report", description=__doc__.split("\n")[0])
    ap.add_argument("sweep", type=Path, help="the sweep file, e.g. sweeps/ablation.yaml")
    ap.add_argument("--output", type=Path, default=None,
                    help="the sweep's output folder (default outputs/<sweep>_<preset>, where lxl-sweep writes; "
                         "<preset> = --preset, else the file's default_preset)")
    ap.add_argument("--preset", default=None,
                    help="report the runs of this preset of the sweep file (required when the store holds runs of "
                         "several presets; default: the only preset the runs have)")
    ap.add_argument("--report", type=Path, default=None,
                    help="markdown path (default <output>/<sweep>.md); the PNG plot goes next to it")
    ap.add_argument("--tracking-uri", default=None,
                    help="the MLflow store the sweep wrote to (default: the one every lxl command uses, "
                         "$LXL_TRACKING_URI or sqlite:///<cwd>/outputs/mlflow.db)")
    ap.add_argument("--overwrite", action="store_true",
                    help="replace an existing report / plot outside the output folder or tracked by git (e.g. the "
                         "committed reports/<sweep>.md); without it such a file is left untouched")
    args = ap.parse_args(argv)
    try:
        spec = load_sweep(args.sweep)
        if args.preset is not None:
            preset_of(spec, args.preset, args.sweep)  # a clear error for a preset the file does not have
        folder_preset = args.preset or spec.get("default_preset") or next(iter(spec.presets))
        stem = args.sweep.stem
        output = default_output(args.sweep, str(folder_preset), args.output)
        report = args.report or default_report(output, stem)
        plot_path = report.with_suffix(".png")
        check_writable([report, plot_path], output, args.overwrite)
        uri = args.tracking_uri or default_tracking_uri()
        db = Path(uri[len("sqlite:///"):]) if uri.startswith("sqlite:///") else None
        if db is not None and not db.exists():
            raise ReportError(f"{display_path(db)}: no MLflow store (run lxl-sweep {args.sweep} first, or pass "
                              f"--tracking-uri)")
        from lxl.track.mlflow import runs_of_experiment

        runs = runs_of_experiment(uri, spec.mlflow_experiment,
                                  f"tags.sweep = '{stem}' and attributes.status = 'FINISHED'")
        runs = [r for r in runs if "sweep_parent" not in r.data.tags and run_in(r, output)]
        store = display_path(db) if db is not None else uri
        if not runs:
            raise ReportError(f"{store}: no FINISHED runs of sweep {stem!r} in experiment {spec.mlflow_experiment!r}")
        runs, ident, notes = select_runs(runs, spec, args.preset, store, display_path(args.sweep))
        records = records_from_runs(runs, spec.table.row_key)
        if not records:
            raise ReportError(f"{store}: no FINISHED run of sweep {stem!r} has final metrics and a "
                              f"{spec.table.row_key!r} param")
    except (SweepFileError, ReportError) as e:
        print(f"lxl-report: error: {e}", file=sys.stderr)
        return 2
    for n in notes:
        print(f"lxl-report: {n}", file=sys.stderr)
    preset_name = ident.presets[0]
    command = f"lxl-report {display_path(args.sweep)} --preset {preset_name}"
    plot_path.parent.mkdir(parents=True, exist_ok=True)
    tmp_png = plot_path.with_name(f".{plot_path.stem}.tmp.png")
    plot(spec, records, tmp_png)
    os.replace(tmp_png, plot_path)
    prov = _provenance(command, store, runs, ident, spec.presets[preset_name])
    text = render_report(spec, records, prov, plot_path.name)
    write_text_atomic(report, text + "\n")
    print(f"lxl-report: {len(records)} runs of preset {preset_name} -> {report} (+ {plot_path.name})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
