"""The RTRF radiance field: a coordinate MLP on raw xyz joined to multi-plane features.

Static field of method.md: VM features (3 plane x line products, concatenated), weighted by the
channel-wise curriculum, concatenated with the normalised coordinate and fed to a mixing MLP with
a concatenation skip; density softplus(o0 + shift) (times the distance scale, so it is per world
unit), colour from an SH + positional-encoding head on the remaining outputs. With `plane_density`
(this project's default, not the reference's) the sum of the weighted plane features is added to o0,
TensoRF's VM density beside the MLP's: the planes shape density directly from their first step.

The `coord-mlp` baseline is this field with `use_planes: false` (configs/coord-mlp.yaml): no grid,
the MLP on the coordinate alone.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..curriculum import ChannelCurriculum
from ..encoding import VM_COMPONENTS, Component, FactorisedGrid
from .base import Field
from .color import color_head, color_input_dim
from .config import FieldConfig
from .layers import in_row_blocks, linear_over_blocks, relu_linear


class RTRFField(Field):
    """The RTRF field over an axis-aligned box (static: t=None only).

    Args:
        config: architecture.
        aabb: (2, 3) box in world units; points are normalised to [-1, 1]^3 inside it.
        resolution: initial grid vertices per axis (3 ints, or `grid_resolution`'s).

    `components` are the grid's plane pairs; a dynamic subclass (`rtrf_dynamic.py`) swaps in
    HexPlane's, and with `dynamic` set the MLP input gains t: u = [f, t, xn].
    """

    components: tuple[Component, ...] = VM_COMPONENTS

    def __init__(self, config: FieldConfig, aabb: torch.Tensor, resolution: list[int]) -> None:
        if not (config.use_planes or config.use_coords):
            raise ValueError("the field needs planes, coordinates or both")
        super().__init__(config, aabb)
        c = config
        if len(resolution) == 3:
            resolution = self.grid_resolution(list(resolution), 0.0)
        self.grid = FactorisedGrid(self.components, c.channels, resolution, c.init_std) if c.use_planes else None
        n_grid = self.grid.out_dim if self.grid is not None else 0
        n_in = n_grid + int(self.dynamic) + (3 if c.use_coords else 0)
        self.curriculum = ChannelCurriculum(c.curriculum_start, c.curriculum_end, c.channels, len(self.components))
        self.l1 = relu_linear(n_in, c.mlp_width)
        self.l2 = relu_linear(c.mlp_width, c.mlp_width)
        self.l3 = relu_linear(n_in + c.mlp_width, c.mlp_width)
        self.l4 = relu_linear(c.mlp_width, 1 + c.feature_dim)
        self.c1 = relu_linear(color_input_dim(c, self.dynamic), c.color_width)
        self.c2 = relu_linear(c.color_width, 3)

    def grid_coords(self, xn: torch.Tensor, t: torch.Tensor | None) -> torch.Tensor:
        """The grid's input from box coordinates xn (N, 3) and times t (N,) or None: xn (static)."""
        return xn

    @in_row_blocks
    def query(
        self, x: torch.Tensor, t: torch.Tensor | None = None, *, progress: float | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Density and colour features at world points (`Field.query`).

        sigma = softplus([o0, with mlp_density] + shift [+ sum of the weighted plane features, with
        plane_density]) x scale.
        """
        self.check_time(t)
        xn = self.normalize(x)
        f = None  # the curriculum-weighted plane features (N, 3C); None where they are all zero
        if self.grid is not None:
            w = self.curriculum.weights(progress)
            if w is None or bool(w.any()):  # before the curriculum starts the planes are skipped
                f = self.grid(self.grid_coords(xn, t))
                f = f if w is None else f * w.to(f.device, f.dtype)
            elif not self.config.use_coords:  # planes-only MLP before the curriculum: a zero input
                f = xn.new_zeros(xn.shape[0], self.grid.out_dim)
        blocks = [(f, self.grid.out_dim)] if self.grid is not None else []  # the MLP input u = [f, t, xn]
        if self.dynamic:
            blocks.append((t.to(xn.dtype)[:, None], 1))
        if self.config.use_coords:
            blocks.append((xn, 3))
        h = F.relu_(self.l2(F.relu_(linear_over_blocks(self.l1, blocks))))
        o = self.l4(F.relu_(linear_over_blocks(self.l3, blocks + [(h, self.config.mlp_width)])))
        pre = o[:, 0].float() + self.config.density_shift if self.config.mlp_density else None
        if self.config.plane_density and f is not None:
            pre = f.sum(-1).float() + self.config.density_shift if pre is None else pre + f.sum(-1).float()
        if pre is None:  # density from the planes alone, before the curriculum lets any in
            pre = xn.new_full((xn.shape[0],), self.config.density_shift)
        pre = pre.clamp(max=1e4)
        sigma = F.softplus(pre) * self.config.distance_scale
        return sigma, o[:, 1:]

    @in_row_blocks
    def color(self, features: torch.Tensor, d: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
        """RGB (N, 3) in [0, 1] from features (N, feature_dim), unit view directions d (N, 3) and
        (dynamic) the times t (N,)."""
        self.check_time(t)
        return color_head(self.c1, self.c2, self.config, features, d, t)
