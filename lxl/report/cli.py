"""``lxl-report``: regenerate a paper table from the MLflow runs of a sweep.

    lxl-report sweeps/ablation.yaml --preset small [--output DIR] [--report PATH] [--overwrite]
               [--resamples 1000] [--bootstrap-seed 0] [--dataset-root DIR]

Reads the sweep's FINISHED runs from the MLflow store under ``--output`` (the folder ``lxl-sweep`` wrote; it prints
this command when it ends). The preset and the dataset a table reports are read from the runs' tags and params,
never assumed: ``--preset`` picks the runs of one preset of the sweep file; without it the runs must all have one
preset. A table never mixes presets or datasets. Cells are the mean over seeds with its 95 % t-interval; with
``table.references`` in the sweep file, every other row's paired difference to each reference gets a cluster
bootstrap interval computed from the runs' prediction files (docs/statistics.md). Writes ``<output>/<sweep>.md``
(or ``--report``), a PNG plot, the learning curve of the runs validated more than once (``<report>_learning.png``)
and the numbers as JSON next to it, atomically; an existing file outside the output
folder, or one tracked by git (e.g. a committed ``reports/<sweep>.md``), is replaced only with ``--overwrite``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

from lxl.eval.metric_names import AP_FORMULAS, R11, R40, TJ4D_AP, primary_region
from lxl.harness.config import default_tracking_uri
from lxl.harness.sweep_file import (
    SweepFileError,
    default_output,
    default_report,
    load_sweep,
    preset_of,
    reused_folders,
    runs_of_sweep,
)
from lxl.io import write_json_atomic, write_text_atomic
from lxl.report.learning import LEARNING_SUFFIX, collect_curves, mlflow_history, plot_learning
from lxl.report.runs import ReportError, RunIdentity, display_path, select_runs
from lxl.report.tables import (
    Book,
    RunRecord,
    difference_metrics,
    paper_value,
    records_from_runs,
    render_report,
    report_json,
)

PROTOCOL_NAMES = {"vod": "View-of-Delft", "tj4d": "TJ4DRadSet"}
FORMULA_NAMES = {R11: "R11", R40: "R40", TJ4D_AP: "TJ4D released formula"}
DEFAULT_FORMULA = {"vod": R11, "tj4d": TJ4D_AP}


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


def _run_folders(runs, output: Path) -> str:
    """Where the report's runs were trained: all under ``output``, or some reused from other folders (a cell of a
    sweep is its configuration; see :func:`lxl.harness.sweep_file.runs_of_sweep`)."""
    elsewhere = reused_folders(runs, output)
    here = len(runs) - sum(elsewhere.values())
    text = f"{here} under `{display_path(output)}`"
    if elsewhere:
        text += "; reused (identical configurations, trained before into another folder): " + ", ".join(
            f"{n} under `{display_path(k)}`" for k, n in elsewhere.items())
    return text


def _prediction_filter(runs) -> str:
    """Whether the runs' predictions went through LXL's valid-box filter before evaluation (their tag)."""
    seen = {r.data.tags.get("valid_box_filter", "unknown") for r in runs}
    if seen == {"True"}:
        return ("LXL's valid-box filter (`convert_valid_bboxes`: centre inside the point-cloud range, projected "
                "box overlapping the image), as the authors' evaluation")
    if seen == {"False"}:
        return "none (every prediction evaluated)"
    return "mixed or unknown across runs (" + ", ".join(sorted(seen)) + ")"


def _image_encoder_of(r: RunRecord) -> str:
    """Where a run's image encoder came from: its ``image_encoder`` tag, else what its config says."""
    tag = r.tags.get("image_encoder")
    if tag:
        return tag
    if "radar" in r.params.get("model.modalities", "") and "camera" not in r.params.get("model.modalities", ""):
        return "none (radar-only model)"
    if "image.checkpoint" not in r.params:
        return "not recorded"
    ck = r.params["image.checkpoint"]
    if ck in ("None", "null", ""):
        return "trained from scratch (`image.checkpoint` null; no `image_encoder` tag recorded)"
    return f"initialised from `{Path(ck).name}` (`image.checkpoint`; no `image_encoder` tag recorded)"


