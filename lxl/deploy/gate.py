"""The paper's illumination-gated fallback: LXL-R's prediction for frames whose image is badly lit, LXL's otherwise.

The paper observes that images hurt in over-illuminated scenes and proposes switching to LXL-R "when the image
quality illumination factor falls below a certain threshold". Here:

* **Illumination factor** (:func:`illumination`, from the image alone, as the model sees it: after the dataset's
  resize, before normalisation, camera 0, padding excluded): the mean luminance ``Y = 0.114 B + 0.587 G + 0.299 R``
  (ITU-R BT.601) scaled to [0, 1], and the fraction of pixels whose luminance is saturated (``Y >= 250`` of 255).
  Glare and over-exposure raise both; night lowers the mean.
* **Gate** (:class:`Thresholds`): a frame goes to LXL-R when its mean luminance is below ``luminance_low`` or above
  ``luminance_high``, or its saturated fraction is above ``saturated_high``; an infinite threshold never fires.
* **Choosing the thresholds** (:func:`choose_thresholds`) uses the **train split only**: both models predict the
  train frames; every combination of candidate thresholds (quantiles of the train frames' factors, plus "off") is
  scored by the official AP of the gated train predictions (the protocol's primary region, 3-D mAP); the best wins,
  ties going to the gate that switches fewer frames (so a gate that does not help on train is off). The
  validation split is never looked at.
* :class:`GatedDetector` is the deployable model (``lxl-predict checkpoint=gate.json``): it computes the factor
  of each frame and returns LXL-R's or LXL's detections (running only the model a batch needs).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lxl.errors import ConfigError

#: BT.601 luma weights of B, G, R (OpenCV's channel order)
LUMA_BGR = (0.114, 0.587, 0.299)
#: a pixel is saturated at this 8-bit luminance or above
SATURATED = 250.0
#: the quantiles of the train factors tried as thresholds (besides "off")
LOW_QUANTILES = (0.02, 0.05, 0.1, 0.15, 0.2, 0.3)
HIGH_QUANTILES = (0.7, 0.8, 0.85, 0.9, 0.95, 0.98)
GATE_KIND = "lxl-gate"


@dataclass(frozen=True)
class Illumination:
    mean_luminance: float  # [0, 1]
    saturated_fraction: float  # [0, 1]

    def as_dict(self) -> dict:
        return {"mean_luminance": self.mean_luminance, "saturated_fraction": self.saturated_fraction}


def illumination(image: np.ndarray) -> Illumination:
    """The factor of one (H, W, 3) uint8 BGR image."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8 or img.size == 0:
        raise ValueError(f"illumination: expected an (H, W, 3) uint8 BGR image, got {img.dtype} {img.shape}")
    y = img.astype(np.float32) @ np.asarray(LUMA_BGR, np.float32)
    return Illumination(float(y.mean() / 255.0), float((y >= SATURATED).mean()))


def batch_illumination(batch) -> list[Illumination]:
    """The factor of every frame of a :class:`lxl.types.Batch` (its first camera, without the padding)."""
    if batch.images is None:
        raise ValueError("the illumination gate needs the frames' images (the batch has none)")
    out = []
    for b in range(batch.batch_size):
        w, h = (int(v) for v in batch.image_sizes[b])
        img = batch.images[b, 0, :, :h, :w].permute(1, 2, 0).cpu().numpy()
        out.append(illumination(np.ascontiguousarray(img)))
    return out


def _num(v) -> float | None:
    return None if v is None or math.isinf(v) else float(v)


