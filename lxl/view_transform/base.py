"""The view-transform plugin contract: typed inputs and outputs, the base class and the registry.

A view transform lifts perspective-view image features into the shared BEV grid (``lxl.geometry.grid``) and
compresses the height, producing ``(B, out_channels, Y, X)`` for every plugin, so the rest of the detector is
untouched by the switch. Each plugin declares in ``needs`` which inputs it uses; the builder creates only the
modules that provide them (a depth net for ``depth``, the radar occupancy net for ``radar_occupancy``), the data
pipeline loads what they need (the dataset's true depth maps for ``true_depth``, binned per level by the detector:
:func:`lxl.model.true_depth_levels`), and the detector fills only those fields of :class:`ViewTransformInput`.

The declared contract (what the builder, the benchmark and :func:`lxl.testing.check_view_transform` rely on):

* ``needs`` (class attribute): a frozenset containing ``image_feats``, drawn from :data:`KNOWN_NEEDS`. An instance may
  widen it in its constructor (``self.needs = type(self).needs | ...``, e.g. for a radar assistance); the builder,
  the detector and the contract check read the instance's.
* ``assists`` (class attribute): the radar assistances the plugin offers on the lift x assistance axis
  (:mod:`lxl.view_transform.assist`: ``none``, ``occupancy``, ``depth_supervision``), ``()`` for a plugin whose
  assistance is part of its identity (the presets ``lxl_occupancy`` and ``depth_supervised``, ``crn_occupancy``,
  ``oracle_depth``). A plugin with ``assists`` takes an ``assist`` keyword (validated by
  :meth:`ViewTransform.select_assist`), one without takes none; checked at registration.
* ``impls`` (class attribute): the names of the plugin's interchangeable implementations of the same numbers, the
  production one first (the one its YAML selects), the oracles after it (e.g. ``("fast", "literal")``); ``()`` for a
  plugin with one implementation. A plugin with ``impls`` takes an ``impl`` keyword (validated by
  :meth:`ViewTransform.select_impl`), one without takes none; checked at registration.
* ``compress`` (instance attribute): the :class:`HeightCompression` that turns the lifted voxels into the BEV
  (the benchmark times the lift by replacing ``compress.convs``), or None for a plugin that outputs a BEV directly.
* Channels: the constructor takes ``(grid, in_channels, out_channels, strides)`` plus the keys of its YAML
  (no keyword defaults for keys the YAML sets: ``conf/view_transform/<name>.yaml`` is the one place of their
  values). In the detector the image BEV keeps the image features' width, ``out_channels = in_channels = C_I``,
  as in LXL (whose height compression maps Z x C_I, or Z x 2 C_I, back to C_I = 384 at the paper config): the
  builder passes the image branch's width for both (:func:`build_view_transform`), so no YAML chooses it, and the
  fusion reads ``view_transform.out_channels``. Plugins must nevertheless support any ``out_channels`` (the
  contract check uses another one).
* ``summary`` and ``paper`` (optional class attributes): the one-line description and the paper's section / ablation
  row, shown in ``docs/view_transforms.md`` (:func:`plugin_table`).
* What the ONNX export may do with the plugin (optional class attributes, read by :mod:`lxl.deploy.onnx`, which
  names no plugin): ``export``, :data:`EXPORT_ONNX` (``"onnx"``) when an LXL with this lift exports (checked by a
  test of the export), else the one-line reason why not (default: ``"not checked for export"``; the export also
  refuses, whatever the declaration, a lift whose forward pass reads the radar points or the true depth);
  ``pre_voxelised``, True when the radar points are voxelised before the graph (a scatter, as the pillarisation;
  the plugin then has ``frustum_level``, ``voxelize_points(...)`` and ``from_cells(inp, cells)``, as
  ``crn_occupancy``); ``loss_only_points``, True when the plugin's own ``radar_points`` input feeds only a training
  loss, which it computes only when the points are given (so the graph runs it without them); ``loss_only_assists``,
  the assistances of ``assists`` whose radar-point input is likewise a training loss only.

What the plugins share is here once: the options several take (:class:`ViewTransform`'s docstring), the helpers a
plugin calls (:meth:`ViewTransform.set_compression`, :meth:`~ViewTransform.compressed`, :meth:`~ViewTransform.require`,
:meth:`~ViewTransform.check_levels`, :meth:`~ViewTransform.assist_occupancy`), and :class:`SamplingFamily`, the base
of the sampling family; :class:`lxl.view_transform.assist.VoxelLift` is the base of the lifts that take the assistance
axis the voxel way.

Built-in plugins are the modules of this package that register one (discovered, no hand-kept list); the other
modules (``base``, ``cache``, ``lift``, ``fast_lift``) hold the shared maths, and no plugin imports another plugin.

Shapes: B batch, N cameras, C channels, h_l w_l feature map of level l, D depth bins, Z Y X voxels, P points.
"""

