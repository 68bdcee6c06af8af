"""``lxl-report``: regenerate a paper table from the MLflow runs of a sweep.

    lxl-report sweeps/ablation.yaml [--output DIR] [--report PATH] [--preset small]

Reads the sweep's FINISHED runs from the MLflow store under ``--output`` (the folder ``lxl-sweep`` wrote), and
writes ``reports/<sweep>.md`` (or ``--report``) and a PNG plot next to it, atomically.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from lxl.io import write_text_atomic
from lxl.report.tables import plot, records_from_runs, render_report
from lxl.sweep import SweepFileError, default_output, load_sweep, preset_of

NAMES = {"vod": "VoD", "tj4d": "TJ4DRadSet"}


def _provenance(sweep_file: Path, uri: str, runs, preset_name: str, preset) -> dict:
    params = runs[0].data.params if runs else {}
    tags = runs[0].data.tags if runs else {}
    synth = params.get("dataset.synth.frames")
    kind = params.get("dataset.kind", "?")
    if synth and synth != "None":
        seed = params.get("dataset.synth.seed")
        dataset = (f"synthetic {NAMES.get(kind, kind)} layout ({synth} frames, seed {seed}, "
                   f"images {params.get('dataset.synth.image_size')} x scale {params.get('dataset.image_scale')}), "
                   f"split `{params.get('dataset.val_split')}` evaluated")
    else:
        dataset = f"{kind} at `{params.get('dataset.root', '?')}`, split `{params.get('dataset.val_split')}`"
    final_files = [Path(r.data.tags["run_dir"]) / "final_metrics.json" for r in runs if "run_dir" in r.data.tags]
    ap_formula = "R11" if kind == "vod" else "TJ4D released formula"
    for f in final_files:
        if f.exists():
            ap_formula = json.loads(f.read_text()).get("meta", {}).get("ap_formula", ap_formula)
            break
    return {
        "sweep_file": str(sweep_file), "uri": uri, "date": time.strftime("%Y-%m-%d %H:%M"),
        "dataset": dataset, "protocol": {"vod": "View-of-Delft", "tj4d": "TJ4DRadSet"}.get(kind, kind),
        "ap_formula": ap_formula,
        "preset": f"`{preset_name}` (experiment `{preset.experiment}`"
                  + (f", overrides `{' '.join(preset.overrides)}`" if preset.get("overrides") else "") + ")",
        "git_commit": tags.get("git_commit", "unknown"),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lxl-report", description=__doc__.split("\n")[0])
    ap.add_argument("sweep", type=Path)
    ap.add_argument("--output", type=Path, default=None,
                    help="the sweep's output folder (default outputs/<name>_<preset>)")
    ap.add_argument("--preset", default=None)
    ap.add_argument("--report", type=Path, default=None, help="markdown path (default reports/<sweep>.md)")
    args = ap.parse_args(argv)
    try:
        spec = load_sweep(args.sweep)
        preset_name, preset = preset_of(spec, args.preset, args.sweep)
    except SweepFileError as e:
        print(f"lxl-report: error: {e}", file=sys.stderr)
        return 2
    stem = args.sweep.stem
    output = default_output(args.sweep, preset_name, args.output)
    db = output / "mlflow.db"
    if not db.exists():
        print(f"lxl-report: error: {db}: no MLflow store (run lxl-sweep {args.sweep} --output {output} first)",
              file=sys.stderr)
        return 2
    from lxl.track.mlflow import runs_of_experiment

    uri = f"sqlite:///{db}"
    runs = runs_of_experiment(uri, spec.mlflow_experiment, f"tags.sweep = '{stem}' and attributes.status = 'FINISHED'")
    records = records_from_runs(runs, spec.table.row_key)
    if not records:
        print(f"lxl-report: error: {uri}: no FINISHED runs of sweep {stem!r} in experiment "
              f"{spec.mlflow_experiment!r}", file=sys.stderr)
        return 2
    report = args.report or Path("reports") / f"{stem}.md"
    plot_path = report.with_suffix(".png")
    plot_path.parent.mkdir(parents=True, exist_ok=True)
    tmp_png = plot_path.with_name(plot_path.stem + ".tmp.png")
    plot(spec, records, tmp_png)
    os.replace(tmp_png, plot_path)
    text = render_report(spec, records, _provenance(args.sweep, uri, runs, preset_name, preset), plot_path.name)
    write_text_atomic(report, text + "\n")
    print(f"lxl-report: {len(records)} runs -> {report} (+ {plot_path.name})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