def image_encoders(records: list[RunRecord], rows: list[str]) -> tuple[dict[str, str], str]:
    """``({row: description}, one line)``: the image encoder of each row's runs (several descriptions joined)."""
    per_row = {}
    for row in rows:
        seen = list(dict.fromkeys(_image_encoder_of(r) for r in records if r.row == row))
        if seen:
            per_row[row] = "; ".join(seen)
    groups: dict[str, list[str]] = {}  # each description once, with the rows that share it
    for row, v in per_row.items():
        groups.setdefault(v, []).append(row)
    if len(groups) == 1:
        return per_row, next(iter(groups))
    return per_row, "; ".join(f"{', '.join(f'`{r}`' for r in rows_)}: {v}" for v, rows_ in groups.items()) \
        or "not recorded"


def check_references(spec, sweep: str) -> list[str]:
    """The sweep file's ``table.references``: each must be a row of the table."""
    refs = [str(r) for r in spec.table.get("references") or []]
    keys = [str(row.key) for row in spec.table.rows]
    for ref in refs:
        if ref not in keys:
            raise ReportError(f"{sweep}: table.references: {ref!r} is not a row of the table (rows: "
                              f"{', '.join(keys)})")
    return refs


def check_one_run_per_seed(records: list[RunRecord], store: str) -> None:
    dup = [k for k, n in Counter((r.row, r.seed) for r in records).items() if n > 1]
    if dup:
        row, seed = dup[0]
        ids = [r.run_id[:8] for r in records if (r.row, r.seed) == (row, seed)]
        raise ReportError(f"{store}: row {row!r} seed {seed} has {len(ids)} finished runs ({', '.join(ids)}); a "
                          "table takes one run per row and seed (delete the extra runs in MLflow)")


def paired_differences(spec, records: list[RunRecord], refs: list[str], protocol: str, resamples: int, seed: int,
                       dataset_root: Path | None):
    """``(BootstrapResult or None, why not)``: every row with runs against each reference with runs."""
    from lxl.report.predictions import Unavailable, load_evidence
    from lxl.report.stats import bootstrap_table

    if not refs:
        return None, None
    if resamples <= 0:
        return None, "--resamples 0"
    have = {r.row for r in records}
    pairs = [(str(row.key), ref) for ref in refs if ref in have for row in spec.table.rows
             if str(row.key) != ref and str(row.key) in have]
    if not pairs:
        return None, "no row and reference both have finished runs"
    metrics = difference_metrics(spec, primary_region(protocol))
    used = [r for r in records if any(r.row in p for p in pairs)]
    rankings = []
    region = primary_region(protocol)
    idx = next((i for i, m in enumerate(spec.table.metrics) if str(m).startswith("mAP")), None)
    paper_rows = [row for row in spec.table.rows if str(row.key) in have and idx is not None
                  and paper_value(row, region, idx) is not None]
    if len(paper_rows) >= 2:  # our order of the paper's rows against the paper's
        rankings.append(([str(r.key) for r in paper_rows], [paper_value(r, region, idx) for r in paper_rows]))
        used = [r for r in records if any(r.row in p for p in pairs) or r.row in rankings[0][0]]
    ratios = []
    conv = spec.get("convergence")
    if conv is not None:  # each row's run at B over its run at 4B, and the order of the B rows against the 4B rows'
        pairs_ = [(str(b), str(fb)) for b, fb in conv.rows.values() if str(b) in have and str(fb) in have]
        # an intermediate budget's run of a row (convergence.intermediate) over the same row's run at 4B
        mids = [(str(m), str(conv.rows[row][1])) for row, m in (conv.get("intermediate") or {}).items()
                if row in conv.rows and str(m) in have and str(conv.rows[row][1]) in have]
        ratios = pairs_ + mids
        if len(pairs_) >= 2:
            rankings.append(([b for b, _ in pairs_], [fb for _, fb in pairs_]))
        used = [r for r in records if any(r.row in p for p in pairs) or any(r.row in p for p in ratios)
                or any(r.row in rk[0] for rk in rankings)]
    t0 = time.perf_counter()
    try:
        ev = load_evidence(used, metrics, dataset_root)
    except Unavailable as e:
        return None, f"the runs' predictions or ground truth cannot be read: {e}"
    load_s = time.perf_counter() - t0
    try:
        boot = bootstrap_table(ev.gt, {}, pairs, metrics, protocol, sequences=ev.sequences, resamples=resamples,
                               seed=seed, tables=ev.tables, rankings=rankings, ratios=ratios)
    except ValueError as e:
        return None, str(e)
    return dataclasses.replace(boot, matching_seconds=load_s, seconds=load_s + boot.resampling_seconds), None


FOREST_SUFFIX = "_forest"  # <report>_forest.png: the paired differences' forest plot


def labels_of(spec) -> dict[str, str]:
    return {str(row.key): " / ".join(str(v) for v in row.labels) for row in spec.table.rows}