from __future__ import annotations

import inspect
from abc import abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import ClassVar

import torch
import torch.nn.functional as F
from omegaconf import DictConfig, OmegaConf
from torch import nn

from lxl.errors import ConfigError
from lxl.geometry.grid import Grid
from lxl.registry import Registry
from lxl.view_transform.lift import fold_height

# What a plugin may declare in ``needs``.
IMAGE_FEATS = "image_feats"
DEPTH = "depth"
RADAR_OCCUPANCY = "radar_occupancy"
RADAR_POINTS = "radar_points"
RADAR_BEV = "radar_bev"  # the radar branch's BEV features (e.g. to initialise BEV queries)
TRUE_DEPTH = "true_depth"  # the dataset's true depth (an oracle: synthetic datasets only)
KNOWN_NEEDS = frozenset({IMAGE_FEATS, DEPTH, RADAR_OCCUPANCY, RADAR_POINTS, RADAR_BEV, TRUE_DEPTH})

# The radar assistances of the lift x assistance axis (what each does: lxl.view_transform.assist).
NO_ASSIST, OCCUPANCY_ASSIST, DEPTH_SUPERVISION = "none", "occupancy", "depth_supervision"
ASSISTS = (NO_ASSIST, OCCUPANCY_ASSIST, DEPTH_SUPERVISION)
#: the inputs each assistance adds to a plugin's ``needs``
ASSIST_NEEDS = {NO_ASSIST: frozenset(), OCCUPANCY_ASSIST: frozenset({RADAR_OCCUPANCY}),
                DEPTH_SUPERVISION: frozenset({RADAR_POINTS})}

#: a plugin's ``export`` when an LXL with it exports to ONNX (any other value is the reason why it does not)
EXPORT_ONNX = "onnx"


@dataclass(frozen=True)
class ViewTransformInput:
    """Everything a plugin may read; fields outside its ``needs`` may be None.

    Attributes:
        image_feats: per level (B, N, C, h_l, w_l) image features (same C on every level).
        image_shape: (H, W) of the padded network input image (pixel coordinates refer to it).
        img_T_radar: (B, N, 4, 4) radar -> ``[u*d, v*d, d, 1]``.
        depth: per level (B, N, D, h_l, w_l) depth-bin probabilities (softmax over D), or None.
        depth_logits: the same before the softmax, or None.
        radar_occupancy: (B, Z, Y, X) radar occupancy in [0, 1] on the voxel grid, or None.
        radar_points: (B, P, F) radar points (x, y, z in metres, other features normalised), or None.
        radar_points_mask: (B, P) bool, real points.
        point_features: names of the F columns.
        true_depth: per level (B, N, D, h_l, w_l) the true depth as one-hot depth bins (all-zero where the feature
            cell has no depth), from the dataset's depth maps (:func:`lxl.model.true_depth_levels`), or None.
        radar_bev: (B, C_P, Y, X) the radar branch's BEV features (before any flip), or None.
    """

    image_feats: tuple[torch.Tensor, ...]
    image_shape: tuple[int, int]
    img_T_radar: torch.Tensor
    depth: tuple[torch.Tensor, ...] | None = None
    depth_logits: tuple[torch.Tensor, ...] | None = None
    radar_occupancy: torch.Tensor | None = None
    radar_points: torch.Tensor | None = None
    radar_points_mask: torch.Tensor | None = None
    point_features: tuple[str, ...] = ()
    true_depth: tuple[torch.Tensor, ...] | None = None
    radar_bev: torch.Tensor | None = None

    def restrict(self, needs: frozenset[str]) -> ViewTransformInput:
        """The same input with every field outside ``needs`` set to None (what a plugin declaring ``needs`` gets:
        the detector, the contract check and the benchmark all pass inputs through here)."""
        keep_depth, keep_points = DEPTH in needs, RADAR_POINTS in needs
        return replace(
            self,
            depth=self.depth if keep_depth else None,
            depth_logits=self.depth_logits if keep_depth else None,
            radar_occupancy=self.radar_occupancy if RADAR_OCCUPANCY in needs else None,
            radar_points=self.radar_points if keep_points else None,
            radar_points_mask=self.radar_points_mask if keep_points else None,
            true_depth=self.true_depth if TRUE_DEPTH in needs else None,
            radar_bev=self.radar_bev if RADAR_BEV in needs else None,
        )


