"""The `tensorf-vm` baseline: TensoRF's own VM field in this project's modules.

Density: a separate VM grid of `density_channels`, summed over components and channels, through
the same softplus(x + shift) x distance scale (no MLP: TensoRF's cheap density). Appearance: a VM
grid of `channels` (concatenated), a linear basis (no bias) to `feature_dim` features, and the same
colour head as RTRF (`rtrf.fields.color`). No coordinate input, no curriculum.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..curriculum import ChannelCurriculum
from ..encoding import VM_COMPONENTS, Component, FactorisedGrid, GridSet
from .base import Field
from .color import color_head, color_input_dim
from .config import FieldConfig
from .layers import in_row_blocks, relu_linear


class TensoRFField(Field):
    """TensoRF's VM field over an axis-aligned box (static: t=None only); `grid` holds both grids.

    Args:
        config: architecture (curriculum_start == curriculum_end: it has no curriculum).
        aabb: (2, 3) box in world units.
        resolution: initial grid vertices per axis (3 ints, or `grid_resolution`'s).

    `components` are the grids' factor pairs; the `hexplane` subclass swaps in HexPlane's.
    """

    components: tuple[Component, ...] = VM_COMPONENTS

    def __init__(self, config: FieldConfig, aabb: torch.Tensor, resolution: list[int]) -> None:
        if config.curriculum_start != config.curriculum_end:
            raise ValueError("tensorf-vm has no curriculum: set curriculum_start == curriculum_end")
        super().__init__(config, aabb)
        c = config
        if len(resolution) == 3:
            resolution = self.grid_resolution(list(resolution), 0.0)
        comps = self.components
        self.grid = GridSet(
            {
                "density": FactorisedGrid(comps, c.density_channels, resolution, c.init_std, combine="sum"),
                "appearance": FactorisedGrid(comps, c.channels, resolution, c.init_std),
            }
        )
        self.curriculum = ChannelCurriculum(0.0, 0.0, c.channels, len(comps))
        self.basis = nn.Linear(self.grid["appearance"].out_dim, c.feature_dim, bias=False)
        self.c1 = relu_linear(color_input_dim(c), c.color_width)
        self.c2 = relu_linear(c.color_width, 3)

    @in_row_blocks
    def query(
        self, x: torch.Tensor, t: torch.Tensor | None = None, *, progress: float | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """sigma (N,) per world unit and features (N, feature_dim) at world points (`Field.query`);
        `progress` changes nothing (no curriculum)."""
        self.check_time(t)
        xn = self.grid_coords(self.normalize(x), t)
        pre = (self.grid["density"](xn).sum(-1).float() + self.config.density_shift).clamp(max=1e4)
        sigma = F.softplus(pre) * self.config.distance_scale
        return sigma, self.basis(self.grid["appearance"](xn))

    def grid_coords(self, xn: torch.Tensor, t: torch.Tensor | None) -> torch.Tensor:
        """The grids' input from box coordinates xn (N, 3) and times t (N,) or None: xn (static)."""
        return xn

    def color(
        self, features: torch.Tensor, d: torch.Tensor, t: torch.Tensor | None = None, ray: torch.Tensor | None = None
    ) -> torch.Tensor:
        """RGB (M, 3) in [0, 1] from features (M, feature_dim), the rays' unit view directions d (R, 3)
        and the ray (M,) of each sample or None (`Field.color`)."""
        self.check_time(t)
        return color_head(self.c1, self.c2, self.config, features, d, ray=ray)
