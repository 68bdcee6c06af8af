"""Loading a local mmdetection YOLOX checkpoint into CSPDarknet / YOLOXPAFPN, and freezing the loaded modules.

LXL (Sec. IV-B; ``docs/model.md`` §2 and §10) initialises the image backbone and neck from mmdet's COCO YOLOX-S
(``yolox_s_8x8_300e_coco_20211121_095711-4592a793.pth``) and freezes them. Nothing is downloaded: the file must be
on disk.

Key selection differs from LXL's loader on purpose: LXL takes every key that *contains* ``'backbone'``, which also
matches mmdet's EMA buffers (``ema_backbone_stem_conv_conv_weight``). Here only keys that *start with* ``backbone.``
or ``neck.`` are used; ``ema_*``, ``bbox_head.*`` and anything else are skipped and counted in the report.

Batch-norm under a frozen backbone, the two modes of :func:`freeze`:

* ``norm_eval=False`` (LXL's published code; mmdet CSPDarknet's default): parameters are frozen but the BatchNorm
  layers follow the parent's train/eval mode, so during training they normalise with batch statistics and their
  running mean/var keep updating (momentum 0.03). The frozen network then drifts towards the new data's statistics.
* ``norm_eval=True`` (the usual frozen-backbone choice, mmdet ``norm_eval=True``): BatchNorm layers stay in eval mode
  even under ``parent.train()``; they use and keep the checkpoint's running statistics, and the frozen branch is a
  fixed function (its features can be cached).
"""

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import Tensor, nn

from lxl.errors import DataFormatError

log = logging.getLogger(__name__)

PREFIXES = ("backbone.", "neck.")
"""Checkpoint key prefixes of the two image sub-modules, in mmdet's naming."""

PRETRAIN = "pretrain"
"""The ``image.checkpoint`` value that means "the ``lxl-pretrain`` checkpoint of this image config" (resolved to its
file by the harness, :func:`lxl.harness.pretrain.resolve_image_checkpoint`; ``docs/pretraining.md``)."""


class CheckpointError(DataFormatError):
    """A checkpoint file that cannot be read, or whose weights do not fit the model.

    Attributes:
        report: the :class:`LoadReport` when the file was read but its keys or shapes do not match, else None.
    """

    def __init__(self, path: str | Path, field: str, expected: str, got: str | None = None,
                 report: "LoadReport | None" = None) -> None:
        super().__init__(path, field, expected, got)
        self.report = report


@dataclass(frozen=True)
class LoadReport:
    """What :func:`load_yolox_checkpoint` found, used and skipped.

    Key names are written as in the file (with their ``backbone.`` / ``neck.`` prefix).

    Attributes:
        path: the checkpoint file.
        loaded: number of tensors loaded per prefix, e.g. ``{"backbone.": 210, "neck.": 162}`` (0 where the module
            was not given).
        skipped: number of skipped keys per reason: ``"ema"`` (``ema_*`` buffers), ``"bbox_head"``, ``"unused"``
            (a prefix whose module was not given) and ``"other"``.
        skipped_other: the names of the keys counted under ``"other"``.
        missing: model keys with no tensor in the file.
        unexpected: file keys under a used prefix that the model does not have.
        shape_mismatch: ``(key, shape in file, shape in model)`` triples.
    """

    path: str
    loaded: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    skipped_other: tuple[str, ...] = ()
    missing: tuple[str, ...] = ()
    unexpected: tuple[str, ...] = ()
    shape_mismatch: tuple[tuple[str, tuple[int, ...], tuple[int, ...]], ...] = ()

    @property
    def ok(self) -> bool:
        """True when every model key was found with the right shape and no unexpected key exists."""
        return not (self.missing or self.unexpected or self.shape_mismatch)

    def problems(self, limit: int = 20) -> str:
        """The mismatches, one per line (at most ``limit`` per kind), or ``""`` when :attr:`ok`."""
        lines = []
        for kind, items in (("missing in file", self.missing), ("unexpected in file", self.unexpected),
                            ("shape mismatch", [f"{k}: file {list(a)} vs model {list(b)}"
                                                for k, a, b in self.shape_mismatch])):
            lines += [f"  {kind}: {item}" for item in items[:limit]]
            if len(items) > limit:
                lines.append(f"  ... and {len(items) - limit} more {kind}")
        return "\n".join(lines)

    def summary(self) -> str:
        """One paragraph: what was loaded from where, and what was skipped."""
        loaded = ", ".join(f"{n} tensors under '{p}'" for p, n in self.loaded.items())
        skipped = ", ".join(f"{n} {why}" for why, n in self.skipped.items() if n) or "nothing"
        text = f"YOLOX checkpoint {self.path}: loaded {loaded}; skipped {skipped}."
        if self.skipped_other:
            shown = ", ".join(self.skipped_other[:5]) + (" ..." if len(self.skipped_other) > 5 else "")
            text += f" Other skipped keys: {shown}."
        if not self.ok:
            text += (f" NOT loaded: {len(self.missing)} missing, {len(self.unexpected)} unexpected, "
                     f"{len(self.shape_mismatch)} shape-mismatched keys.")
        return text