@dataclass
class ViewTransformOutput:
    """A plugin's result.

    Attributes:
        bev: (B, out_channels, Y, X) image BEV features.
        aux_losses: named auxiliary losses (e.g. ``{"vt/depth": ...}``), added to the detector's losses.
        voxels: optional (B, C', Z, Y, X) lifted features before height compression (for tests/inspection).
    """

    bev: torch.Tensor
    aux_losses: dict[str, torch.Tensor] = field(default_factory=dict)
    voxels: torch.Tensor | None = None


class ViewTransform(nn.Module):
    """Base class of every view-transform plugin (the contract is in the module docstring).

    Subclasses set the class attributes ``needs`` (and ``impls`` if they have several implementations), set
    ``self.compress`` and implement :meth:`forward`. The builder passes the grid and the channel wiring;
    plugin-specific options come from ``conf/view_transform/<name>.yaml``.

    Args:
        grid: the BEV/voxel grid (ranges, Z bins, depth bins).
        in_channels: C of the image features (every level).
        out_channels: channels of the output BEV (C_I in the detector: module docstring).
        strides: the image-feature strides of the levels (e.g. (8, 16, 32)).

    The options several plugins share mean the same in each (a plugin's docstring documents the others):

    * ``num_convs``: convs of the height compression (:meth:`set_compression`).
    * ``compress_kernel``: kernel of its first conv (wiring: ``model.compress_kernel``; 3 as in LXL).
    * ``impl``: one of the plugin's ``impls``, the production one first (``"fast"``: tables cached per calibration,
      one ``embedding_bag``), the oracle after it (``"literal"``: the formula as written); same numbers.
    * ``cache_size``: calibrations whose tables (look-up tables, splat geometry, boxes) the plugin's cache keeps.
    * ``assist``: one of the plugin's ``assists`` (:mod:`lxl.view_transform.assist`).
    * ``depth_loss_weight``: weight of the radar depth loss ``vt/depth`` (BEVDepth / CRN: 3.0; with an ``assist``
      option, used by ``depth_supervision`` only).
    """

    name: ClassVar[str] = ""
    needs: ClassVar[frozenset[str]] = frozenset({IMAGE_FEATS})
    impls: ClassVar[tuple[str, ...]] = ()
    assists: ClassVar[tuple[str, ...]] = ()
    summary: ClassVar[str] = ""
    paper: ClassVar[str] = ""
    #: the largest voxel grid ``lxl-bench`` times the literal oracle on (None: every grid); an oracle written as a
    #: per-voxel Python loop is for the tests' grids, and takes many minutes a call on the paper's
    literal_bench_max_voxels: ClassVar[int | None] = None
    #: ONNX export (module docstring): :data:`EXPORT_ONNX`, or the one-line reason why the plugin does not export
    export: ClassVar[str] = "not checked for export"
    #: the radar points are voxelised before the exported graph (``frustum_level``, ``voxelize_points``, ``from_cells``)
    pre_voxelised: ClassVar[bool] = False
    #: the plugin's own ``radar_points`` input feeds only a training loss (none without the points)
    loss_only_points: ClassVar[bool] = False
    #: the assistances whose radar-point input feeds only a training loss
    loss_only_assists: ClassVar[tuple[str, ...]] = ()
    compress: HeightCompression | None

    def __init__(self, grid: Grid, in_channels: int, out_channels: int, strides: tuple[int, ...]) -> None:
        super().__init__()
        self.grid = grid
        self.in_channels = int(in_channels)
        self.out_channels = int(out_channels)
        self.strides = tuple(int(s) for s in strides)
        self.compress = None  # a subclass assigns its HeightCompression (then a registered submodule)

    @property
    def num_levels(self) -> int:
        return len(self.strides)

    @classmethod
    def _one_of(cls, key: str, value: str, allowed: tuple[str, ...], hint: str) -> str:
        if value not in allowed:
            raise ConfigError(f"view_transform.{key}", f"one of {', '.join(allowed)}", got=value, hint=hint)
        return value

    @classmethod
    def select_impl(cls, impl: str) -> str:
        """Validate the ``impl`` option against ``impls``; the error names the key and the config file."""
        return cls._one_of("impl", impl, cls.impls, f"set in conf/view_transform/{cls.name or cls.__name__}.yaml")

    @classmethod
    def select_assist(cls, assist: str) -> str:
        """Validate the ``assist`` option against ``assists``; the error names the key and what is allowed."""
        return cls._one_of("assist", assist, cls.assists,
                           f"the radar assistances {cls.name or cls.__name__!r} offers (assist=<name>)")

    def use_assist(self, assist: str) -> str:
        """Validate ``assist`` (:meth:`select_assist`), keep it as ``self.assist`` and widen this instance's ``needs``
        by the inputs it adds (``ASSIST_NEEDS``); returns it."""
        self.assist = self.select_assist(assist)
        self.needs = type(self).needs | ASSIST_NEEDS[self.assist]
        return self.assist

    def set_compression(self, channels: int, num_convs: int, first_kernel: int = 3) -> HeightCompression:
        """``self.compress``: a :class:`HeightCompression` of ``channels`` per height bin on this grid's Z bins to
        ``out_channels`` (``num_convs`` convs, the first ``first_kernel`` wide); returns it."""
        self.compress = HeightCompression(channels, self.grid.nz, self.out_channels, num_convs, first_kernel)
        return self.compress

    def compressed(self, voxels: torch.Tensor, folded: torch.Tensor | None = None,
                   aux_losses: dict[str, torch.Tensor] | None = None) -> ViewTransformOutput:
        """A voxel lift's output: the BEV ``compress``-ed from ``folded`` (the (B, Z*C', Y, X) folded voxels, when the
        lift makes them) or from the (B, C', Z, Y, X) ``voxels``, which the output keeps, with ``aux_losses``."""
        bev = self.compress(voxels if folded is None else folded)
        return ViewTransformOutput(bev=bev, aux_losses=dict(aux_losses or {}), voxels=voxels)

    def require(self, inp: ViewTransformInput, *fields: str, why: str = "") -> None:
        """Raise ``ValueError`` naming the plugin unless every ``ViewTransformInput`` field in ``fields`` is given
        (``why``: where it comes from, for the message)."""
        if any(getattr(inp, f) is None for f in fields):
            verb = "is" if len(fields) == 1 else "are"
            raise ValueError(f"view transform {self.name or type(self).__name__!r}: ViewTransformInput."
                             f"{' and '.join(fields)} {verb} required" + (f" ({why})" if why else ""))

    def assist_occupancy(self, inp: ViewTransformInput) -> torch.Tensor | None:
        """``inp.radar_occupancy`` (B, Z, Y, X) when this instance's ``assist`` is ``occupancy`` (then required), else
        None."""
        if getattr(self, "assist", None) != OCCUPANCY_ASSIST:
            return None
        self.require(inp, "radar_occupancy", why=f"assist={OCCUPANCY_ASSIST}: the detector's occupancy net provides it")
        return inp.radar_occupancy

    def check_levels(self, inp: ViewTransformInput) -> None:
        """Raise ``ValueError`` unless ``inp`` has one image-feature level per stride."""
        if len(inp.image_feats) != len(self.strides):
            raise ValueError(f"{self.name or type(self).__name__}: got {len(inp.image_feats)} image_feats levels for "
                             f"strides {self.strides}")

    @abstractmethod
    def forward(self, inp: ViewTransformInput) -> ViewTransformOutput:
        """Lift ``inp.image_feats`` to a (B, out_channels, Y, X) BEV."""