def render_plan(boot, delta: float, labels: dict[str, str]) -> str:
    """``--plan DELTA``: for each difference of the headline metric, its measured variance components and, per
    number of seeds, the validation sequences a design needs to resolve a true ``DELTA`` (``lxl.report.stats.plan``).
    """
    from lxl.report.stats import PLAN_SEEDS, plan

    head = boot.differences[0].metric if boot.differences else ""
    unit = f"{boot.unit}s"
    lines = [f"plan: the {unit} needed to resolve a true Δ = {delta:g} AP points ({head}; two-sided 5 % level, 80 % "
             f"power; measured with {boot.clusters} {unit}); '-' = no number of {unit} does at that many seeds",
             f"{'row':<44} {'reference':<30} {'sd_seed':>7} {'se_val':>6} {'MDE':>6}  " +
             " ".join(f"{n:>5}s" for n in PLAN_SEEDS)]
    for d in boot.differences:
        if d.metric != head or d.comp is None:
            continue
        if d.comp.var_seed is None:
            lines.append(f"{labels.get(d.row, d.row)[:44]:<44} {labels.get(d.reference, d.reference)[:30]:<30} "
                         "one seed: no seed variance, no plan")
            continue
        cells = [("-" if m is None else str(m)) for _, m in plan(d.comp, delta)]
        lines.append(f"{labels.get(d.row, d.row)[:44]:<44} {labels.get(d.reference, d.reference)[:30]:<30} "
                     f"{d.comp.var_seed ** 0.5:7.2f} {d.comp.var_val ** 0.5:6.2f} {d.mde:6.2f}  " +
                     " ".join(f"{c:>6}" for c in cells))
    return "\n".join(lines)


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
                    help="replace an existing report / plot / JSON outside the output folder or tracked by git (e.g. "
                         "the committed reports/<sweep>.md); without it such a file is left untouched")
    ap.add_argument("--resamples", type=int, default=1000,
                    help="bootstrap resamples of the paired differences (default 1000; 0: no differences)")
    ap.add_argument("--bootstrap-seed", type=int, default=0, help="seed of the bootstrap's resampling (default 0)")
    ap.add_argument("--dataset-root", type=Path, default=None,
                    help="where the runs' dataset is now, if not at their dataset.root (the bootstrap reads its "
                         "ground truth and sequence tags)")
    ap.add_argument("--plan", type=float, default=None, metavar="DELTA",
                    help="also print, for every difference of the headline metric, how many seeds and validation "
                         "sequences would resolve a true difference of DELTA AP points (5 %% level, 80 %% power), "
                         "from the two variance components measured in the runs")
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
        json_path = report.with_suffix(".json")
        learning_path = report.with_name(report.stem + LEARNING_SUFFIX + ".png")
        forest = report.with_name(report.stem + FOREST_SUFFIX + ".png")
        check_writable([report, plot_path, json_path, learning_path, forest], output, args.overwrite)
        plan_delta = args.plan
        if plan_delta is not None and not plan_delta > 0:
            raise ReportError(f"--plan {plan_delta}: expected a positive difference in AP points, e.g. --plan 1.0")
        refs = check_references(spec, display_path(args.sweep))
        if args.resamples < 0:
            raise ReportError(f"--resamples {args.resamples}: expected 0 (no differences) or more")
        uri = args.tracking_uri or default_tracking_uri()
        db = Path(uri[len("sqlite:///"):]) if uri.startswith("sqlite:///") else None
        if db is not None and not db.exists():
            raise ReportError(f"{display_path(db)}: no MLflow store (run lxl-sweep {args.sweep} first, or pass "
                              f"--tracking-uri)")
        runs, parents = runs_of_sweep(uri, spec.mlflow_experiment, stem, output, finished_only=True)
        store = display_path(db) if db is not None else uri
        if not runs:
            raise ReportError(f"{store}: no FINISHED runs of sweep {stem!r} in experiment {spec.mlflow_experiment!r}")
        runs, ident, notes = select_runs(runs, spec, args.preset, store, display_path(args.sweep))
        records = records_from_runs(runs, spec.table.row_key)
        if not records:
            raise ReportError(f"{store}: no FINISHED run of sweep {stem!r} has final metrics and a "
                              f"{spec.table.row_key!r} param")
        check_one_run_per_seed(records, store)
        curves = collect_curves(records, ident.protocol, mlflow_history(uri), [str(r.key) for r in spec.table.rows])
        for n in notes:
            print(f"lxl-report: {n}", file=sys.stderr)
        boot, why_not = paired_differences(spec, records, refs, ident.protocol, args.resamples, args.bootstrap_seed,
                                           args.dataset_root)
    except (SweepFileError, ReportError) as e:
        print(f"lxl-report: error: {e}", file=sys.stderr)
        return 2
    if why_not:
        print(f"lxl-report: paired differences not computed: {why_not}", file=sys.stderr)
    preset_name = ident.presets[0]
    command = f"lxl-report {display_path(args.sweep)} --preset {preset_name}"
    prov = _provenance(command, store, runs, ident, spec.presets[preset_name])
    prov["run_folders"] = _run_folders(runs, output)
    prov["image_encoder"], prov["image_encoder_text"] = image_encoders(records, [str(r.key) for r in spec.table.rows])
    book = Book()
    book.curves = curves
    text = render_report(spec, records, prov, plot_path.name, boot, why_not, book, ident.protocol,
                         learning_path.name)
    seeds = sorted({r.seed for r in records})
    title = (f"{spec.get('title', spec.name)}\n{ident.dataset}; preset {preset_name}; seeds "
             f"{', '.join(map(str, seeds))}")
    from lxl.report.vis import plot_table

    tmp_png = plot_path.with_name(f".{plot_path.stem}.tmp.png")
    plot_table(spec, book.cells, tmp_png, title)
    os.replace(tmp_png, plot_path)
    if curves:
        tmp_png = learning_path.with_name(f".{learning_path.stem}.tmp.png")
        plot_learning(curves, [str(r.key) for r in spec.table.rows], tmp_png,
                      title + f"\nlearning curve: {curves[0].metric} at each validation")
        os.replace(tmp_png, learning_path)
    elif learning_path.is_file():  # a previous report's curve: not this report's (check_writable allowed it)
        learning_path.unlink()
    forest_path = report.with_name(report.stem + FOREST_SUFFIX + ".png")
    if boot is not None and boot.differences:
        from lxl.report.vis import plot_forest

        tmp_png = forest_path.with_name(f".{forest_path.stem}.tmp.png")
        plot_forest(spec, boot.differences, book.paper_differences, tmp_png, title)
        os.replace(tmp_png, forest_path)
        figures_extra = [forest_path.name]
    else:
        figures_extra = []
        if forest_path.is_file():  # a previous report's forest plot: not this report's
            forest_path.unlink()
    if plan_delta is not None and boot is not None:
        print(render_plan(boot, plan_delta, labels_of(spec)))
    prov.update({"seeds": seeds, "preset_name": preset_name})
    write_json_atomic(json_path, report_json(spec, records, prov, book, boot, why_not))
    write_text_atomic(report, text + "\n")
    figures = f"{plot_path.name}, " + (f"{learning_path.name}, " if curves else "") + \
        "".join(f"{f}, " for f in figures_extra)
    print(f"lxl-report: {len(records)} runs of preset {preset_name} -> {report} (+ {figures}{json_path.name})")
    files = [report, json_path, plot_path, *([learning_path] if curves else []),
             *(report.with_name(f) for f in figures_extra)]
    _attach_to_parent(uri, store, spec, parents, preset_name, records, ident.protocol, files,
                      {"sweep": stem, "preset": preset_name, "seeds": ",".join(map(str, seeds)),
                       "report_command": command, "report": display_path(report)})
    return 0


def _attach_to_parent(uri: str, store: str, spec, parents, preset: str, records, protocol: str, files,
                      tags: dict) -> None:
    """The parent run compares the rows in the MLflow UI (:mod:`lxl.report.parent_run`); says what it attached."""
    from lxl.report.parent_run import attach, row_metrics
    from lxl.track.mlflow import ensure_experiment_views

    metrics = row_metrics(records, [str(r.key) for r in spec.table.rows], [str(r) for r in spec.table.regions])
    rid = attach(uri, parents, preset, metrics, files, tags)
    if rid is None:
        print(f"lxl-report: no lxl-sweep parent run of preset {preset} for these runs: nothing attached in MLflow")
        return
    lines = ensure_experiment_views(uri, spec.mlflow_experiment, protocol, expand=[p.info.run_id for p in parents])
    print(f"lxl-report: attached the report ({len(files)} files) and {len(metrics)} row metrics "
          f"(<row>/<region>/mAP_3d, ..._ci95_low, ..._ci95_high) to the sweep's parent run {rid} in {store}")
    for line in lines:
        print(f"lxl-report: MLflow UI: {line}")


if __name__ == "__main__":
    raise SystemExit(main())
