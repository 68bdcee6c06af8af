"""The BEV / voxel grid: the ONE place where ranges, cell sizes and axis orders are defined.

Axes (tested in ``tests/geometry/test_grid.py``): voxels are ``(B, C, Z, Y, X)`` and BEV maps ``(B, C, Y, X)``
with X along radar +x (forward), Y along radar +y (left) and Z along radar +z (up); index 0 is the minimum
of each range, so a point farther forward lands at a larger X index. This is LXL's and mmdet3d's
``PointPillarsScatter`` / CenterPoint convention (``ind = y * W + x``).

Two resolutions share one point-cloud range (``pcr``): the radar pillar grid (``pillar_size``, e.g. 0.16 m
-> 320 x 320) and the BEV grid of the fused features, the image voxels and the head, which is the pillar
grid downsampled by ``bev_stride`` (2 -> 160 x 160 cells of 0.32 m). The image voxels add ``z_bins`` height
bins over the range's z extent (5 bins of 1 m over [-3, 2] for VoD).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class Grid:
    """Point-cloud range and resolutions. Every field is required: the values live in ``conf/grid/*.yaml``
    (``lxl.build.build_grid`` makes the grid of a composed config).

    Attributes:
        pcr: ``(x_min, y_min, z_min, x_max, y_max, z_max)`` metres, radar frame.
        pillar_size: ``(dx, dy)`` of the radar pillars.
        bev_stride: BEV cell = ``bev_stride`` pillars.
        z_bins: number of height bins of the image voxels (and of the radar occupancy).
        depth_bins: number of camera depth bins ``D`` over ``[0, max_depth)``.
        max_depth: metres.
    """

    pcr: tuple[float, float, float, float, float, float]
    pillar_size: tuple[float, float]
    bev_stride: int
    z_bins: int
    depth_bins: int
    max_depth: float

    def __post_init__(self) -> None:
        x0, y0, z0, x1, y1, z1 = self.pcr
        if not (x1 > x0 and y1 > y0 and z1 > z0):
            raise ValueError(f"grid.pcr {self.pcr}: expected (x_min, y_min, z_min, x_max, y_max, z_max) with max > min")
        for name, n in (("x", self.pillar_nx), ("y", self.pillar_ny)):
            if n % self.bev_stride:
                raise ValueError(f"grid: {n} pillars along {name} are not divisible by bev_stride {self.bev_stride}")

    # --- radar pillars ---------------------------------------------------------------------------------
    @property
    def pillar_nx(self) -> int:
        return int(round((self.pcr[3] - self.pcr[0]) / self.pillar_size[0]))

    @property
    def pillar_ny(self) -> int:
        return int(round((self.pcr[4] - self.pcr[1]) / self.pillar_size[1]))

    # --- BEV / voxels ------------------------------------------------------------------------------------
    @property
    def nx(self) -> int:
        """BEV cells along x (the W of a (B, C, Y, X) map)."""
        return self.pillar_nx // self.bev_stride

    @property
    def ny(self) -> int:
        """BEV cells along y (the H of a (B, C, Y, X) map)."""
        return self.pillar_ny // self.bev_stride

    @property
    def nz(self) -> int:
        return self.z_bins

    @property
    def cell_size(self) -> tuple[float, float, float]:
        """(dx, dy, dz) of one voxel of the BEV/voxel grid."""
        x0, y0, z0, x1, y1, z1 = self.pcr
        return ((x1 - x0) / self.nx, (y1 - y0) / self.ny, (z1 - z0) / self.nz)

    def voxel_centres(self, device=None, dtype=torch.float32) -> torch.Tensor:
        """(Z, Y, X, 3) radar-frame centres ``(x, y, z)`` of the voxels: ``x_i = x_min + (i + 0.5) dx``."""
        x0, y0, z0 = self.pcr[:3]
        dx, dy, dz = self.cell_size
        xs = x0 + (torch.arange(self.nx, device=device, dtype=torch.float64) + 0.5) * dx
        ys = y0 + (torch.arange(self.ny, device=device, dtype=torch.float64) + 0.5) * dy
        zs = z0 + (torch.arange(self.nz, device=device, dtype=torch.float64) + 0.5) * dz
        z, y, x = torch.meshgrid(zs, ys, xs, indexing="ij")  # each (Z, Y, X)
        return torch.stack([x, y, z], dim=-1).to(dtype)

    def bev_index(self, xy: torch.Tensor) -> torch.Tensor:
        """(..., 2) radar x, y -> (..., 2) integer BEV ``(ix, iy)`` (floor; may be out of range)."""
        dx, dy, _ = self.cell_size
        ix = torch.floor((xy[..., 0] - self.pcr[0]) / dx)
        iy = torch.floor((xy[..., 1] - self.pcr[1]) / dy)
        return torch.stack([ix, iy], dim=-1).long()

    @property
    def depth_bin_size(self) -> float:
        return self.max_depth / self.depth_bins

    def depth_bin_centres(self) -> torch.Tensor:
        """(D,) centres ``(k + 0.5) * step`` (LXL's ``grid_sample(align_corners=False)`` depth semantics)."""
        return (torch.arange(self.depth_bins, dtype=torch.float32) + 0.5) * self.depth_bin_size