class SamplingFamily(ViewTransform):
    """Base of the sampling family's plugins (``sampling``, ``depth_sampling``, ``lxl_occupancy``,
    ``depth_supervised``, ``crn_occupancy``, ``oracle_depth``): one
    :class:`~lxl.view_transform.fast_lift.SamplingLift` (its branches say what is lifted, its two implementations
    compute the same numbers) and the height compression of its K x C_I channels per height bin.

    A subclass builds its lifter and passes it to :meth:`use_lifter`; :meth:`forward` lifts
    :meth:`lift_input` with :meth:`lift_occupancy` and adds :meth:`aux_losses`, the three hooks a plugin overrides.
    """

    impls = ("fast", "literal")

    def use_lifter(self, lifter, num_convs: int, first_kernel: int = 3):
        """Keep ``lifter`` as ``self.lifter`` and its ``impl`` as ``self.impl``, and compress what it lifts
        (``lifter.channels_factor`` x ``in_channels`` per height bin); returns it."""
        self.lifter = lifter
        self.impl = lifter.impl
        self.set_compression(lifter.channels_factor * self.in_channels, num_convs, first_kernel)
        return lifter

    def lift_input(self, inp: ViewTransformInput) -> ViewTransformInput:
        """What the lifter reads (default: ``inp``)."""
        return inp

    def lift_occupancy(self, inp: ViewTransformInput) -> torch.Tensor | None:
        """The occupancy of an ``occupancy`` branch (default: the ``occupancy`` assistance's, else None)."""
        return self.assist_occupancy(inp)

    def aux_losses(self, inp: ViewTransformInput) -> dict[str, torch.Tensor]:
        """The plugin's auxiliary losses (default: none)."""
        return {}

    def forward(self, inp: ViewTransformInput) -> ViewTransformOutput:
        aux = self.aux_losses(inp)
        res = self.lifter(self.lift_input(inp), occupancy=self.lift_occupancy(inp))
        return self.compressed(res.voxels, res.folded, aux)


