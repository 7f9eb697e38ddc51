"""The space-time RTRF field (method.md, "Dynamic field"): the static RTRF field on HexPlane's planes.

Points (x, t): box coordinates xn in [-1, 1]^3 and t in [-1, 1] form the grid's 4-axis input. The
six planes pair up as XY.ZT, XZ.YT, YZ.XT (`HEXPLANE_COMPONENTS`, the same `FactorisedGrid` as the
static VM planes), multiplied within a pair and concatenated across pairs (3C values), weighted by
the same channel-wise curriculum. The mixing MLP gets u = [f, t, xn] with t raw, the colour head
also t. The time axis has `time_cells_init` vertices at the start and `time_cells_final` after the
last upsample, linear in between; its smoothness term weighs `time_smoothness_weight`.

`SpaceTime` is what every dynamic kind shares (the `hexplane` baseline in `hexplane.py` too).
"""

from __future__ import annotations

from typing import ClassVar

import torch

from ..encoding import HEXPLANE_COMPONENTS, Component, FactorisedGrid
from .rtrf import RTRFField


class SpaceTime:
    """Mixin for a field class whose grids span (x, y, z, t): HexPlane's components, times required,
    a time axis in the grid resolution and occupancy as the maximum over time."""

    dynamic: ClassVar[bool] = True
    components: tuple[Component, ...] = HEXPLANE_COMPONENTS

    def grid_resolution(self, spatial: list[int], stage: float) -> list[int]:
        """`spatial` (3 ints) and the time vertices at upsample `stage` in [0, 1]: time_cells_init at
        0, time_cells_final at 1, rounded linear steps in between (the reference's linspace)."""
        c = self.config
        s = min(1.0, max(0.0, float(stage)))
        return list(spatial[:3]) + [int(round(c.time_cells_init + s * (c.time_cells_final - c.time_cells_init)))]

    def grid_coords(self, xn: torch.Tensor, t: torch.Tensor | None) -> torch.Tensor:
        """The grid's input (N, 4) from box coordinates xn (N, 3) and times t (N,) in [-1, 1]."""
        return torch.cat([xn, t.to(xn.dtype)[:, None]], -1)

    def occupancy_times(self) -> torch.Tensor:
        """The times (T,) in [-1, 1] the occupancy density takes its maximum over: the vertices of the
        time axis (16 -> 24 of them). Between two vertices every plane product is linear in t, so the
        features at any time are a blend of those at the two vertices around it; fewer times would
        miss a part that moves more than its own size between them (the demo's body), and the
        occupancy grid would then cull it at the times between."""
        grids = [m for m in self.modules() if isinstance(m, FactorisedGrid)]
        n = grids[0].resolution[3] if grids else self.config.time_cells_final  # no grid: the finest
        return torch.linspace(-1.0, 1.0, n, device=self.aabb.device)

    def occupancy_density(self, x: torch.Tensor) -> torch.Tensor:
        """The maximum over `occupancy_times` of the density (N,) per world unit at world points
        x (N, 3): a cell is empty only where the field is empty at every time."""
        out = None
        for t in self.occupancy_times():
            sigma = self.density(x, t.expand(x.shape[0]).to(x.dtype))
            out = sigma if out is None else torch.maximum(out, sigma)
        return out


class RTRFDynamicField(SpaceTime, RTRFField):
    """The space-time RTRF field over an axis-aligned box: times t (N,) in [-1, 1] required.

    Args:
        config: architecture (time_cells_init/final and time_smoothness_weight are read here).
        aabb: (2, 3) box in world units.
        resolution: initial vertices per spatial axis (3 ints; time_cells_init are added) or the
            4 of a checkpoint.
    """
