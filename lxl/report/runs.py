"""What a sweep's runs are: which preset of the sweep file and which dataset each run was trained with, read from
the run's tags and params (never assumed from the command line), so that a report names what it reports.

``lxl.harness.train`` tags every run with ``preset`` (the Hydra ``experiment`` choice), ``dataset`` (the dataset kind,
i.e. the evaluation protocol) and ``synthetic``, and logs the resolved config as params. A run belongs to the
sweep-file preset whose experiment equals its ``preset`` tag and whose composed config agrees with the run's params
on every key that some preset of the file overrides (two presets of one experiment, e.g. TJ4D ``paper`` and
``small``, differ exactly there).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import yaml
from omegaconf import DictConfig, OmegaConf

from lxl.eval.metric_names import PROTOCOL_REGIONS
from lxl.harness.config import NON_SEMANTIC_KEYS, NON_SEMANTIC_TRAINER_KEYS

NAMES = {"vod": "VoD", "tj4d": "TJ4DRadSet"}


class ReportError(ValueError):
    """A user-facing problem with the runs or options of a report (printed as one line, exit 2)."""


@dataclass(frozen=True)
class RunIdentity:
    """The preset(s) of the sweep file a run matches and its dataset."""

    experiment: str
    presets: tuple[str, ...]  # the matching presets of the sweep file (empty: none; several: identical presets)
    protocol: str  # "vod" / "tj4d"
    dataset: str  # human-readable, the same string for runs on the same data

    @property
    def preset_label(self) -> str:
        if len(self.presets) == 1:
            return self.presets[0]
        if not self.presets:
            return f"experiment={self.experiment} (no preset of the sweep file)"
        return " = ".join(self.presets)


def display_path(path: str | Path) -> str:
    """A path fit for a committed report: relative to the working directory when below it, else the last two
    components (``sweeps/ablation.yaml``, ``ablation_small/mlflow.db``); never the machine's absolute path."""
    path = Path(path).resolve()
    cwd = Path.cwd().resolve()
    if path.is_relative_to(cwd):
        return path.relative_to(cwd).as_posix()
    return Path(*path.parts[-2:]).as_posix()


def _value(text):
    """A param string (``str()`` of a resolved config value) or override value as plain Python."""
    if not isinstance(text, str):
        return text
    if text == "None":  # str(None) of a null config value
        return None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def _same(a, b) -> bool:
    a, b = _value(a), _value(b)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return float(a) == float(b)
    return a == b


def _semantic(key: str) -> bool:
    """Whether a config key changes what a run computes (as ``lxl.harness.config.config_hash`` counts it): a preset's
    ``trainer.num_workers`` or ``trainer.progress`` does not tell runs apart."""
    top, _, rest = key.partition(".")
    return top not in NON_SEMANTIC_KEYS and not (top == "trainer" and rest in NON_SEMANTIC_TRAINER_KEYS)


def override_keys(spec: DictConfig) -> list[str]:
    """The config keys that the presets of a sweep file set (``trainer.epochs`` of ``trainer.epochs=4``), less
    those that do not change results."""
    keys: list[str] = []
    for p in spec.presets.values():
        for o in p.get("overrides") or []:
            key = str(o).split("=", 1)[0].lstrip("+")
            if key and not key.startswith("~") and "/" not in key and _semantic(key) and key not in keys:
                keys.append(key)
    return keys


_SIGNATURES: dict[str, dict[str, tuple[str, dict]]] = {}


def preset_signatures(spec: DictConfig) -> dict[str, tuple[str, dict]]:
    """``{preset: (experiment, {key: value})}``: each preset's values of the keys any preset overrides, from its
    composed config (so a preset without overrides still has the experiment's values of those keys). Cached per
    presets section (composing takes about a second a preset)."""
    cache_key = OmegaConf.to_yaml(spec.presets)
    if cache_key not in _SIGNATURES:
        _SIGNATURES[cache_key] = _compose_signatures(spec)
    return _SIGNATURES[cache_key]


def _compose_signatures(spec: DictConfig) -> dict[str, tuple[str, dict]]:
    from lxl.api import compose, config_dir

    keys = override_keys(spec)
    out = {}
    for name, p in spec.presets.items():
        values: dict = {}
        if keys:
            cfg = compose([f"experiment={p.experiment}", *[str(o) for o in p.get("overrides") or []]])
            for k in keys:
                v = OmegaConf.select(cfg, k, default=None)
                if OmegaConf.is_config(v) and "name" in v and (config_dir() / k).is_dir():
                    v = v.name  # a config group (view_transform=lxl_occupancy): a run's param is the option's name
                values[k] = OmegaConf.to_container(v, resolve=True) if OmegaConf.is_config(v) else v
        out[str(name)] = (str(p.experiment), values)
    return out