def read_state_dict(path: str | Path) -> dict[str, Tensor]:
    """The tensors of a checkpoint file: ``ckpt["state_dict"]`` for an mmdet checkpoint, else the bare state dict.

    Args:
        path: a file written by ``torch.save``; read with ``weights_only=True`` (no arbitrary unpickling).

    Returns:
        key -> tensor.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: the file is not a torch checkpoint, or holds no state dict of tensors.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: YOLOX checkpoint file not found (nothing is downloaded; give a local path)")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises UnpicklingError, RuntimeError, EOFError, ... for foreign files
        lines = str(err).splitlines()
        # torch's weights-only message is long; its first line and the line naming the rejected object suffice
        why = " ".join(lines[:1] + [ln.strip() for ln in lines[1:] if "WeightsUnpickler error" in ln])
        raise CheckpointError(path, "file", "a torch checkpoint readable with torch.load(weights_only=True)",
                              f"{type(err).__name__}: {why}") from err
    state = ckpt.get("state_dict", ckpt) if isinstance(ckpt, Mapping) else ckpt
    if not isinstance(state, Mapping) or not state:
        raise CheckpointError(path, "state_dict", "a non-empty mapping of name -> tensor (or a dict holding one "
                              "under 'state_dict')", type(state).__name__)
    bad = [k for k, v in state.items() if not isinstance(k, str) or not isinstance(v, Tensor)]
    if bad:
        raise CheckpointError(path, "state_dict", "only str -> tensor entries",
                              f"{len(bad)} other entries, e.g. {bad[:3]}")
    return dict(state)


def read_checkpoint_meta(path: str | Path) -> dict:
    """The ``meta`` dict of an mmdet-format checkpoint (``{}`` for a bare state dict or a file without one).

    ``lxl-pretrain`` files carry their provenance under ``meta["lxl_pretrain"]``.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: not a torch checkpoint readable with ``weights_only=True``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: YOLOX checkpoint file not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # see read_state_dict
        raise CheckpointError(path, "file", "a torch checkpoint readable with torch.load(weights_only=True)",
                              f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}") from err
    meta = ckpt.get("meta") if isinstance(ckpt, Mapping) else None
    return dict(meta) if isinstance(meta, Mapping) else {}


def load_yolox_checkpoint(backbone: nn.Module | None, neck: nn.Module | None, path: str | Path) -> LoadReport:
    """Load an mmdet YOLOX checkpoint's ``backbone.*`` / ``neck.*`` weights, strictly.

    Each given module must receive exactly its own keys with their shapes (``strict=True`` semantics); otherwise
    nothing is loaded and a :class:`CheckpointError` names the file and lists the problem keys. A module passed as
    None is not loaded and its prefix is skipped. The summary paragraph is logged at INFO level.

    Args:
        backbone: a :class:`~lxl.image.backbone.CSPDarknet` (or None).
        neck: a :class:`~lxl.image.neck.YOLOXPAFPN` (or None).
        path: local checkpoint file (a dict with ``state_dict``, or a bare state dict).

    Returns:
        The :class:`LoadReport` (always :attr:`LoadReport.ok`).

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: unreadable file, or missing / unexpected / shape-mismatched keys.
    """
    state = read_state_dict(path)
    modules = dict(zip(PREFIXES, (backbone, neck)))
    picked: dict[str, dict[str, Tensor]] = {p: {} for p in PREFIXES}
    skipped = {"ema": 0, "bbox_head": 0, "unused": 0, "other": 0}
    other: list[str] = []
    for key, value in state.items():
        prefix = next((p for p in PREFIXES if key.startswith(p)), None)
        if prefix is not None and modules[prefix] is not None:
            picked[prefix][key[len(prefix):]] = value
        elif prefix is not None:
            skipped["unused"] += 1
        elif key.startswith("ema_"):
            skipped["ema"] += 1
        elif key.startswith("bbox_head."):
            skipped["bbox_head"] += 1
        else:
            skipped["other"] += 1
            other.append(key)
    missing, unexpected, mismatch = [], [], []
    for prefix, module in modules.items():
        if module is None:
            continue
        own = module.state_dict()
        given = picked[prefix]
        missing += [prefix + k for k in own if k not in given]
        unexpected += [prefix + k for k in given if k not in own]
        mismatch += [(prefix + k, tuple(v.shape), tuple(own[k].shape)) for k, v in given.items()
                     if k in own and v.shape != own[k].shape]
    report = LoadReport(
        path=str(path),
        loaded={p: (len(picked[p]) if modules[p] is not None else 0) for p in PREFIXES},
        skipped=skipped,
        skipped_other=tuple(other),
        missing=tuple(missing),
        unexpected=tuple(unexpected),
        shape_mismatch=tuple(mismatch),
    )
    if not report.ok:
        hint = ""
        if missing and not any(report.loaded.values()):
            hint = f"\n  (no key starts with {' or '.join(PREFIXES)}; the file's keys look like {list(state)[:3]})"
        raise CheckpointError(path, "state_dict", "the keys and shapes of the model's backbone/neck",
                              f"{len(missing)} missing, {len(unexpected)} unexpected, {len(mismatch)} shape-mismatched "
                              f"keys:\n{report.problems()}{hint}", report=report)
    for prefix, module in modules.items():
        if module is not None:
            module.load_state_dict(picked[prefix], strict=True)
    log.info(report.summary())
    return report


