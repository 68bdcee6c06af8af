"""The view-transform plugin contract: typed inputs and outputs, the base class and the registry.

A view transform lifts perspective-view image features into the shared BEV grid (``lxl.geometry.grid``) and
compresses the height, producing ``(B, out_channels, Y, X)`` for every plugin, so the rest of the detector is
untouched by the switch. Each plugin declares in ``needs`` which inputs it uses; the builder creates only the
modules that provide them (a depth net for ``depth``, the radar occupancy net for ``radar_occupancy``), and
the detector fills only those fields of :class:`ViewTransformInput`.

Shapes: B batch, N cameras, C channels, h_l w_l feature map of level l, D depth bins, Z Y X voxels, P points.
"""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import ClassVar

import torch
from omegaconf import DictConfig, OmegaConf
from torch import nn

from lxl.geometry.grid import Grid
from lxl.registry import Registry

# What a plugin may declare in ``needs``.
IMAGE_FEATS = "image_feats"
DEPTH = "depth"
RADAR_OCCUPANCY = "radar_occupancy"
RADAR_POINTS = "radar_points"
KNOWN_NEEDS = frozenset({IMAGE_FEATS, DEPTH, RADAR_OCCUPANCY, RADAR_POINTS})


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
    """Base class of every view-transform plugin.

    Subclasses set the class attribute ``needs`` and implement :meth:`forward`. The builder passes the grid and
    the channel wiring; plugin-specific options come from ``conf/view_transform/<name>.yaml``.

    Args:
        grid: the BEV/voxel grid (ranges, Z bins, depth bins).
        in_channels: C of the image features (every level).
        out_channels: channels of the output BEV.
        strides: the image-feature strides of the levels (e.g. (8, 16, 32)).
    """

    name: ClassVar[str] = ""
    needs: ClassVar[frozenset[str]] = frozenset({IMAGE_FEATS})

    def __init__(self, grid: Grid, in_channels: int, out_channels: int, strides: tuple[int, ...]) -> None:
        super().__init__()
        self.grid = grid
        self.in_channels = int(in_channels)
        self.out_channels = int(out_channels)
        self.strides = tuple(int(s) for s in strides)

    @property
    def num_levels(self) -> int:
        return len(self.strides)

    @abstractmethod
    def forward(self, inp: ViewTransformInput) -> ViewTransformOutput:
        """Lift ``inp.image_feats`` to a (B, out_channels, Y, X) BEV."""


def _validate_plugin(name: str, cls: type) -> None:
    needs = getattr(cls, "needs", None)
    if not isinstance(needs, frozenset) or not needs <= KNOWN_NEEDS or IMAGE_FEATS not in needs:
        raise TypeError(
            f"view transform {name!r}: class attribute `needs` must be a frozenset containing {IMAGE_FEATS!r} "
            f"and drawn from {sorted(KNOWN_NEEDS)}; got {needs!r}"
        )


VIEW_TRANSFORMS: Registry[ViewTransform] = Registry(
    "view transform", ViewTransform, entry_point_group="lxl.view_transforms", validate=_validate_plugin
)


def build_view_transform(
    cfg: Mapping, grid: Grid, in_channels: int, strides: Sequence[int], **overrides
) -> ViewTransform:
    """The plugin a ``conf/view_transform/<name>.yaml`` node describes, wired to the image branch.

    The one place a plugin is constructed (detector builder, contract check, benchmark, tests).

    Args:
        cfg: the ``view_transform`` config node (``name`` + the plugin's keyword arguments), resolved or not.
        grid: the BEV/voxel grid.
        in_channels: C of the image features; the output BEV has as many channels.
        strides: the image-feature strides of the levels.
        **overrides: keyword arguments replacing the node's (e.g. ``impl="literal"``).
    """
    kwargs = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    kwargs.update(overrides)
    cls = VIEW_TRANSFORMS.get(kwargs.pop("name"))
    return cls(grid=grid, in_channels=in_channels, out_channels=in_channels, strides=tuple(strides), **kwargs)


class HeightCompression(nn.Module):
    """Voxels -> BEV: fold Z into channels, then ``num_convs`` x (3x3 conv, BN, ReLU).

    The authors' code kept these convs in a plain Python list, so they were never registered nor trained;
    here they are an ``nn.Sequential`` (tested to receive gradients and to be in the state dict).

    Args:
        in_channels: channels per height bin (C', e.g. C_I, or 2 C_I for LXL's two branches).
        z_bins: Z.
        out_channels: output BEV channels.
        num_convs: convs in total (LXL: 3).
    """

    def __init__(self, in_channels: int, z_bins: int, out_channels: int, num_convs: int = 3) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c = in_channels * z_bins
        for _ in range(num_convs):
            conv = nn.Conv2d(c, out_channels, 3, padding=1, bias=True)
            nn.init.xavier_uniform_(conv.weight)  # LXL's init_weights: xavier uniform, bias 0
            nn.init.zeros_(conv.bias)
            layers += [conv, nn.BatchNorm2d(out_channels), nn.ReLU(inplace=True)]
            c = out_channels
        self.convs = nn.Sequential(*layers)
        self.in_channels, self.z_bins, self.out_channels = in_channels, z_bins, out_channels

    @staticmethod
    def fold(voxels: torch.Tensor) -> torch.Tensor:
        """(B, C', Z, Y, X) -> (B, Z*C', Y, X), channel index ``z * C' + c`` (z-major)."""
        b, c, z, y, x = voxels.shape
        return voxels.transpose(1, 2).reshape(b, z * c, y, x)  # (B,C',Z,Y,X) -> (B,Z,C',Y,X) -> (B,Z*C',Y,X)

    def forward(self, voxels_or_bev: torch.Tensor) -> torch.Tensor:
        """(B, C', Z, Y, X) voxels, or an already folded (B, Z*C', Y, X) map -> (B, out_channels, Y, X)."""
        x = self.fold(voxels_or_bev) if voxels_or_bev.dim() == 5 else voxels_or_bev
        return self.convs(x)