def dataset_of(tags: dict, params: dict) -> tuple[str, str]:
    """(protocol, description) of a run's dataset, from its ``dataset`` / ``synthetic`` tags (params as a fallback
    for runs logged before those tags). No machine path: a real dataset is named by its folder's name."""
    kind = tags.get("dataset") or params.get("dataset.kind") or "?"
    synth_frames = params.get("dataset.synth.frames")
    synthetic = tags.get("synthetic")
    synthetic = (synthetic == "True") if synthetic is not None else synth_frames not in (None, "None")
    name = NAMES.get(kind, kind)
    split = params.get("dataset.val_split", "?")
    if synthetic:
        desc = (f"synthetic {name} layout ({synth_frames} frames, seed {params.get('dataset.synth.seed')}, "
                f"images {params.get('dataset.synth.image_size')} x scale {params.get('dataset.image_scale')}), "
                f"split `{split}` evaluated")
    else:
        root = params.get("dataset.root")
        desc = f"{name} (folder `{Path(root).name}`), split `{split}` evaluated" if root else \
            f"{name}, split `{split}` evaluated"
    return kind, desc


def identify(run, signatures: dict[str, tuple[str, dict]]) -> RunIdentity:
    tags, params = run.data.tags, run.data.params
    experiment = tags.get("preset") or params.get("choice/experiment") or "none"
    matches = []
    for name, (exp, values) in signatures.items():
        if exp != experiment:
            continue
        if all(k not in params or _same(params[k], v) for k, v in values.items()):
            matches.append(name)
    protocol, dataset = dataset_of(tags, params)
    return RunIdentity(experiment, tuple(matches), protocol, dataset)


def _counts(items) -> str:
    return ", ".join(f"{k} ({n} run{'s' if n != 1 else ''})" for k, n in sorted(Counter(items).items()))


def select_runs(runs: list, spec: DictConfig, preset: str | None, where: str, sweep_file: str = "the sweep file",
                signatures: dict[str, tuple[str, dict]] | None = None) -> tuple[list, RunIdentity, list[str]]:
    """The runs of one preset and one dataset: ``preset`` if given, else the only preset the runs have.

    Returns ``(runs, identity, notes)``; raises :class:`ReportError` (one line) when ``preset`` matches no run,
    when the runs mix presets and none was picked, when they mix datasets, or when the sweep file's table regions
    are not regions of the runs' protocol.
    """
    signatures = signatures if signatures is not None else preset_signatures(spec)
    ids = [identify(r, signatures) for r in runs]
    notes: list[str] = []
    if preset is not None:
        keep = [i for i, ident in enumerate(ids) if preset in ident.presets]
        if not keep:
            exp = signatures[preset][0] if preset in signatures else "?"
            raise ReportError(f"{where}: --preset {preset}: no finished run of this sweep has preset {preset!r} "
                              f"(experiment {exp}); presets found: {_counts(i.preset_label for i in ids)}")
        left = [ids[i].preset_label for i in range(len(ids)) if i not in set(keep)]
        if left:
            notes.append(f"left out {len(left)} run(s) of other presets: {_counts(left)}")
    else:
        labels = {i.presets for i in ids}
        if len(labels) > 1:
            raise ReportError(f"{where}: the runs have several presets: {_counts(i.preset_label for i in ids)}; "
                              "a table shows one: pick it with --preset")
        only = next(iter(labels))
        if len(only) != 1:
            why = ("match no preset of the sweep file (its overrides differ)" if not only else
                   f"match several identical presets ({', '.join(only)})")
            raise ReportError(f"{where}: the runs ({_counts(i.preset_label for i in ids)}) {why}; pick a preset "
                              "with --preset or add the runs' configuration as a preset of the sweep file")
        keep = list(range(len(ids)))
    datasets = {(ids[i].protocol, ids[i].dataset) for i in keep}
    if len(datasets) > 1:
        raise ReportError(f"{where}: the runs are on several datasets: {_counts(ids[i].dataset for i in keep)}; "
                          "a table compares one dataset (write each dataset's sweep to its own --output)")
    chosen = ids[keep[0]]
    if preset is not None:
        chosen = RunIdentity(chosen.experiment, (preset,), chosen.protocol, chosen.dataset)
    regions = PROTOCOL_REGIONS.get(chosen.protocol)
    if regions is None:
        raise ReportError(f"{where}: dataset tag {chosen.protocol!r}: expected one of {sorted(PROTOCOL_REGIONS)}")
    bad = [r for r in spec.table.regions if r not in regions]
    if bad:
        raise ReportError(f"{sweep_file}: table.regions: {', '.join(bad)} not region(s) of the runs' "
                          f"{chosen.protocol} protocol (expected some of {', '.join(regions)})")
    return [runs[i] for i in keep], chosen, notes
