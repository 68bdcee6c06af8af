"""Paper tables regenerated from MLflow runs: gather the final metrics of a sweep's runs, aggregate over seeds (mean
and 95 % t-interval, :func:`lxl.report.stats.t_interval`) and render markdown in the paper's layout with the paper's
numbers and the difference side by side, the paired differences between rows (:mod:`lxl.report.stats`), the
learning curve (:mod:`lxl.report.learning`) and the same numbers as JSON (:func:`report_json`)."""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field

from omegaconf import DictConfig, OmegaConf

from lxl.eval.metric_names import BOX_METRICS, map_key
from lxl.harness.sweep_file import FINAL, row_key_of
from lxl.report.learning import Change, Curve, render_learning
from lxl.report.stats import CONFIDENCE, BootstrapResult, Interval, t_interval


@dataclass
class RunRecord:
    """What a report needs of one finished run."""

    run_id: str
    row: str
    seed: int
    metrics: dict[str, float]  # "<region>/<metric>" -> AP
    duration_s: float | None = None
    params: dict[str, str] = field(default_factory=dict)
    tags: dict[str, str] = field(default_factory=dict)


def records_from_runs(runs, row_key: str) -> list[RunRecord]:
    out = []
    for r in runs:
        if "sweep_parent" in r.data.tags:
            continue
        row = row_key_of(r.data.params, row_key)
        if row is None:
            continue
        metrics = {k[len(FINAL) + 1:]: v for k, v in r.data.metrics.items() if k.startswith(FINAL + "/")}
        if not metrics:
            continue
        dur = (r.info.end_time - r.info.start_time) / 1000 if r.info.end_time and r.info.start_time else None
        out.append(RunRecord(r.info.run_id, row, int(r.data.params.get("seed", 0)), metrics, dur, dict(r.data.params),
                             dict(r.data.tags)))
    return out


def aggregate(records: list[RunRecord], row: str, key: str) -> Interval:
    """The cell of ``row`` for ``key`` (``"<region>/<metric>"``): mean over its runs (seeds) and t-interval."""
    return t_interval([r.metrics[key] for r in records if r.row == row and key in r.metrics])


class Book:
    """Every number a report prints, by row: the cells, the paper's numbers, the differences to the paper (what
    :func:`report_json` writes, so that the markdown and the JSON cannot disagree)."""

    def __init__(self) -> None:
        self.cells: dict[str, dict[str, Interval]] = {}
        self.paper: dict[str, dict[str, float]] = {}
        self.paper_differences: list[dict] = []  # ours beside the paper's (render_paper_differences)
        self.convergence: dict | None = None  # AP(B) / AP(4B) per row and the order at B vs 4B (convergence)
        self.minutes: dict[str, float] = {}
        self.curves: list[Curve] = []  # the learning curves (set before rendering; lxl.report.learning)
        self.curve_changes: list[Change] = []  # what the learning-curve section reads from them

    def cell(self, records: list[RunRecord], row: str, key: str) -> Interval:
        c = aggregate(records, row, key)
        self.cells.setdefault(row, {})[key] = c
        return c


def _runs_of(records: list[RunRecord], row: str) -> int:
    return sum(1 for r in records if r.row == row)


def _fmt_cell(c: Interval, row_n: int) -> str:
    """The cell; its ``n`` is written when it differs from the row's (a metric some runs lack)."""
    return c.fmt() + (f" (n={c.n})" if c.mean is not None and c.n != row_n else "")


def _paper(v) -> str:
    return "—" if v is None else f"{float(v):.2f}"


def has_paper(spec: DictConfig) -> bool:
    """Whether any row of the sweep file's table carries the LXL paper's numbers."""
    return any(bool(row.get("paper")) for row in spec.table.rows)


def paper_value(row, region: str, index: int) -> float | None:
    """The LXL paper's number of a table row (``row.paper[region][index]``), None when the row has none."""
    paper = (row.get("paper") or {}).get(region) if row.get("paper") else None
    return None if paper is None else float(paper[index])