#: constructor arguments every plugin takes from the builder (not from its YAML)
WIRING = ("grid", "in_channels", "out_channels", "strides")
#: wiring a plugin may take (the builder passes it when the constructor has it): ``radar_channels`` = C_P of the
#: radar BEV, for a plugin that needs ``radar_bev``; ``compress_kernel`` = the first kernel of the plugin's
#: :class:`HeightCompression` (``model.compress_kernel``: 3 as in LXL, 1 in the small CPU preset)
OPTIONAL_WIRING = ("radar_channels", "compress_kernel")


def plugin_options(cls: type) -> tuple[tuple[str, ...], tuple[str, ...], bool]:
    """``(accepted, required, open)``: the YAML keys ``cls``'s constructor accepts (wiring excluded), those without a
    default, and whether it takes ``**kwargs`` (then any key is accepted)."""
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]  # without self
    named = [p for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
             and p.name not in WIRING + OPTIONAL_WIRING]
    return (tuple(p.name for p in named), tuple(p.name for p in named if p.default is p.empty),
            any(p.kind is p.VAR_KEYWORD for p in params))


def _validate_plugin(name: str, cls: type) -> None:
    needs = getattr(cls, "needs", None)
    if not isinstance(needs, frozenset) or not needs <= KNOWN_NEEDS or IMAGE_FEATS not in needs:
        raise TypeError(
            f"view transform {name!r}: class attribute `needs` must be a frozenset containing {IMAGE_FEATS!r} "
            f"and drawn from {sorted(KNOWN_NEEDS)}; got {needs!r}"
        )
    impls = getattr(cls, "impls", None)
    if not isinstance(impls, tuple) or not all(isinstance(i, str) and i for i in impls) or \
            len(set(impls)) != len(impls):
        raise TypeError(f"view transform {name!r}: class attribute `impls` must be a tuple of distinct names "
                        f"(production implementation first), or () for one implementation; got {impls!r}")
    params = inspect.signature(cls.__init__).parameters
    accepted, _, open_ = plugin_options(cls)
    missing = [w for w in WIRING if w not in params] if not open_ else []
    if missing:
        raise TypeError(f"view transform {name!r}: __init__ must take {', '.join(WIRING)}; missing {missing}")
    if not open_ and bool(impls) != ("impl" in accepted):
        raise TypeError(f"view transform {name!r}: a plugin takes an `impl` keyword exactly when it declares "
                        f"`impls`; impls={impls!r}, impl keyword {'present' if 'impl' in accepted else 'absent'}")
    assists = getattr(cls, "assists", None)
    if not isinstance(assists, tuple) or not set(assists) <= set(ASSISTS) or (assists and "none" not in assists):
        raise TypeError(f"view transform {name!r}: class attribute `assists` must be a tuple drawn from {ASSISTS} "
                        f"containing 'none', or (); got {assists!r}")
    if not open_ and bool(assists) != ("assist" in accepted):
        has = "present" if "assist" in accepted else "absent"
        raise TypeError(f"view transform {name!r}: a plugin takes an `assist` keyword exactly when it declares "
                        f"`assists`; assists={assists!r}, assist keyword {has}")
    for attr in ("summary", "paper", "export"):
        if not isinstance(getattr(cls, attr, ""), str) or "\n" in getattr(cls, attr, ""):
            raise TypeError(f"view transform {name!r}: class attribute `{attr}` must be a one-line string")
    _validate_export(name, cls, assists)


