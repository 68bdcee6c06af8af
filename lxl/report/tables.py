"""Paper tables regenerated from MLflow runs: gather the final metrics of a sweep's runs, aggregate over seeds and
render markdown in the paper's layout with the paper's numbers and the difference side by side."""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field

from omegaconf import DictConfig, OmegaConf

from lxl.eval.metric_names import BOX_METRICS, map_key
from lxl.harness.sweep_file import ROW_GROUP

FINAL = "final"  # metric prefix of the final evaluation (lxl.harness.train)


@dataclass
class RunRecord:
    """What a report needs of one finished run."""

    run_id: str
    row: str
    seed: int
    metrics: dict[str, float]  # "<region>/<metric>" -> AP
    duration_s: float | None = None
    params: dict[str, str] = field(default_factory=dict)


def row_key_of(params: dict[str, str], key: str) -> str | None:
    """A run's table row: the row lxl-sweep ran it as (param ``choice/sweep_row``), else its value of the table's row
    axis (``view_transform`` -> its name, ``model`` -> ``model.name``; runs logged before rows were recorded)."""
    for k in (f"choice/{ROW_GROUP}", key, f"{key}.name", f"choice/{key}"):
        if k in params:
            return params[k]
    return None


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
        out.append(RunRecord(r.info.run_id, row, int(r.data.params.get("seed", 0)), metrics, dur, dict(r.data.params)))
    return out


@dataclass
class Cell:
    mean: float | None
    std: float | None
    n: int

    def fmt(self) -> str:
        if self.mean is None:
            return "—"
        return f"{self.mean:.2f} ± {self.std:.2f}" if self.n > 1 else f"{self.mean:.2f}"


def aggregate(records: list[RunRecord], row: str, key: str) -> Cell:
    vals = [r.metrics[key] for r in records if r.row == row and key in r.metrics and r.metrics[key] == r.metrics[key]]
    if not vals:
        return Cell(None, None, 0)
    return Cell(statistics.fmean(vals), statistics.stdev(vals) if len(vals) > 1 else 0.0, len(vals))


def _delta(ours: Cell, paper: float | None) -> str:
    if ours.mean is None or paper is None:
        return "—"
    return f"{ours.mean - paper:+.2f}"


def _paper(v) -> str:
    return "—" if v is None else f"{float(v):.2f}"


def render_main_tables(spec: DictConfig, records: list[RunRecord]) -> list[str]:
    """One markdown table per region: label columns, then per metric ours / paper / difference."""
    t = spec.table
    lines: list[str] = []
    names = list(t.get("metric_names", t.metrics))
    for region, title in t.regions.items():
        lines += [f"### {title}", ""]
        header = list(t.row_header)
        for n in names:
            header += [n, "paper", "Δ"]
        lines.append("| " + " | ".join(header) + " |")
        lines.append("|" + "|".join(["---"] * len(t.row_header) + [":---:", ":---:", ":---:"] * len(names)) + "|")
        for row in t.rows:
            paper = (row.get("paper") or {}).get(region) if row.get("paper") else None
            cells = list(row.labels)
            for i, metric in enumerate(t.metrics):
                ours = aggregate(records, row.key, f"{region}/{metric}")
                p = None if paper is None else paper[i]
                cells += [ours.fmt(), _paper(p), _delta(ours, None if p is None else float(p))]
            lines.append("| " + " | ".join(str(c) for c in cells) + " |")
        lines.append("")
    return lines


def breakdown_regions(records: list[RunRecord], prefix: str) -> list[str]:
    return sorted({k.split("/")[0] for r in records for k in r.metrics if k.startswith(prefix)},
                  key=lambda s: [float(x) if x.replace(".", "").isdigit() else x for x in s.split("_")[1:]])


def render_breakdowns(spec: DictConfig, records: list[RunRecord]) -> list[str]:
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
        header = list(t.row_header)
        for m in b.metrics:
            for r in regions:
                header += [f"{m.replace('mAP_', '').upper()} mAP {b.regions[r]}"] + (["paper"] if b.paper else [])
        lines.append("| " + " | ".join(header) + " |")
        lines.append("|" + "|".join(["---"] * len(header)) + "|")
        for row in t.rows:
            cells = list(row.labels)
            for m in b.metrics:
                for r in regions:
                    cells.append(aggregate(records, row.key, f"{r}/{m}").fmt())
                    if b.paper:
                        pr = (b.paper.get(row.key) or {}).get(m)
                        cells.append(_paper(pr[list(b.regions).index(r)] if pr is not None else None))
            lines.append("| " + " | ".join(str(c) for c in cells) + " |")
        lines.append("")
    return lines