def render_main_tables(spec: DictConfig, records: list[RunRecord], book: Book) -> list[str]:
    """One markdown table per region: label columns, the row's number of seeds, then our mean ± t-interval per
    metric. The paper's absolute numbers are a table of their own (:func:`render_paper_tables`): they are on the real
    dataset with the full schedule, and a column of ours − paper would only measure the world."""
    t = spec.table
    lines: list[str] = []
    names = list(t.get("metric_names", t.metrics))
    for region, title in t.regions.items():
        lines += [f"### {title}", ""]
        header = list(t.row_header) + ["n"] + names
        lines.append("| " + " | ".join(header) + " |")
        lines.append("|" + "|".join(["---"] * len(t.row_header) + [":---:"] * (1 + len(names))) + "|")
        for row in t.rows:
            row_n = _runs_of(records, row.key)
            cells = list(row.labels) + [str(row_n)]
            for i, metric in enumerate(t.metrics):
                key = f"{region}/{metric}"
                cells.append(_fmt_cell(book.cell(records, row.key, key), row_n))
                p = paper_value(row, region, i)
                if p is not None:
                    book.paper.setdefault(row.key, {})[key] = p
            lines.append("| " + " | ".join(str(c) for c in cells) + " |")
        lines.append("")
    return lines


def render_paper_tables(spec: DictConfig) -> list[str]:
    """The LXL paper's own numbers for the rows that have them (real VoD validation set, 80 epochs): a table of its
    own, never subtracted from ours."""
    t = spec.table
    rows = [row for row in t.rows if row.get("paper")]
    if not rows:
        return []
    names = list(t.get("metric_names", t.metrics))
    lines = ["### The LXL paper's numbers (its real dataset and full schedule; not ours)", "",
             "| " + " | ".join(list(t.row_header) + [f"{n} {r}" for r in t.regions for n in names]) + " |",
             "|" + "|".join(["---"] * len(t.row_header) + [":---:"] * len(names) * len(t.regions)) + "|"]
    for row in rows:
        cells = list(row.labels) + [_paper(paper_value(row, r, i)) for r in t.regions for i in range(len(names))]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    return lines + [""]


def paper_differences(spec: DictConfig, boot: BootstrapResult | None, primary: str) -> list[dict]:
    """Our paired differences next to the paper's (row − reference, on the table's mAP column of each region), for
    every pair whose row and reference both have the paper's numbers: whether the signs agree and whether the
    paper's difference lies inside our (two-stage) interval."""
    if boot is None:
        return []
    t = spec.table
    by_key = {str(row.key): row for row in t.rows}
    metrics = list(t.metrics)
    idx = next((i for i, m in enumerate(metrics) if m.startswith("mAP")), None)
    if idx is None:
        return []
    out = []
    for d in boot.differences:
        region, _, key = d.metric.partition("/")
        if key != metrics[idx] or region not in t.regions:
            continue
        row, ref = by_key.get(d.row), by_key.get(d.reference)
        if row is None or ref is None:
            continue
        pr, pf = paper_value(row, region, idx), paper_value(ref, region, idx)
        if pr is None or pf is None:
            continue
        pd_ = round(pr - pf, 2)
        out.append({"row": d.row, "reference": d.reference, "metric": d.metric, "paper_delta": pd_,
                    "delta": d.delta, "ci95": list(d.ci95), "ci_excludes_zero": d.excludes_zero,
                    "sign_agrees": (d.delta > 0) == (pd_ > 0) if d.delta != 0 and pd_ != 0 else d.delta == pd_,
                    "paper_inside_ci": d.ci95[0] <= pd_ <= d.ci95[1], "primary": region == primary})
    return out