def _validate_export(name: str, cls: type, assists: tuple[str, ...]) -> None:
    """The ONNX declarations (module docstring): ``export`` a reason or ``"onnx"``, the flags booleans,
    ``loss_only_assists`` drawn from ``assists``, a pre-voxelised plugin with the methods the export calls."""
    if not getattr(cls, "export", None):
        raise TypeError(f"view transform {name!r}: class attribute `export` must be {EXPORT_ONNX!r} or the reason "
                        "why the plugin does not export, not empty")
    for attr in ("pre_voxelised", "loss_only_points"):
        if not isinstance(getattr(cls, attr, False), bool):
            raise TypeError(f"view transform {name!r}: class attribute `{attr}` must be True or False")
    loss_only = getattr(cls, "loss_only_assists", ())
    if not isinstance(loss_only, tuple) or not set(loss_only) <= set(assists) - {NO_ASSIST}:
        raise TypeError(f"view transform {name!r}: class attribute `loss_only_assists` must be a tuple drawn from its "
                        f"assists {assists!r} other than 'none'; got {loss_only!r}")
    missing = [m for m in ("voxelize_points", "from_cells") if not callable(getattr(cls, m, None))]
    if getattr(cls, "pre_voxelised", False) and missing:
        raise TypeError(f"view transform {name!r}: a pre_voxelised plugin needs the methods {', '.join(missing)} "
                        "(the export voxelises the points before the graph and enters it at from_cells)")


VIEW_TRANSFORMS: Registry[ViewTransform] = Registry(
    "view transform", ViewTransform, entry_point_group="lxl.view_transforms", validate=_validate_plugin
)


def check_view_transform_config(node: Mapping) -> type[ViewTransform]:
    """Check the keys of a ``view_transform`` config node against its plugin's constructor; returns the class.

    Raises:
        ConfigError: ``view_transform.name`` unknown; ``view_transform.<key>`` not accepted by the plugin (the
            message lists the accepted keys); a constructor argument without a value.
    """
    keys = [str(k) for k in node.keys()]
    name = node.get("name") if "name" in keys else None
    if not isinstance(name, str) or name not in VIEW_TRANSFORMS:
        raise ConfigError("view_transform.name", f"one of {', '.join(VIEW_TRANSFORMS.names())}",
                          got=name if "name" in keys else "nothing")
    cls = VIEW_TRANSFORMS.get(name)
    accepted, required, open_ = plugin_options(cls)
    where = f"conf/view_transform/{name}.yaml"
    for key in keys:
        if key != "name" and not open_ and key not in accepted:
            hint = f"not an option of {name!r} ({where})"
            if key == "assist":
                offer = [n for n in VIEW_TRANSFORMS.names() if VIEW_TRANSFORMS.get(n).assists]
                hint += f"; the lifts with a radar-assistance axis: {', '.join(offer)}"
            raise ConfigError(f"view_transform.{key}", f"one of name, {', '.join(accepted)}", got=key, hint=hint)
    for key in required:
        if key not in keys:
            raise ConfigError(f"view_transform.{key}", "a value", got="nothing",
                              hint=f"{name!r} needs it ({where} sets it)")
    return cls


