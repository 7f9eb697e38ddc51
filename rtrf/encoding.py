"""Factorised grid encodings: TensoRF's vector-matrix (VM) and HexPlane's space-time planes.

One class covers both. A *component* is a pair of factors; each factor is a grid over one axis
(a line) or two axes (a plane) of the normalised input coordinate. The component's feature is the
elementwise product of its two factors' bilinearly interpolated C channels, and the components'
features are concatenated (RTRF, 3C values) or summed over components (TensoRF).

Static VM:   ((0, 1), (2,)), ((0, 2), (1,)), ((1, 2), (0,))   - plane XY with line Z, ...
HexPlane:    ((0, 1), (2, 3)), ((0, 2), (1, 3)), ((1, 2), (0, 3))  - plane XY with plane ZT, ...
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

Axes = tuple[int, ...]
Component = tuple[Axes, Axes]

VM_COMPONENTS: tuple[Component, ...] = (((0, 1), (2,)), ((0, 2), (1,)), ((1, 2), (0,)))
HEXPLANE_COMPONENTS: tuple[Component, ...] = (((0, 1), (2, 3)), ((0, 2), (1, 3)), ((1, 2), (0, 3)))


class FactorisedGrid(nn.Module):
    """Grid factors over axis pairs of a coordinate in [-1, 1]^D.

    Args:
        components: the (factor axes, factor axes) pairs, see the module docstring.
        channels: C, channels per factor.
        resolution: grid cells (vertices) per axis, length D.
        init_std: factors start as N(0, init_std^2).
        combine: "concat" -> (N, n_components * C); "sum" -> (N, C) summed over components.
    """

    def __init__(
        self,
        components: tuple[Component, ...],
        channels: int,
        resolution: list[int],
        init_std: float = 0.1,
        combine: str = "concat",
    ) -> None:
        super().__init__()
        if combine not in ("concat", "sum"):
            raise ValueError(f"combine must be 'concat' or 'sum', got {combine!r}")
        self.components = tuple((tuple(a), tuple(b)) for a, b in components)
        self.channels = channels
        self.combine = combine
        self.n_axes = 1 + max(max(a) for comp in self.components for a in comp)
        self._check_resolution(resolution)
        self.resolution = list(resolution)
        self.factors = nn.ParameterList()
        for comp in self.components:
            for axes in comp:
                self.factors.append(
                    nn.Parameter(_channels_last(init_std * torch.randn(self._shape(axes, self.resolution))))
                )

    def _check_resolution(self, resolution: list[int]) -> None:
        if len(resolution) != self.n_axes:
            raise ValueError(
                f"this grid spans {self.n_axes} axes: give {self.n_axes} resolutions, got {list(resolution)}"
            )

    @property
    def has_time(self) -> bool:
        """True when a factor spans axis 3, the time axis of a space-time grid."""
        return self.n_axes > 3

    @property
    def out_dim(self) -> int:
        return self.channels * (len(self.components) if self.combine == "concat" else 1)

    def _shape(self, axes: Axes, resolution: list[int]) -> tuple[int, ...]:
        # grid_sample's 2D input is (1, C, H, W) with x indexing W and y indexing H.
        # A plane over (a, b) is stored as H = res[b], W = res[a]; a line over (a,) as (res[a], 1).
        if len(axes) == 2:
            return (1, self.channels, resolution[axes[1]], resolution[axes[0]])
        return (1, self.channels, resolution[axes[0]], 1)

    @staticmethod
    def _sample(factor: torch.Tensor, coords: torch.Tensor, axes: Axes) -> torch.Tensor:
        """Bilinear lookup of factor (1, C, H, W) at coords (N, D) -> (C, N), channels first."""
        if len(axes) == 2:
            grid = coords[:, list(axes)]
        else:
            grid = torch.stack([torch.zeros_like(coords[:, axes[0]]), coords[:, axes[0]]], -1)
        out = F.grid_sample(factor, grid.view(1, -1, 1, 2), mode="bilinear", align_corners=True)
        return out.view(factor.shape[1], -1)

    def forward(self, coords: torch.Tensor) -> torch.Tensor:
        """coords (N, D) in [-1, 1] -> features (N, out_dim).

        The products are formed channels first, where grid_sample leaves them contiguous, and the
        result is their transpose (a column-major view): one layout change instead of one per factor.
        """
        feats = []
        for i, comp in enumerate(self.components):
            a = self._sample(self.factors[2 * i], coords, comp[0])
            b = self._sample(self.factors[2 * i + 1], coords, comp[1])
            feats.append(a * b)
        if self.combine == "sum":
            total = feats[0]
            for f in feats[1:]:
                total = total + f
            return total.t()
        return torch.cat(feats, 0).t()

    @torch.no_grad()
    def upsample(self, resolution: list[int]) -> None:
        """Resample every factor to a new per-axis resolution (bilinear, align_corners=True):
        one int per axis the grid spans (3 for VM, 4 for HexPlane: x, y, z, t)."""
        self._check_resolution(resolution)
        for i, comp in enumerate(self.components):
            for j, axes in enumerate(comp):
                k = 2 * i + j
                shape = self._shape(axes, resolution)
                self.factors[k] = nn.Parameter(
                    _channels_last(
                        F.interpolate(self.factors[k].data, size=shape[2:], mode="bilinear", align_corners=True)
                    )
                )
        self.resolution = list(resolution)

    def smoothness(self, axis_weights: dict[int, float] | None = None) -> torch.Tensor:
        """Weighted sum of the mean squared first differences of every factor along each of its
        axes of extent > 1 (quadratic TV).

        axis_weights: coordinate axis -> weight of the differences along it (missing axes: 1); the
        space-time field weights the time axis 3 by 2.5 (HexPlane's time-smoothness ratio).
        A plane over (a, b) differs along a (its W) and b (its H), a line over (a,) along a.
        Axes of extent 1 (the width of a line, a 1x1 plane) contribute nothing: their difference
        count is zero, and the term is guarded instead of dividing 0 by 0.
        """
        weights = axis_weights or {}
        total = self.factors[0].new_zeros(())
        for f, axes in zip(self.factors, (axes for comp in self.components for axes in comp)):
            # dim 2 (H) runs along the last axis of the factor, dim 3 (W) along the first of a plane
            for dim, axis in ((2, axes[-1]), (3, axes[0])):
                if f.shape[dim] > 1:
                    total = total + weights.get(axis, 1.0) * f.diff(dim=dim).square().mean()
        return total

    def l1(self) -> torch.Tensor:
        """Mean absolute value over all factors."""
        return sum(f.abs().mean() for f in self.factors) / len(self.factors)


class GridSet(nn.ModuleDict):
    """Several factorised grids upsampled and regularised together (TensoRF's density + appearance)."""

    def upsample(self, resolution: list[int]) -> None:
        for g in self.values():
            g.upsample(resolution)

    def smoothness(self, axis_weights: dict[int, float] | None = None) -> torch.Tensor:
        return sum(g.smoothness(axis_weights) for g in self.values())

    def l1(self) -> torch.Tensor:
        return sum(g.l1() for g in self.values()) / len(self)


def _channels_last(factor: torch.Tensor) -> torch.Tensor:
    """A factor (1, C, H, W) stored with its C channels of a texel side by side (channels-last
    strides, the same values): grid_sample's bilinear lookups then read each corner's channels
    together, about a third faster on the CPU."""
    return factor.contiguous(memory_format=torch.channels_last)


def log_spaced_resolutions(n_init: int, n_final: int, n_steps: int) -> list[int]:
    """Voxel counts log-spaced from n_init to n_final (inclusive) over n_steps + 1 values.

    Returns the total voxel count at each stage (TensoRF's N_voxel_list, without the first).
    """
    if n_steps <= 0:
        return []
    vals = torch.exp(torch.linspace(math.log(n_init), math.log(n_final), n_steps + 1))
    return [int(round(v.item())) for v in vals[1:]]


def resolution_for_voxels(n_voxels: int, aabb_size: list[float]) -> list[int]:
    """Per-axis grid resolution with about n_voxels cells in total, cells cubic in world units."""
    volume = 1.0
    for s in aabb_size:
        volume *= s
    side = (volume / n_voxels) ** (1 / 3)
    return [max(2, int(round(s / side))) for s in aabb_size]
