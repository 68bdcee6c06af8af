"""``lxl-gate``: build the illumination-gated detector from LXL and LXL-R runs and measure whether the gate helps.

    lxl-gate --lxl outputs/gate_small/runs/lxl_occupancy-s{0,1,2} \\
             --lxl-r outputs/gate_small/runs/lxl_r-s{0,1,2} --out outputs/gate_small_eval --report reports/gated.md

Runs are paired in the order given (the i-th LXL with the i-th LXL-R; their seeds are recorded). For each pair
(:mod:`lxl.deploy.gate` has the method): both checkpoints predict the **train** split, where the thresholds are
chosen; then both predict the validation split, the gate routes each validation frame by its image alone, and
LXL, LXL-R and the gated model are evaluated with the official metrics, overall and per ``lighting`` tag. Written
under ``--out`` (a new folder): ``s<seed>/gate.json`` (the deployable gated model: ``lxl-predict
checkpoint=.../gate.json``), the search over the train candidates, the three models' validation prediction files,
their metrics; and ``--report``: the table (mean over the pairs and its 95 % t-interval) and the paired
cluster-bootstrap differences (gated - LXL, gated - LXL-R) with their 95 % intervals, the statistics of
``lxl-report``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from lxl.errors import ConfigError, DataFormatError

ROWS = ("lxl", "lxl_r", "gated")
ROW_NAMES = {"lxl": "LXL", "lxl_r": "LXL-R (radar only)", "gated": "Gated (LXL-R when badly lit)"}
TAG = "lighting"


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="lxl-gate", description=__doc__.split("\n")[0])
    ap.add_argument("--lxl", nargs="+", required=True, help="LXL run folders (each with checkpoints/best.pt)")
    ap.add_argument("--lxl-r", nargs="+", required=True, help="LXL-R run folders, paired in order with --lxl")
    ap.add_argument("--out", required=True, help="a new folder for the gates, predictions and metrics")
    ap.add_argument("--report", default=None, help="the markdown report to write (refused if it exists, unless "
                    "--overwrite)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --report")
    ap.add_argument("--resamples", type=int, default=1000, help="bootstrap resamples")
    ap.add_argument("--batch-size", type=int, default=2)
    ap.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True)
    return ap


def _checkpoint(run: str) -> Path:
    p = Path(run).expanduser()
    p = p / "checkpoints" / "best.pt" if p.is_dir() else p
    if not p.is_file():
        raise ConfigError("--lxl / --lxl-r", "run folders with checkpoints/best.pt (or checkpoint files)", str(run))
    return p


def preflight(ckpts: list[tuple[Path, Path]]) -> None:
    """Every pair checked before anything is written or predicted: an LXL and an LXL-R checkpoint read the same way,
    all pairs on the same dataset and splits, no LXL seed twice (each pair's folder is named by it)."""
    from lxl.deploy.gate import compatible
    from lxl.deploy.load import read_config

    seen: dict[int, Path] = {}
    first = None
    for a, b in ckpts:
        (c1, s1), (c2, s2) = read_config(a), read_config(b)
        compatible(c1, c2, s1, s2, f"--lxl {a} / --lxl-r {b}")
        seed = int(c1.seed)
        if seed in seen:
            raise ConfigError("--lxl", "LXL runs of distinct seeds (each pair's folder is s<seed>)",
                              f"seed {seed} in {seen[seed]} and {a}")
        seen[seed] = a
        where = (str(c1.dataset.root), str(c1.dataset.train_split), str(c1.dataset.val_split))
        if first is None:
            first = where
        elif where != first:
            raise ConfigError("--lxl", "runs of one dataset and split (the pairs are compared frame by frame)",
                              f"{a}: {where} vs {first}")


def predict_both(lxl, lxl_r, cfg, stats, split: str, batch_size: int, progress: bool):
    """(frame id -> LXL labels, -> LXL-R labels, -> illumination, the reader, the FramePredictions of both) on a
    split, as lxl-eval writes them (LXL's valid-box filter when the config asks for it)."""
    import torch
    from tqdm import tqdm

    from lxl.data.pipeline import build_dataset, build_loader
    from lxl.deploy.gate import batch_illumination
    from lxl.eval.export import filter_valid_predictions, predictions_to_labels
    from lxl.harness.predict import frame_predictions

    ds = build_dataset(cfg, split, False, stats)
    loader = build_loader(cfg, ds, batch_size, False)
    pcr = tuple(float(v) for v in cfg.grid.pcr)
    flt = bool(cfg.evaluation.valid_box_filter)
    raw = {"lxl": {}, "lxl_r": {}}
    factors = {}
    with torch.no_grad():
        for batch in tqdm(loader, desc=f"predict {split}", unit="batch", disable=not progress, leave=False):
            for f, ill in zip(batch.frame_ids, batch_illumination(batch)):
                factors[f] = ill
            for key, m in (("lxl", lxl), ("lxl_r", lxl_r)):
                fp = frame_predictions(ds.reader, batch, m.predict(batch))
                raw[key].update({f: filter_valid_predictions(p, pcr) if flt else p for f, p in fp.items()})
    labels = {k: {f: predictions_to_labels(p) for f, p in v.items()} for k, v in raw.items()}
    return labels["lxl"], labels["lxl_r"], factors, ds.reader, raw


def _glare_of(cfg) -> float | None:
    from omegaconf import OmegaConf

    v = OmegaConf.select(cfg, "dataset.synth.glare")
    return None if v is None else float(v)


def run_pair(lxl_ckpt: Path, lxl_r_ckpt: Path, out: Path, batch_size: int, progress: bool, log) -> dict:
    """One LXL / LXL-R pair: the gate chosen on train, the three models evaluated on val (see the module doc)."""
    from lxl.data.readers import read_tags
    from lxl.deploy.gate import choose_thresholds, compatible, gated_labels, write_gate_file
    from lxl.deploy.load import load_checkpoint
    from lxl.eval import evaluate_labels
    from lxl.eval import metric_names as mn
    from lxl.eval.export import export_predictions
    from lxl.harness.predict import ground_truth
    from lxl.io import write_json_atomic

    m1, c1, s1 = load_checkpoint(lxl_ckpt)
    m2, c2, s2 = load_checkpoint(lxl_r_ckpt)
    compatible(c1, c2, s1, s2, "--lxl / --lxl-r")
    seeds = (int(c1.seed), int(c2.seed))
    protocol = str(c1.dataset.kind)
    t0 = time.perf_counter()
    a, b, fac, reader, _ = predict_both(m1, m2, c1, s1, str(c1.dataset.train_split), batch_size, progress)
    gt_train = ground_truth(reader, reader.frame_ids)
    choice = choose_thresholds(gt_train, a, b, fac, protocol)
    log(f"lxl-gate: seeds {seeds}: train ({len(a)} frames): gate {choice.thresholds.describe()}, train mAP_3d "
        f"{choice.score:.2f}, {choice.switched} frames to LXL-R ({time.perf_counter() - t0:.0f} s)")
    a, b, vfac, vreader, raw = predict_both(m1, m2, c1, s1, str(c1.dataset.val_split), batch_size, progress)
    gt = ground_truth(vreader, vreader.frame_ids)
    tags = {f: read_tags(vreader.tags_path(f)) for f in vreader.frame_ids}
    runs = {"lxl": a, "lxl_r": b, "gated": gated_labels(a, b, vfac, choice.thresholds)}
    routed = {f: choice.thresholds.radar_only(vfac[f]) for f in vreader.frame_ids}
    pair = out / f"s{seeds[0]}"
    metrics = {}
    for k, labels in runs.items():
        res = evaluate_labels(gt, labels, protocol=protocol, tags=tags, tag_key=TAG)
        metrics[k] = {f"{r}/{m}": v for r, vals in res.items() if r != "meta" for m, v in vals.items()}
    for k in ("lxl", "lxl_r"):
        export_predictions(pair / f"predictions_{k}", raw[k], dataset=vreader.spec.name, frame_ids=vreader.frame_ids)
    gated_raw = {f: (raw["lxl_r"] if routed[f] else raw["lxl"])[f] for f in vreader.frame_ids}
    export_predictions(pair / "predictions_gated", gated_raw, dataset=vreader.spec.name, frame_ids=vreader.frame_ids)
    chosen_on = {"split": str(c1.dataset.train_split), "frames": len(fac), "dataset": str(c1.dataset.root),
                 "metric": "primary region mAP_3d"}
    write_gate_file(pair / "gate.json", lxl_ckpt, lxl_r_ckpt, choice, chosen_on)
    write_json_atomic(pair / "train_search.json", {"chosen": choice.thresholds.as_dict(), "score": choice.score,
                                                   "candidates": choice.scores})
    by_tag = {}
    for f, r in routed.items():
        v = tags[f].get(TAG, "none")
        n, k = by_tag.get(v, (0, 0))
        by_tag[v] = (n + 1, k + int(r))
    switching = [c for c in choice.scores if c["switched"] > 0]
    best_switching = max(switching, key=lambda c: c["score"]) if switching else None
    result = {"seeds": list(seeds), "lxl": str(lxl_ckpt), "lxl_r": str(lxl_r_ckpt),
              "dataset": str(c1.dataset.root), "glare": _glare_of(c1),
              "off_score": next(c["score"] for c in choice.scores
                                if all(v is None for v in c["thresholds"].values())),
              "best_switching": None if best_switching is None else
              {"thresholds": best_switching["thresholds"], "score": best_switching["score"],
               "switched": best_switching["switched"]},
              "thresholds": choice.thresholds.as_dict(), "thresholds_text": choice.thresholds.describe(),
              "train_score": choice.score, "train_switched": choice.switched, "train_frames": len(fac),
              "val_routed": {v: {"frames": n, "to_lxl_r": k} for v, (n, k) in sorted(by_tag.items())},
              "metrics": metrics,
              "val_factors": {f: x.as_dict() for f, x in vfac.items()}}
    write_json_atomic(pair / "result.json", result)
    key = f"{mn.primary_region(protocol)}/mAP_3d"
    log(f"lxl-gate: seeds {seeds}: val {key} LXL {metrics['lxl'][key]:.2f}, LXL-R {metrics['lxl_r'][key]:.2f}, "
        f"gated {metrics['gated'][key]:.2f}; {sum(routed.values())} of {len(routed)} val frames to LXL-R")
    return {"result": result, "gt": gt, "runs": runs, "tags": tags, "protocol": protocol,
            "frame_ids": list(vreader.frame_ids)}


def bootstrap(pairs: list[dict], resamples: int):
    """Paired cluster bootstrap of gated - LXL, gated - LXL-R and LXL - LXL-R, overall and per lighting value."""
    import numpy as np

    from lxl.eval import metric_names as mn
    from lxl.eval.bootstrap import match_tables
    from lxl.eval.protocols import Region, get_protocol, official_regions
    from lxl.report.stats import SEQUENCE_TAG, bootstrap_table

    first = pairs[0]
    protocol = first["protocol"]
    frames = sorted(first["frame_ids"])
    values = sorted({first["tags"][f].get(TAG) for f in frames} - {None})
    regions = [*official_regions(get_protocol(protocol)),
               *(Region(mn.tag_region(TAG, v), frames=np.asarray([first["tags"][f].get(TAG) == v for f in frames]))
                 for v in values)]
    primary = mn.primary_region(protocol)
    metrics = [f"{primary}/mAP_3d", f"{primary}/mAP_bev", *(f"{mn.tag_region(TAG, v)}/mAP_3d" for v in values)]
    tables = {}
    for p in pairs:
        s = p["result"]["seeds"][0]
        for k in ROWS:
            tables[(k, s)] = match_tables(p["gt"], p["runs"][k], protocol, regions=regions, metrics=["3d", "bev"])
    sequences = {f: t[SEQUENCE_TAG] for f, t in first["tags"].items() if SEQUENCE_TAG in t}
    return bootstrap_table(first["gt"], {}, [("gated", "lxl"), ("gated", "lxl_r"), ("lxl", "lxl_r")], metrics,
                           protocol, sequences=sequences, resamples=resamples, seed=0, tables=tables), metrics


def render(pairs: list[dict], boot, metrics: list[str], command: str) -> str:
    from lxl.deploy.gate import Thresholds
    from lxl.eval import metric_names as mn
    from lxl.report.runs import display_path
    from lxl.report.stats import t_interval

    protocol = pairs[0]["protocol"]
    primary = mn.primary_region(protocol)
    values = sorted({k.split("/")[0][len(TAG) + 1:] for k in pairs[0]["result"]["metrics"]["lxl"]
                     if k.startswith(f"{TAG}_")})
    cols = [(f"{primary}/mAP_3d", f"3D mAP ({primary})"), (f"{primary}/mAP_bev", f"BEV mAP ({primary})"),
            *((f"{mn.tag_region(TAG, v)}/mAP_3d", f"3D mAP {v}") for v in values)]
    n = len(pairs)
    lines = [
        "# Illumination-gated fallback to LXL-R (generated by lxl-gate)", "",
        f"Command: `{command}`", "",
        f"{n} LXL / LXL-R pairs (seeds {', '.join(str(p['result']['seeds']) for p in pairs)}), evaluated on the "
        f"validation split of `{display_path(pairs[0]['result']['dataset'])}` (synthetic world glare = "
        f"{pairs[0]['result']['glare']}) with the official {protocol} metrics. "
        "**Synthetic data at the small preset: these numbers are not the paper's.** The gate routes a frame to "
        "LXL-R by its image alone (mean luminance, saturated fraction); its thresholds were chosen on the train "
        "split only (the official AP of the gated train predictions over a grid of train quantiles; ties to the "
        "gate that switches fewer frames). Each run's checkpoint is its best epoch on the validation split (as "
        "every report's runs); the gate itself never sees validation.", "",
        "## Results (mean over the pairs ± half-width of the 95 % t-interval)", "",
        "| Model | " + " | ".join(c for _, c in cols) + " |", "|---|" + "---|" * len(cols),
    ]
    for k in ROWS:
        cells = []
        for key, _ in cols:
            iv = t_interval([p["result"]["metrics"][k].get(key, float("nan")) for p in pairs])
            if iv.mean is None or iv.mean != iv.mean:
                cells.append("n/a")
                continue
            cells.append(f"{iv.mean:.2f}" + (f" ± {iv.half_width:.2f}" if iv.half_width is not None else ""))
        lines.append(f"| {ROW_NAMES[k]} | " + " | ".join(cells) + " |")
    lines += ["", "## Gates (chosen on train) and the validation frames they route to LXL-R", "",
              "| Seeds | Gate | Train frames to LXL-R | Train mAP_3d (gated) | Train mAP_3d, gate off | "
              "Best gate switching >= 1 train frame: train mAP_3d (frames) | " +
              " | ".join(f"val {v}: to LXL-R" for v in values) + " |",
              "|---|---|---|---|---|---|" + "---|" * len(values)]
    for p in pairs:
        r = p["result"]
        routed = " | ".join(f"{r['val_routed'].get(v, {}).get('to_lxl_r', 0)} of "
                            f"{r['val_routed'].get(v, {}).get('frames', 0)}" for v in values)
        bs = r.get("best_switching")
        alt = "none" if bs is None else f"{bs['score']:.2f} ({bs['switched']})"
        lines.append(f"| {r['seeds']} | {r['thresholds_text']} | {r['train_switched']} of {r['train_frames']} | "
                     f"{r['train_score']:.2f} | {r['off_score']:.2f} | {alt} | {routed} |")
    lines += ["", "## Paired differences (95 % cluster-bootstrap intervals)", "",
              f"{boot.resamples} resamples of {boot.clusters} {boot.unit}s ({boot.frames} frames); the same "
              "resample for both models and every pair; a difference is resolved when its interval excludes 0.", "",
              "| Difference | Metric | Δ (mean over pairs) | 95 % interval | P(Δ > 0) | Resolved |",
              "|---|---|---|---|---|---|"]
    for d in boot.differences:
        lines.append(f"| {ROW_NAMES[d.row].split(' (')[0]} − {ROW_NAMES[d.reference].split(' (')[0]} | {d.metric} | "
                     f"{d.delta:+.2f} | [{d.ci95[0]:+.2f}, {d.ci95[1]:+.2f}] | {d.p_improvement:.2f} | "
                     f"{'yes' if d.excludes_zero else 'no'} |")
    for note in boot.notes:
        lines.append(f"\nNote: {note}")
    g = {d.metric: d for d in boot.differences if d.row == "gated" and d.reference == "lxl"}
    main = g.get(f"{primary}/mAP_3d")
    if main is not None:
        verdict = ("helps" if main.ci95[0] > 0 else "hurts" if main.ci95[1] < 0 else
                   "neither helps nor hurts resolvably")
        text = (f"On this data the gate {verdict} over LXL alone: {main.delta:+.2f} 3D mAP ({primary}), 95 % "
                f"interval [{main.ci95[0]:+.2f}, {main.ci95[1]:+.2f}].")
        if all(Thresholds.from_dict(p["result"]["thresholds"]).off for p in pairs):
            text = ("On this data the gate does not help: it stayed off for every pair (no threshold raised the "
                    "gated train AP above LXL's), so the gated model is LXL on every validation frame.")
        lines += ["", "## Does the gate help?", "", text]
        base = {d.metric: d for d in boot.differences if d.row == "lxl" and d.reference == "lxl_r"}
        for v in values:
            d = base.get(f"{mn.tag_region(TAG, v)}/mAP_3d")
            if d is not None:
                side = ("LXL is better" if d.ci95[0] > 0 else "LXL-R is better" if d.ci95[1] < 0 else
                        "neither is resolvably better")
                lines.append(f"In {v} frames LXL − LXL-R is {d.delta:+.2f} 3D mAP [{d.ci95[0]:+.2f}, "
                             f"{d.ci95[1]:+.2f}]: {side}" + (" there, so a gate sending them to LXL-R has nothing "
                                                             "to gain." if d.ci95[0] > 0 else "."))
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    out = Path(args.out).expanduser()
    report = Path(args.report).expanduser() if args.report else None
    try:
        if len(args.lxl) != len(args.lxl_r):
            raise ConfigError("--lxl / --lxl-r", "as many LXL runs as LXL-R runs (they are paired in order)",
                              f"{len(args.lxl)} and {len(args.lxl_r)}")
        if out.exists() or out.is_symlink():
            raise ConfigError("--out", "a new folder (lxl-gate never writes into an existing one)", str(out))
        if report is not None and report.exists() and not args.overwrite:
            raise ConfigError("--report", "a file that does not exist yet (or --overwrite)", str(report))
        ckpts = [(_checkpoint(a), _checkpoint(b)) for a, b in zip(args.lxl, args.lxl_r)]
        preflight(ckpts)
        out.mkdir(parents=True)
        pairs = [run_pair(a, b, out, args.batch_size, args.progress, log=lambda m: print(m, flush=True))
                 for a, b in ckpts]
        boot, metrics = bootstrap(pairs, args.resamples)
    except (ConfigError, DataFormatError) as e:
        print(f"lxl-gate: error: {e}", file=sys.stderr, flush=True)
        return 2
    except ValueError as e:  # the bootstrap's: e.g. fewer than two validation frames
        print(f"lxl-gate: error: bootstrap: {e}", file=sys.stderr, flush=True)
        return 2
    from lxl.io import write_json_atomic, write_text_atomic

    command = "lxl-gate " + " ".join(argv if argv is not None else sys.argv[1:])
    text = render(pairs, boot, metrics, command)
    write_json_atomic(out / "gate_report.json", {"pairs": [p["result"] | {"val_factors": None} for p in pairs],
                                                 "bootstrap": boot.as_dict(),
                                                 "differences": [d.as_dict() for d in boot.differences]})
    write_text_atomic(out / "gate_report.md", text)
    if report is not None:
        write_text_atomic(report, text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