def render_paper_differences(spec: DictConfig, boot: BootstrapResult | None, primary: str, book: Book) -> list[str]:
    """The comparison with the paper that means something on another dataset: its differences beside ours, and
    Kendall's tau between the orders of its rows."""
    rows = paper_differences(spec, boot, primary)
    book.paper_differences = rows
    if not rows:
        return []
    labels = {row.key: " / ".join(str(v) for v in row.labels) for row in spec.table.rows}
    regions = dict(spec.table.regions)
    agree = sum(r["sign_agrees"] for r in rows)
    inside = sum(r["paper_inside_ci"] for r in rows)
    lines = ["### Our differences beside the paper's", "",
             "Δ = row − reference of the mAP, ours (mean over seeds, two-stage 95 % interval) and the paper's (its "
             "Table on the real VoD validation set). Absolute numbers on different data are not comparable; the "
             f"differences between lifts are what a reproduction can check. Signs agree in {agree} of {len(rows)}; "
             f"the paper's Δ lies inside our interval in {inside} of {len(rows)}.", "",
             "| row | reference | metric | paper Δ | our Δ | our 95 % CI | sign agrees | paper Δ in our CI |",
             "|---|---|---|:---:|:---:|:---:|:---:|:---:|"]
    for r in rows:
        region, _, key = r["metric"].partition("/")
        lines.append(f"| {labels.get(r['row'], r['row'])} | {labels.get(r['reference'], r['reference'])} | "
                     f"{key} {regions.get(region, region)} | {r['paper_delta']:+.2f} | {r['delta']:+.2f} | "
                     f"[{r['ci95'][0]:+.2f}, {r['ci95'][1]:+.2f}] | {'yes' if r['sign_agrees'] else 'no'} | "
                     f"{'yes' if r['paper_inside_ci'] else 'no'} |")
    lines.append("")
    for rk in boot.rankings:
        lines += [f"Kendall's τ between our order of the paper's rows ({', '.join(f'`{x}`' for x in rk.rows)}) by "
                  f"{rk.metric} and the paper's: **{rk.tau:+.2f}**, 95 % interval [{rk.ci95[0]:+.2f}, "
                  f"{rk.ci95[1]:+.2f}] (two-stage bootstrap; τ = 1: the same order, 0: unrelated, −1: reversed; "
                  f"seeds {', '.join(map(str, rk.seeds))}).", ""]
    return lines


def other_detectors(spec: DictConfig) -> list[dict]:
    """The sweep file's ``other_detectors``: what other detectors report for a lift of the table, as data."""
    out = []
    for d in spec.get("other_detectors") or []:
        out.append({"detector": str(d.detector), "row": str(d.row), "dataset": str(d.dataset),
                    "metric": str(d.metric), "entire_area": float(d.entire_area), "roi": float(d.roi),
                    "note": str(d.get("note") or "")})
    return out


def render_other_detectors(spec: DictConfig) -> list[str]:
    """The section of other detectors' published numbers: their results, not ours, and not comparable with them."""
    refs = other_detectors(spec)
    if not refs:
        return []
    labels = {row.key: " / ".join(map(str, row.labels)) for row in spec.table.rows}
    lines = ["### Other detectors' published results (not ours)", "",
             "What detectors built on these lifts report in their papers, from the sweep file's `other_detectors`. "
             "They are **another detector's results**: its own backbone, radar branch, schedule and the real dataset. "
             "They are not produced by this harness and are not comparable with the rows above.", "",
             "| detector | lift of this table | dataset | metric | entire area | RoI | note |",
             "|---|---|---|---|---:|---:|---|"]
    for d in refs:
        lines.append(f"| {d['detector']} | {labels.get(d['row'], d['row'])} | {d['dataset']} | {d['metric']} | "
                     f"{d['entire_area']:.2f} | {d['roi']:.2f} | {d['note']} |")
    lines.append("")
    return lines


def breakdown_regions(records: list[RunRecord], prefix: str) -> list[str]:
    return sorted({k.split("/")[0] for r in records for k in r.metrics if k.startswith(prefix)},
                  key=lambda s: [float(x) if x.replace(".", "").isdigit() else x for x in s.split("_")[1:]])