def render_report(spec: DictConfig, records: list[RunRecord], provenance: dict, plot_name: str | None) -> str:
    t = spec.table
    rows_with_runs = [row.key for row in t.rows if any(r.row == row.key for r in records)]
    seeds = sorted({r.seed for r in records})
    per_row = {row.key: sum(1 for r in records if r.row == row.key) for row in t.rows}
    lines = [f"# {spec.get('title', spec.name)}", ""]
    lines += [
        f"Generated by `{provenance['command']}` from {len(records)} finished MLflow runs "
        f"(experiment `{spec.mlflow_experiment}`, store `{provenance['store']}`) on {provenance['date']}.",
        "",
        f"- **Dataset**: {provenance['dataset']}.",
        f"- **Preset**: {provenance['preset']}.",
        f"- **Seeds**: {len(seeds)} ({', '.join(map(str, seeds)) or 'none'}); runs per row: "
        + ", ".join(f"`{k}` {v}" for k, v in per_row.items()) + ". Cells are mean ± sample std over seeds "
        "(a single value when one seed).",
        f"- **Metric**: official {provenance['protocol']} AP ({provenance['ap_formula']}), in percent; the headline "
        f"number is `mAP_3d` in `{provenance['primary_region']}`; `paper` is the LXL paper's number for its real "
        "dataset and full schedule, `Δ` = ours − paper.",
        f"- **Predictions filtered before evaluation**: {provenance.get('prediction_filter', 'unknown')}.",
        f"- **Code**: git `{provenance['git_commit']}`.",
        "",
    ]
    if spec.get("dataset_note"):
        lines += [f"> {spec.dataset_note}. Numbers on the synthetic data are not comparable to the paper's in "
                  "absolute terms; the comparison between rows is what the harness reproduces.", ""]
    missing = [row.key for row in t.rows if row.key not in rows_with_runs]
    if missing:
        lines += [f"Rows without a finished run: {', '.join(f'`{m}`' for m in missing)}.", ""]
    lines += render_main_tables(spec, records)
    durations = {row.key: [r.duration_s for r in records if r.row == row.key and r.duration_s] for row in t.rows}
    if any(durations.values()):
        lines += ["### Training time per run", "", "| " + " | ".join(t.row_header) + " | minutes |",
                  "|" + "|".join(["---"] * (len(t.row_header) + 1)) + "|"]
        for row in t.rows:
            d = durations[row.key]
            lines.append("| " + " | ".join(row.labels) + f" | {statistics.fmean(d) / 60:.1f} |" if d else
                         "| " + " | ".join(row.labels) + " | — |")
        lines.append("")
    lines += render_breakdowns(spec, records)
    if plot_name:
        lines += [f"![{spec.name}]({plot_name})", ""]
    return "\n".join(lines)


def plot(spec: DictConfig, records: list[RunRecord], path) -> None:
    """Grouped bars of the mAP per row and region: ours (mean, std error bars) next to the paper's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = spec.table
    regions = list(t.regions)
    metric = t.metrics[-1]
    rows = list(t.rows)
    fig, axes = plt.subplots(1, len(regions), figsize=(5.5 * len(regions), 3.8), squeeze=False)
    for ax, region in zip(axes[0], regions):
        xs = range(len(rows))
        ours = [aggregate(records, r.key, f"{region}/{metric}") for r in rows]
        paper = [None if not r.get("paper") else float(r.paper[region][-1]) for r in rows]
        ax.bar([x - 0.2 for x in xs], [o.mean or 0 for o in ours], 0.4, yerr=[o.std or 0 for o in ours],
               label="ours", color="#1f77b4", capsize=3)
        ax.bar([x + 0.2 for x in xs], [p if p is not None else math.nan for p in paper], 0.4, label="paper",
               color="#bbbbbb")
        ax.set_xticks(list(xs), [r.key for r in rows], rotation=30, ha="right", fontsize=8)
        ax.set_title(f"{t.regions[region]}: {t.get('metric_names', t.metrics)[-1]}", fontsize=9)
        ax.set_ylabel("AP (%)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