def build_view_transform(
    cfg: Mapping, grid: Grid, in_channels: int, strides: Sequence[int], radar_channels: int | None = None,
    compress_kernel: int | None = None, **overrides
) -> ViewTransform:
    """The plugin a ``conf/view_transform/<name>.yaml`` node describes, wired to the image branch.

    The one place a plugin is constructed (detector builder, contract check, benchmark, tests). The node's keys are
    checked first (:func:`check_view_transform_config`).

    Args:
        cfg: the ``view_transform`` config node (``name`` + the plugin's keyword arguments), resolved or not.
        grid: the BEV/voxel grid.
        in_channels: C of the image features; the output BEV has as many channels (module docstring), unless
            ``out_channels`` is among the overrides (tests, contract checks).
        strides: the image-feature strides of the levels.
        radar_channels: C_P of the radar BEV, passed to a plugin whose constructor takes ``radar_channels``.
        compress_kernel: the first kernel of the height compression, passed to a plugin whose constructor takes
            ``compress_kernel`` (None: the plugin's default, LXL's 3).
        **overrides: keyword arguments replacing the node's (e.g. ``impl="literal"``), and ``out_channels``.
    """
    kwargs = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    out_channels = overrides.pop("out_channels", in_channels)
    kwargs.update(overrides)
    cls = check_view_transform_config(kwargs)
    kwargs.pop("name")
    if "radar_channels" in inspect.signature(cls.__init__).parameters:
        if radar_channels is None:
            raise ValueError(f"view transform {cls.name!r} takes the radar BEV: build_view_transform needs "
                             "radar_channels (C_P)")
        kwargs["radar_channels"] = int(radar_channels)
    if compress_kernel is not None and "compress_kernel" in inspect.signature(cls.__init__).parameters:
        kwargs["compress_kernel"] = int(compress_kernel)
    return cls(grid=grid, in_channels=in_channels, out_channels=out_channels, strides=tuple(strides), **kwargs)


def builtin_names() -> list[str]:
    """The registered plugins defined in lxl's own package (not third-party ones), sorted."""
    package = __name__.rpartition(".")[0] + "."
    return [n for n in VIEW_TRANSFORMS.names() if VIEW_TRANSFORMS.get(n).__module__.startswith(package)]


def plugin_table(names: Sequence[str] | None = None) -> str:
    """The Markdown table of plugins (default: the built-in ones): name, needs, implementations, summary, paper.

    A plugin without ``summary`` shows its class docstring's first line.
    """
    rows = ["| name | needs | impls | assists | what it does | paper |", "|---|---|---|---|---|---|"]
    for name in builtin_names() if names is None else names:
        cls = VIEW_TRANSFORMS.get(name)
        summary = cls.summary or (inspect.getdoc(cls) or "").split("\n")[0]
        needs = ", ".join(f"`{n}`" for n in sorted(cls.needs))
        impls = " / ".join(f"`{i}`" for i in cls.impls) or "-"
        assists = " / ".join(f"`{a}`" for a in cls.assists) or "-"
        rows.append(f"| `{name}` | {needs} | {impls} | {assists} | {summary} | {cls.paper or '-'} |")
    return "\n".join(rows) + "\n"


CATALOG_HEAD = """# View-transform plugins

<!-- Generated by lxl.view_transform.catalog() from the registry; do not edit. Regenerate with
python -c "import lxl.view_transform as v; open('docs/view_transforms.md', 'w').write(v.catalog())" -->

The image view transforms are plugins of one registry (`lxl.view_transform.VIEW_TRANSFORMS`), chosen with
`view_transform=<name>`; the name is also the MLflow param and the report row. Each produces the same
`(B, C, Y, X)` BEV, so the rest of the detector is untouched. A built-in plugin is one module of
`lxl/view_transform/` plus its `conf/view_transform/<name>.yaml` (the one place of its option values); the package
finds its modules itself. `needs` are the inputs it reads (the builder creates a depth net for `depth`, the radar
occupancy net for `radar_occupancy`; the data pipeline loads the dataset's depth maps for `true_depth`, synthetic
datasets only); `impls` its interchangeable implementations of the same numbers, the production one first, the
oracles after it (`impl: ...` in the YAML); `assists` the radar assistances it offers on the lift x assistance
axis (`assist=none|occupancy|depth_supervision`, `lxl/view_transform/assist.py`; "-" for a row whose assistance
is its identity: the presets `lxl_occupancy` (= `depth_sampling` x `occupancy`) and `depth_supervised`
(= `depth_sampling` x `depth_supervision`), `crn_occupancy` (its occupancy lives on the image frustum) and
`oracle_depth`). The contract (`needs`, `impls`, `assists`, `compress`, channels) is documented in
`lxl/view_transform/base.py` and checked by `lxl.testing.check_view_transform`.

"""