@dataclass(frozen=True)
class Thresholds:
    """LXL-R for a frame with mean luminance below ``luminance_low`` or above ``luminance_high``, or a saturated
    fraction above ``saturated_high``."""

    luminance_low: float = -math.inf
    luminance_high: float = math.inf
    saturated_high: float = math.inf

    def radar_only(self, f: Illumination) -> bool:
        return (f.mean_luminance < self.luminance_low or f.mean_luminance > self.luminance_high
                or f.saturated_fraction > self.saturated_high)

    @property
    def off(self) -> bool:
        return all(math.isinf(v) for v in (self.luminance_low, self.luminance_high, self.saturated_high))

    def as_dict(self) -> dict:  # JSON: an infinite (never firing) threshold is null
        return {"luminance_low": _num(self.luminance_low), "luminance_high": _num(self.luminance_high),
                "saturated_high": _num(self.saturated_high)}

    @classmethod
    def from_dict(cls, d: Mapping, where: str = "thresholds") -> Thresholds:
        vals = {}
        for key, none in (("luminance_low", -math.inf), ("luminance_high", math.inf), ("saturated_high", math.inf)):
            v = d.get(key)
            if v is not None and not isinstance(v, (int, float)):
                raise ConfigError(f"{where}.{key}", "a number or null (never fires)", v)
            vals[key] = none if v is None else float(v)
        return cls(**vals)

    def describe(self) -> str:
        parts = []
        if not math.isinf(self.luminance_low):
            parts.append(f"mean luminance < {self.luminance_low:.3f}")
        if not math.isinf(self.luminance_high):
            parts.append(f"mean luminance > {self.luminance_high:.3f}")
        if not math.isinf(self.saturated_high):
            parts.append(f"saturated fraction > {self.saturated_high:.4f}")
        return " or ".join(parts) if parts else "off (never LXL-R)"


def gated_labels(lxl: Mapping, lxl_r: Mapping, factors: Mapping[str, Illumination], thr: Thresholds) -> dict:
    """Frame id -> LXL-R's predictions where the gate fires, LXL's elsewhere (any per-frame values)."""
    return {f: (lxl_r[f] if thr.radar_only(factors[f]) else lxl[f]) for f in lxl}


def candidates(factors: Sequence[Illumination]) -> list[Thresholds]:
    """Every combination of "off" and the train quantiles, for each of the three thresholds."""
    lum = np.asarray([f.mean_luminance for f in factors])
    sat = np.asarray([f.saturated_fraction for f in factors])
    lows = [-math.inf, *sorted({float(np.quantile(lum, q)) for q in LOW_QUANTILES})]
    highs = [math.inf, *sorted({float(np.quantile(lum, q)) for q in HIGH_QUANTILES})]
    sats = [math.inf, *sorted({float(np.quantile(sat, q)) for q in HIGH_QUANTILES})]
    return [Thresholds(lo, hi, s) for lo in lows for hi in highs for s in sats if lo < hi]


@dataclass(frozen=True)
class Choice:
    thresholds: Thresholds
    score: float  # the train AP of the gated predictions
    switched: int  # train frames sent to LXL-R
    scores: list[dict]  # every candidate: thresholds, score, switched


def choose_thresholds(gt: Mapping, lxl: Mapping, lxl_r: Mapping, factors: Mapping[str, Illumination], protocol: str,
                      metric: str = "mAP_3d") -> Choice:
    """The candidate with the best official AP (primary region, ``metric``) of the gated predictions on the frames
    given (the train split); ties: fewer switched frames."""
    from lxl.eval import metric_names as mn
    from lxl.eval.bootstrap import match_tables
    from lxl.report.stats import full_set_ap

    region = mn.primary_region(protocol)
    box = metric.rsplit("_", 1)[1]
    frames = sorted(lxl)
    scored = []
    for thr in candidates([factors[f] for f in frames]):
        labels = gated_labels(lxl, lxl_r, factors, thr)
        ap = full_set_ap(match_tables(gt, labels, protocol, regions=[region], metrics=[box]))[region][metric]
        switched = sum(thr.radar_only(factors[f]) for f in frames)
        scored.append({"thresholds": thr, "score": float(ap), "switched": int(switched)})
    best = max(scored, key=lambda c: (round(c["score"], 9), -c["switched"]))
    rows = [{**c, "thresholds": c["thresholds"].as_dict()} for c in scored]
    return Choice(best["thresholds"], best["score"], best["switched"], rows)


# ------------------------------------------------------------------------------------------ deployable model ---