def render_breakdowns(spec: DictConfig, records: list[RunRecord], book: Book) -> list[str]:
    """Distance and lighting breakdown tables (those of the sweep file with the paper's numbers, plus any other
    ``dist_*`` / ``lighting_*`` regions the runs logged)."""
    t = spec.table
    lines: list[str] = []
    configured = list(spec.get("breakdowns") or [])
    seen = set()
    for b in configured:
        seen |= set(b.regions)
    for prefix, title in (("dist_", "Object distance"), ("lighting_", "Lighting conditions")):
        regions = [r for r in breakdown_regions(records, prefix) if r not in seen]
        if regions:
            configured.append(OmegaConf.create({"title": f"{title} (this run's dataset)",
                                                "regions": {r: r.split("_", 1)[1].replace("_", "-") + (
                                                    "m" if prefix == "dist_" else "") for r in regions},
                                                "metrics": [map_key(m) for m in BOX_METRICS], "paper": None}))
    for b in configured:
        regions = [r for r in b.regions if any(k.startswith(f"{r}/") for rec in records for k in rec.metrics)]
        if not regions:
            continue
        lines += [f"### {b.title}", ""]
        header = list(t.row_header) + ["n"]
        for m in b.metrics:
            for r in regions:
                header += [f"{m.replace('mAP_', '').upper()} mAP {b.regions[r]}"] + (["paper"] if b.paper else [])
        lines.append("| " + " | ".join(header) + " |")
        lines.append("|" + "|".join(["---"] * len(header)) + "|")
        for row in t.rows:
            row_n = _runs_of(records, row.key)
            cells = list(row.labels) + [str(row_n)]
            for m in b.metrics:
                for r in regions:
                    cells.append(_fmt_cell(book.cell(records, row.key, f"{r}/{m}"), row_n))
                    if b.paper:
                        pr = (b.paper.get(row.key) or {}).get(m)
                        p = float(pr[list(b.regions).index(r)]) if pr is not None else None
                        if p is not None:
                            book.paper.setdefault(row.key, {})[f"{r}/{m}"] = p
                        cells.append(_paper(p))
            lines.append("| " + " | ".join(str(c) for c in cells) + " |")
        lines.append("")
    return lines


def difference_metrics(spec: DictConfig, primary: str, metric: str = "mAP_3d") -> list[str]:
    """The metrics the paired differences are taken on: ``mAP_3d`` of the protocol's primary region, then of the
    table's other regions."""
    regions = [primary] + [r for r in spec.table.regions if r != primary]
    return [f"{r}/{metric}" for r in regions]


def render_differences(spec: DictConfig, boot: BootstrapResult | None, why_not: str | None) -> list[str]:
    """The paired differences table (row - reference) with the method stated, or why there is none: Δ, its
    two-stage interval and P(Δ>0), the validation-only interval, and the minimum detectable effect."""
    t = spec.table
    refs = list(t.get("references") or [])
    if not refs:
        return []
    lines = ["### Paired differences to the reference rows", ""]
    if boot is None:
        return lines + [f"Not computed: {why_not}.", ""]
    labels = {row.key: " / ".join(str(v) for v in row.labels) for row in t.rows}
    regions = dict(t.regions)
    unit = f"{boot.clusters} sequences ({boot.frames} frames)" if boot.unit == "sequence" else \
        f"{boot.clusters} frames, not sequences (see the note below)"
    lines += [f"Δ = row − reference of the official AP (percentage points), the mean over the seeds both rows have "
              f"of the same-seed difference. **95 % CI** (the main interval): {boot.method}; it includes training "
              f"randomness (initialisation, data order, augmentation) as well as which validation {boot.unit}s were "
              f"drawn. P(Δ>0) = share of those resamples with Δ > 0. **Bold**: the interval excludes 0. "
              f"**val-only CI**: {boot.method_validation}, for these trained models. Resampled unit: {unit}; "
              f"{boot.resamples} resamples, seed {boot.seed}; each resample's AP is the official evaluator's on the "
              f"resampled frames. **MDE**: the smallest true Δ this design (its seeds and {boot.unit}s) would resolve "
              f"at the 5 % level with 80 % power, (t₀.₉₇₅ + t₀.₈) × SE with the seeds' degrees of freedom and SE² = "
              f"var_seed / seeds + var_val (var_seed: the spread of the per-seed Δ, var_val: the val-only "
              f"variance); `lxl-report --plan Δ` gives the seeds and {boot.unit}s that would resolve Δ. "
              f"Took {boot.seconds:.1f} s (matching {boot.matching_seconds:.1f} s, resampling "
              f"{boot.resampling_seconds:.1f} s).", ""]
    lines += [f"> {n}." for n in boot.notes] + ([""] if boot.notes else [])
    lines += ["| row | reference | metric | Δ | 95 % CI | P(Δ>0) | val-only CI | MDE | seeds |",
              "|---|---|---|:---:|:---:|:---:|:---:|:---:|:---:|"]
    for d in boot.differences:
        region, _, key = d.metric.partition("/")
        delta = f"{d.delta:+.2f}"
        ci = f"[{d.ci95[0]:+.2f}, {d.ci95[1]:+.2f}]"
        if d.excludes_zero:
            delta, ci = f"**{delta}**", f"**{ci}**"
        civ = f"[{d.ci95_validation[0]:+.2f}, {d.ci95_validation[1]:+.2f}]"
        mde = "—" if d.mde is None else f"{d.mde:.2f}"
        lines.append(f"| {labels.get(d.row, d.row)} | {labels.get(d.reference, d.reference)} | "
                     f"{key} {regions.get(region, region)} | {delta} | {ci} | {d.p_improvement:.3f} | {civ} | "
                     f"{mde} | {len(d.seeds)} ({', '.join(map(str, d.seeds))}) |")
    lines.append("")
    return lines