def catalog() -> str:
    """``docs/view_transforms.md``: a short header and the built-in plugins' :func:`plugin_table` (a test checks
    that the committed file equals it)."""
    return CATALOG_HEAD + plugin_table()


class HeightCompression(nn.Module):
    """Voxels -> BEV: fold Z into channels, then ``num_convs`` x (3x3 conv, BN, ReLU) (the first conv may be 1x1).

    The authors' code kept these convs in a plain Python list, so they were never registered nor trained;
    here they are an ``nn.Sequential`` (tested to receive gradients and to be in the state dict).

    Args:
        in_channels: channels per height bin (C', e.g. C_I, or 2 C_I for LXL's two branches).
        z_bins: Z.
        out_channels: output BEV channels.
        num_convs: convs in total (LXL: 3; the plugin's YAML sets it).
        first_kernel: kernel size of the first conv (3; 1 for OFT's learnt linear height collapse), odd.
    """

    def __init__(self, in_channels: int, z_bins: int, out_channels: int, num_convs: int,
                 first_kernel: int = 3) -> None:
        super().__init__()
        if first_kernel < 1 or first_kernel % 2 == 0:
            raise ValueError(f"HeightCompression: first_kernel must be odd and >= 1, got {first_kernel}")
        layers: list[nn.Module] = []
        c = in_channels * z_bins
        for i in range(num_convs):
            k = first_kernel if i == 0 else 3
            conv = nn.Conv2d(c, out_channels, k, padding=k // 2, bias=True)
            nn.init.xavier_uniform_(conv.weight)  # LXL's init_weights: xavier uniform, bias 0
            nn.init.zeros_(conv.bias)
            layers += [conv, nn.BatchNorm2d(out_channels), nn.ReLU(inplace=True)]
            c = out_channels
        self.convs = nn.Sequential(*layers)
        self.in_channels, self.z_bins, self.out_channels = in_channels, z_bins, out_channels

    #: (B, C', Z, Y, X) -> (B, Z*C', Y, X), channel index ``z * C' + c`` (z-major)
    fold = staticmethod(fold_height)

    #: False: every conv is an ``nn.Conv2d`` call; True (:func:`lxl.model.set_fast_kernels`): a 1x1 first conv is
    #: one matrix product on the (B*Y*X, Z*C') rows of the channels-last folded map (what the fast lifts write),
    #: the same weights, its output channels-last; equal within fp32 rounding (the weight gradient is summed in
    #: another order; on the CPU at one thread a 1x1 ``Conv2d`` takes PyTorch's slow reference kernel)
    fast_kernel = False

    def forward(self, voxels_or_bev: torch.Tensor) -> torch.Tensor:
        """(B, C', Z, Y, X) voxels, or an already folded (B, Z*C', Y, X) map -> (B, out_channels, Y, X)."""
        x = self.fold(voxels_or_bev) if voxels_or_bev.dim() == 5 else voxels_or_bev
        first = self.convs[0] if self.fast_kernel and isinstance(self.convs, nn.Sequential) else None
        if not (isinstance(first, nn.Conv2d) and first.kernel_size == (1, 1)):  # lxl-bench may swap in an identity
            return self.convs(x)
        b, c, h, w = x.shape
        rows = x.permute(0, 2, 3, 1).reshape(b * h * w, c)  # (B, C, Y, X) -> (B*Y*X, C): a view if channels-last
        y = F.linear(rows, first.weight.view(first.out_channels, c), first.bias)  # (B*Y*X, out)
        y = y.view(b, h, w, -1).permute(0, 3, 1, 2)  # -> (B, out, Y, X), channels-last strides
        return self.convs[1:](y)