class _EvalBatchNorm1d(nn.BatchNorm1d):
    """BatchNorm1d whose ``train()`` keeps it in eval mode (installed by :func:`freeze`)."""

    def train(self, mode: bool = True) -> "_EvalBatchNorm1d":
        return super().train(False)


class _EvalBatchNorm2d(nn.BatchNorm2d):
    """BatchNorm2d whose ``train()`` keeps it in eval mode (installed by :func:`freeze`)."""

    def train(self, mode: bool = True) -> "_EvalBatchNorm2d":
        return super().train(False)


class _EvalBatchNorm3d(nn.BatchNorm3d):
    """BatchNorm3d whose ``train()`` keeps it in eval mode (installed by :func:`freeze`)."""

    def train(self, mode: bool = True) -> "_EvalBatchNorm3d":
        return super().train(False)


_EVAL_BN: dict[type[nn.Module], type[nn.Module]] = {
    nn.BatchNorm1d: _EvalBatchNorm1d,
    nn.BatchNorm2d: _EvalBatchNorm2d,
    nn.BatchNorm3d: _EvalBatchNorm3d,
}


def freeze(module: nn.Module, norm_eval: bool) -> nn.Module:
    """Freeze a module in place: no parameter gets gradients; optionally pin its BatchNorms to eval mode.

    With ``norm_eval=True`` every BatchNorm1d/2d/3d inside ``module`` has its class switched to a subclass whose
    ``train(mode)`` always means eval, and is put in eval mode now. A later ``parent.train()`` (e.g.
    ``Detector.train()``) therefore does not flip them back, while the module's other layers follow the parent as
    usual. The swap keeps ``isinstance(m, nn.BatchNorm2d)``, the state-dict keys, pickling and ``deepcopy`` intact.
    With ``norm_eval=False`` the BatchNorms keep following the parent's mode (LXL's behaviour: running statistics
    update in training although the weights are frozen). See the module docstring for the trade-off.
    Pinning is one-way: a later ``freeze(module, norm_eval=False)`` does not un-pin BatchNorms pinned before.

    Args:
        module: the module to freeze (e.g. a CSPDarknet, a YOLOXPAFPN or an ImageEncoder's backbone).
        norm_eval: keep BatchNorm layers in eval mode regardless of the parent's mode.

    Returns:
        ``module`` itself.

    Raises:
        TypeError: ``norm_eval`` and a batch-norm type other than BatchNorm1d/2d/3d (e.g. SyncBatchNorm) is inside.
    """
    for p in module.parameters():
        p.requires_grad_(False)
    if norm_eval:
        for name, m in module.named_modules():
            if not isinstance(m, nn.modules.batchnorm._BatchNorm) or type(m) in _EVAL_BN.values():
                continue
            if type(m) not in _EVAL_BN:
                raise TypeError(f"freeze(norm_eval=True): {name or type(module).__name__} is a {type(m).__name__}; "
                                f"only {[c.__name__ for c in _EVAL_BN]} can be pinned to eval mode")
            m.__class__ = _EVAL_BN[type(m)]
            m.eval()
    return module