def convergence(spec: DictConfig, boot: BootstrapResult | None) -> dict | None:
    """The sweep file's ``convergence`` (``goal``, ``rows: {row: [run at B, run at 4B]}``, optionally
    ``intermediate: {row: run at an intermediate budget}`` with its ``intermediate_label``, e.g. 2B) measured: each
    row's normalised AP, AP(B) / AP(4B) (and AP(2B) / AP(4B)), with its two-stage interval and whether it meets the
    goal, and Kendall's tau between the rows' order at B and at 4B. None when the sweep has no such field or no
    bootstrap ran."""
    conv = spec.get("convergence")
    if conv is None or boot is None:
        return None
    goal = float(conv.goal)
    ratios = {(q.row, q.of): q for q in boot.ratios}
    rows = []
    for name, (b, fb) in conv.rows.items():
        q = ratios.get((str(b), str(fb)))
        if q is None:
            rows.append({"row": str(name), "at_B": str(b), "at_4B": str(fb), "ratio": None, "ci95": None,
                         "meets_goal": None})
            continue
        rows.append({"row": str(name), "at_B": q.row, "at_4B": q.of, "ratio": q.value, "ci95": list(q.ci95),
                     "meets_goal": bool(q.value >= goal), "seeds": list(q.seeds), "metric": q.metric})
        m = ratios.get((str((conv.get("intermediate") or {}).get(name)), str(fb)))
        if m is not None:
            rows[-1]["intermediate"] = {"run": m.row, "ratio": m.value, "ci95": list(m.ci95),
                                        "meets_goal": bool(m.value >= goal), "seeds": list(m.seeds)}
    bs = [str(b) for b, _ in conv.rows.values()]
    tau = next((r.as_dict() for r in boot.rankings if list(r.rows) == [x for x in bs if x in r.rows]
                and all(isinstance(a, str) for a in r.against)), None)
    return {"goal": goal, "rows": rows, "order_B_vs_4B": tau,
            "intermediate_label": str(conv.get("intermediate_label", "2B"))}