def write_gate_file(path: Path, lxl: Path, lxl_r: Path, choice: Choice, chosen_on: dict) -> Path:
    from lxl.io import write_json_atomic

    # the checkpoints' paths relative to the gate file's folder, so a moved or copied results tree keeps working
    # (an absolute path where no relative one exists, e.g. another drive), and their absolute paths, which
    # read_gate_file falls back to when only the gate file's folder was moved
    def rel(p: Path) -> str:
        p, base = Path(p).resolve(), Path(path).resolve().parent
        try:
            return os.path.relpath(p, base)
        except ValueError:
            return str(p)

    return write_json_atomic(path, {"kind": GATE_KIND, "lxl": rel(lxl), "lxl_r": rel(lxl_r),
                                    "lxl_absolute": str(Path(lxl).resolve()),
                                    "lxl_r_absolute": str(Path(lxl_r).resolve()),
                                    "thresholds": choice.thresholds.as_dict(), "train_score": choice.score,
                                    "train_switched": choice.switched, "chosen_on": chosen_on})


def compatible(a_cfg, b_cfg, a_stats: dict, b_stats: dict, where: str) -> None:
    """LXL and LXL-R must read the frames the same way (one pipeline feeds both)."""
    for key in ("dataset.kind", "dataset.features", "dataset.classes", "grid.pcr", "dataset.radar"):
        a, b = (_get(c, key) for c in (a_cfg, b_cfg))
        if a != b:
            raise ConfigError(where, f"an LXL and an LXL-R checkpoint with the same {key}", f"{a} vs {b}")
    if a_stats.get("mean") != b_stats.get("mean") or a_stats.get("std") != b_stats.get("std"):
        raise ConfigError(where, "an LXL and an LXL-R checkpoint trained on the same train split (the same point "
                          "feature statistics)", "different statistics")
    if "camera" not in a_cfg.model.modalities or "camera" in b_cfg.model.modalities:
        raise ConfigError(where, "lxl: a camera model (LXL), lxl_r: a radar-only one (LXL-R)",
                          f"{list(a_cfg.model.modalities)} and {list(b_cfg.model.modalities)}")


def _get(cfg, dotted: str):
    from omegaconf import OmegaConf

    v = OmegaConf.select(cfg, dotted)
    return OmegaConf.to_container(v) if OmegaConf.is_config(v) else v


class GatedDetector:
    """``predict(batch)``: per frame, LXL-R's detections where the gate fires, LXL's elsewhere."""

    def __init__(self, lxl, lxl_r, thresholds: Thresholds) -> None:
        self.lxl, self.lxl_r, self.thresholds = lxl, lxl_r, thresholds
        self.last_routes: list[bool] = []  # per frame of the last batch: True = LXL-R

    def predict(self, batch):
        routes = [self.thresholds.radar_only(f) for f in batch_illumination(batch)]
        self.last_routes = routes
        a = self.lxl.predict(batch) if not all(routes) else None
        b = self.lxl_r.predict(batch) if any(routes) else None
        return [b[i] if r else a[i] for i, r in enumerate(routes)]


def read_gate_file(path: Path) -> dict:
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise ConfigError("checkpoint", "a gate file written by lxl-gate (JSON)", f"{path}: {e}") from None
    if not isinstance(d, dict) or d.get("kind") != GATE_KIND or not {"lxl", "lxl_r", "thresholds"} <= set(d):
        raise ConfigError("checkpoint", "a gate file written by lxl-gate (kind, lxl, lxl_r, thresholds)", str(path))
    for k in ("lxl", "lxl_r"):  # relative paths are relative to the gate file's folder (absolute ones stay)
        tried = []
        for key in (k, f"{k}_absolute"):  # the absolute path: when the gate file's folder moved without the runs
            if key not in d:
                continue
            if not isinstance(d[key], str) or not d[key]:
                raise ConfigError("checkpoint", f"a gate file whose {key!r} is a checkpoint path",
                                  f"{path}: {d[key]!r}")
            tried.append((Path(path).resolve().parent / d[key]).resolve())
        found = next((t for t in tried if t.is_file()), None)
        if found is None:
            raise ConfigError("checkpoint", f"a gate file whose {k!r} names an existing checkpoint (relative to the "
                              "gate file's folder, or absolute)", f"{path}: {' or '.join(map(str, tried))}")
        d[k] = str(found)
    return d
