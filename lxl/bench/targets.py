"""The benchmark's acceptance thresholds, which are data (``conf/bench.yaml``; ``lxl-bench --thresholds FILE``),
and the judgement of a result against them.

    thresholds = load_thresholds(default_thresholds_path())
    res["targets"] = targets(res, thresholds.targets)
    autocast_ap_check(..., tolerance=thresholds.precision)
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import get_type_hints

from lxl.bench.precision import PrecisionTolerance

#: the keys of the ``targets:`` section
TARGET_KEYS = ("lift_speedup_min", "lss_pooling_speedup_min", "floor_ratio_max", "cuda_lxl_fps_min",
               "cuda_lxl_r_fps_min")


@dataclasses.dataclass(frozen=True)
class Thresholds:
    """One thresholds file: ``targets`` (``{key: float}`` of :data:`TARGET_KEYS`), the precision check's
    ``precision`` tolerance, and the file they came from."""

    targets: dict[str, float]
    precision: PrecisionTolerance
    path: str

    def as_dict(self) -> dict:
        """The thresholds with the file as a committed report names it (:func:`lxl.report.runs.display_path`: no
        machine's folders)."""
        from lxl.report.runs import display_path

        return {"path": display_path(self.path), "targets": dict(self.targets),
                "precision": dataclasses.asdict(self.precision)}


def default_thresholds_path() -> Path:
    """``bench.yaml`` of lxl's ``conf/`` folder (``lxl.api.config_dir``; ``$LXL_CONF_DIR`` moves it)."""
    from lxl.api import config_dir

    return config_dir() / "bench.yaml"


def _number(section: str, key: str, value, integer: bool = False) -> float | int:
    ok = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok or not math.isfinite(value):
        kind = "an integer" if integer else "a finite number"
        raise ValueError(f"{section}.{key}: expected {kind}, got {value!r}")
    return int(value) if integer else float(value)


def _section(raw: dict, section: str, keys: tuple[str, ...], path) -> dict:
    node = raw.get(section)
    if not isinstance(node, dict):
        raise ValueError(f"{path}: `{section}:` expected a mapping of {', '.join(keys)}, got {node!r}")
    missing, unknown = [k for k in keys if k not in node], sorted(set(node) - set(keys))
    if missing or unknown:
        raise ValueError(f"{path}: `{section}:` expected exactly the keys {', '.join(keys)}"
                         + (f"; missing {', '.join(missing)}" if missing else "")
                         + (f"; unknown {', '.join(unknown)}" if unknown else ""))
    return node


def load_thresholds(path: str | Path) -> Thresholds:
    """Read and check a thresholds file (the layout of ``conf/bench.yaml``: every key required, no others).

    Raises:
        FileNotFoundError: no such file.
        ValueError: naming the section / key that is missing, unknown or not a number.
    """
    from omegaconf import OmegaConf

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such thresholds file (the layout of conf/bench.yaml)")
    raw = OmegaConf.to_container(OmegaConf.load(path), resolve=True)
    if not isinstance(raw, dict) or set(raw) != {"targets", "precision"}:
        found = sorted(raw) if isinstance(raw, dict) else type(raw).__name__
        raise ValueError(f"{path}: expected exactly the sections `targets:` and `precision:`, got {found}")
    tgt = _section(raw, "targets", TARGET_KEYS, path)
    types = get_type_hints(PrecisionTolerance)
    fields = tuple(f.name for f in dataclasses.fields(PrecisionTolerance))
    prec = _section(raw, "precision", fields, path)
    return Thresholds(
        targets={k: _number("targets", k, tgt[k]) for k in TARGET_KEYS},
        precision=PrecisionTolerance(**{k: _number("precision", k, prec[k], integer=types[k] is int)
                                        for k in fields}),
        path=str(path))


def targets(res: dict, need: dict) -> dict:
    """Each target's measured value, threshold (``need``: the ``targets`` of :func:`load_thresholds`) and whether
    it is met; the precision check's own thresholds are in its result (``PrecisionTolerance``)."""
    vt, out = res["view_transform"], {}
    if "lxl_occupancy" in vt:
        v = vt["lxl_occupancy"]["speedup"]
        out["lxl_occupancy lift speed-up vs literal"] = {"value": v, "need": f">= {need['lift_speedup_min']}",
                                                          "met": v >= need["lift_speedup_min"]}
    v = res["lss_pooling"]["speedup"]
    if v == v:  # NaN: the section was skipped (--skip lss): no target to judge
        out["lss pooling speed-up vs materialise-then-scatter"] = {
            "value": v, "need": f">= {need['lss_pooling_speedup_min']}", "met": v >= need["lss_pooling_speedup_min"]}
    if "lxl" in res["model"] and "fp32" in res["model"]["lxl"]:
        r = res["model"]["lxl"]["fp32"]["floor_ratio"]
        out["LXL fp32 latency / floor"] = {"value": r, "need": f"<= {need['floor_ratio_max']}",
                                           "met": r <= need["floor_ratio_max"]}
    proto = res.get("protocol", {})
    if str(proto.get("device", "")).startswith("cuda") and proto.get("preset") == "paper":  # make gpu-check's goals
        for key, title, k in (("lxl", "LXL", "cuda_lxl_fps_min"), ("lxl_r", "LXL-R", "cuda_lxl_r_fps_min")):
            mod = res["model"].get(key)
            if not mod:
                continue
            rows = {p: mod[p] for p in proto["precisions"] if p in mod}
            rows.update({f"{p} + torch.compile": r for p, r in (mod.get("compiled") or {}).items()})
            best = max(rows, key=lambda p: rows[p]["fps"])
            out[f"{title} paper preset FPS on {res['machine'].get('device', 'the GPU')} (best: {best})"] = {
                "value": rows[best]["fps"], "need": f">= {need[k]}", "met": rows[best]["fps"] >= need[k]}
    ap = res.get("precision_check")
    if ap:
        out[f"max |AP diff| {ap['compared']} vs fp32 (points), all precision checks met"] = {
            "value": ap["max_ap_diff"], "need": f"<= {ap['tolerance']['max_ap_diff']}", "met": ap["passed"]}
    if "crn_occupancy" in vt and "lxl_occupancy" in vt:
        r = vt["crn_occupancy"]["fast_ms"] / vt["lxl_occupancy"]["fast_ms"]
        out["crn_occupancy / lxl_occupancy lift time (report)"] = {"value": r, "need": "report", "met": True}
    return out