def render_convergence(conv: dict | None) -> list[str]:
    if conv is None:
        return []
    measured = [r for r in conv["rows"] if r["ratio"] is not None]
    met = sum(r["meets_goal"] for r in measured)
    lines = ["### Convergence: AP at B over AP at 4B", "",
             f"Each row's normalised AP = (mean over seeds of its {measured[0]['metric'] if measured else 'mAP'} at "
             f"budget B) / (the same at 4B), each budget trained with its own schedule; 95 % interval from the "
             f"two-stage bootstrap (the same seeds and sequences drawn for both budgets). Goal: ≥ {conv['goal']:.2f} "
             f"for every row; met by {met} of {len(measured)} measured rows"
             + (f", {len(conv['rows']) - len(measured)} not measured" if len(measured) < len(conv["rows"]) else "")
             + ".", "",
             "| row | AP(B) / AP(4B) | 95 % CI | ≥ goal | seeds |", "|---|:---:|:---:|:---:|:---:|"]
    for r in conv["rows"]:
        if r["ratio"] is None:
            lines.append(f"| {r['row']} | — | — | — | — |")
            continue
        lines.append(f"| {r['row']} | {r['ratio']:.2f} | [{r['ci95'][0]:.2f}, {r['ci95'][1]:.2f}] | "
                     f"{'yes' if r['meets_goal'] else 'no'} | {len(r['seeds'])} |")
    lines.append("")
    mids = [r for r in conv["rows"] if r.get("intermediate")]
    if mids:
        lab = conv.get("intermediate_label", "2B")
        lines += [f"At the intermediate budget {lab} (its own schedule too), over the same 4B runs: met by "
                  f"{sum(r['intermediate']['meets_goal'] for r in mids)} of {len(mids)} rows.", "",
                  f"| row | AP({lab}) / AP(4B) | 95 % CI | ≥ goal | seeds |", "|---|:---:|:---:|:---:|:---:|"]
        for r in mids:
            m = r["intermediate"]
            lines.append(f"| {r['row']} | {m['ratio']:.2f} | [{m['ci95'][0]:.2f}, {m['ci95'][1]:.2f}] | "
                         f"{'yes' if m['meets_goal'] else 'no'} | {len(m['seeds'])} |")
        lines.append("")
    t = conv["order_B_vs_4B"]
    if t is not None:
        lines += [f"Kendall's τ between the rows' order at B and at 4B: **{t['tau']:+.2f}**, 95 % interval "
                  f"[{t['ci95'][0]:+.2f}, {t['ci95'][1]:+.2f}] (two-stage bootstrap; 1 = the same order).", ""]
    return lines


def render_report(spec: DictConfig, records: list[RunRecord], provenance: dict, plot_name: str | None,
                  boot: BootstrapResult | None = None, why_not: str | None = None,
                  book: Book | None = None, protocol: str | None = None, learning_plot: str | None = None) -> str:
    """The markdown report. ``protocol`` (``"vod"`` / ``"tj4d"``): with it, a "Learning curve" section of
    ``book.curves`` follows the main tables and paired differences, linking ``learning_plot`` when given."""
    t = spec.table
    book = book if book is not None else Book()
    rows_with_runs = [row.key for row in t.rows if any(r.row == row.key for r in records)]
    seeds = sorted({r.seed for r in records})
    per_row = {row.key: _runs_of(records, row.key) for row in t.rows}
    lines = [f"# {spec.get('title', spec.name)}", ""]
    lines += [
        f"Generated by `{provenance['command']}` from {len(records)} finished MLflow runs "
        f"(experiment `{spec.mlflow_experiment}`, store `{provenance['store']}`) on {provenance['date']}.",
        "",
        f"- **Dataset**: {provenance['dataset']}.",
        f"- **Preset**: {provenance['preset']}.",
        f"- **Seeds**: {len(seeds)} ({', '.join(map(str, seeds)) or 'none'}); runs per row: "
        + ", ".join(f"`{k}` {v}" for k, v in per_row.items()) + f". Cells are the mean over seeds ± the half-width "
        f"of its {int(CONFIDENCE * 100)} % t-interval (Student t with n − 1 degrees of freedom; `n` = seeds of the "
        "row, written in the cell where a metric has fewer); a single seed shows the value alone (n=1: no interval).",
        f"- **Metric**: official {provenance['protocol']} AP ({provenance['ap_formula']}), in percent; the headline "
        f"number is `mAP_3d` in `{provenance['primary_region']}`"
        + ("; the LXL paper's numbers (its real dataset and full schedule) are a table of their own, and its "
           "differences between rows stand beside ours." if has_paper(spec) else
           "; no row is the LXL paper's, so there is no paper comparison."),
        f"- **Predictions filtered before evaluation**: {provenance.get('prediction_filter', 'unknown')}.",
        f"- **Image encoder**: {provenance.get('image_encoder_text', 'not recorded')}.",
        f"- **Runs**: {provenance.get('run_folders', 'not recorded')}.",
        f"- **Code**: git `{provenance['git_commit']}`.",
        "",
    ]
    if spec.get("dataset_note"):
        lines += [f"> {spec.dataset_note}. Numbers on the synthetic data are not comparable to the paper's in "
                  "absolute terms; the comparison between rows is what the harness reproduces.", ""]
    missing = [row.key for row in t.rows if row.key not in rows_with_runs]
    if missing:
        lines += [f"Rows without a finished run: {', '.join(f'`{m}`' for m in missing)}.", ""]
    lines += render_main_tables(spec, records, book)
    lines += render_other_detectors(spec)
    lines += render_differences(spec, boot, why_not)
    lines += render_paper_differences(spec, boot, provenance.get("primary_region", "entire_area"), book)
    lines += render_paper_tables(spec)
    book.convergence = convergence(spec, boot)
    lines += render_convergence(book.convergence)
    if protocol is not None:
        learning, book.curve_changes = render_learning(book.curves, [str(row.key) for row in t.rows], len(records),
                                                       protocol, learning_plot if book.curves else None)
        lines += learning
    durations = {row.key: [r.duration_s for r in records if r.row == row.key and r.duration_s] for row in t.rows}
    if any(durations.values()):
        lines += ["### Training time per run", "", "| " + " | ".join(t.row_header) + " | minutes |",
                  "|" + "|".join(["---"] * (len(t.row_header) + 1)) + "|"]
        for row in t.rows:
            d = durations[row.key]
            if d:
                book.minutes[row.key] = round(statistics.fmean(d) / 60, 1)
            lines.append("| " + " | ".join(row.labels) + f" | {book.minutes[row.key]:.1f} |" if d else
                         "| " + " | ".join(row.labels) + " | — |")
        lines.append("")
    lines += render_breakdowns(spec, records, book)
    if plot_name:
        lines += [f"![{spec.name}]({plot_name})", ""]
    return "\n".join(lines)


def report_json(spec: DictConfig, records: list[RunRecord], provenance: dict, book: Book,
                boot: BootstrapResult | None, why_not: str | None) -> dict:
    """The report's numbers as data: every cell (mean, t-interval half-width, n), the paper's numbers and the
    differences to them, the paired differences and the bootstrap's settings, the learning curves and their last
    change, and the provenance."""
    rows = []
    for row in spec.table.rows:
        rows.append({
            "key": row.key, "labels": [str(v) for v in row.labels],
            "seeds": sorted(r.seed for r in records if r.row == row.key),
            "runs": [r.run_id for r in records if r.row == row.key],
            "metrics": {k: c.as_dict() for k, c in book.cells.get(row.key, {}).items()},
            "paper": book.paper.get(row.key, {}),
            "training_minutes": book.minutes.get(row.key),
            "image_encoder": provenance.get("image_encoder", {}).get(row.key),
        })
    if boot is not None:
        bootstrap = {"computed": True, **boot.as_dict()}
    else:
        bootstrap = {"computed": False, "reason": why_not}
    return {
        "title": str(spec.get("title", spec.name)), "sweep": str(spec.name),
        "references": [str(r) for r in spec.table.get("references") or []],
        "rows": rows,
        "other_detectors": other_detectors(spec),
        "differences": [d.as_dict() for d in boot.differences] if boot is not None else [],
        "paper_differences": book.paper_differences,
        "rankings": [r.as_dict() for r in boot.rankings] if boot is not None else [],
        "convergence": book.convergence,
        "bootstrap": bootstrap,
        "learning_curves": [c.as_dict() for c in book.curves],
        "learning_change": [c.as_dict() for c in book.curve_changes],
        "cells": {"statistic": "mean over seeds", "ci95": "half-width of the 95 % Student-t interval over seeds "
                  "(null for one seed)", "confidence": CONFIDENCE},
        **{k: v for k, v in provenance.items() if k != "image_encoder_text"},
    }
