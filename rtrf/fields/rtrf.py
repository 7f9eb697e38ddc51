"""The RTRF radiance field: a coordinate MLP on raw xyz joined to multi-plane features.

Static field of method.md: VM features (3 plane x line products, concatenated), weighted by the
channel-wise curriculum, concatenated with the normalised coordinate and fed to a mixing MLP with
a concatenation skip; density softplus(o0 + shift) (times the distance scale, so it is per world
unit), colour from an SH + positional-encoding head on the remaining outputs. `density_planes` (not
the reference's) adds a sum of plane features to o0, TensoRF's VM density beside the MLP's: "shared"
the mixing planes' weighted features (the first `density_channels` of each product's channels; the
others carry appearance alone), "separate" a VM grid of its own (`density_channels`, outside the
curriculum, so the density has planes from the first step, as TensoRF's).

The `coord-mlp` baseline is this field with `use_planes: false` (configs/coord-mlp.yaml): no grid,
the MLP on the coordinate alone.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..curriculum import ChannelCurriculum
from ..encoding import VM_COMPONENTS, Component, FactorisedGrid, GridSet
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
        planes = FactorisedGrid(self.components, c.channels, resolution, c.init_std) if c.use_planes else None
        self.grid = planes
        if c.density_planes == "separate" and planes is not None:
            dens = FactorisedGrid(self.components, c.density_channels, resolution, c.init_std, combine="sum")
            self.grid = GridSet({"planes": planes, "density": dens})
        n_in = (planes.out_dim if planes is not None else 0) + int(self.dynamic) + (3 if c.use_coords else 0)
        self.curriculum = ChannelCurriculum(c.curriculum_start, c.curriculum_end, c.channels, len(self.components))
        self.l1 = relu_linear(n_in, c.mlp_width)
        self.l2 = relu_linear(c.mlp_width, c.mlp_width)
        self.l3 = relu_linear(n_in + c.mlp_width, c.mlp_width)
        self.l4 = relu_linear(c.mlp_width, 1 + c.feature_dim)
        self.c1 = relu_linear(color_input_dim(c, self.dynamic), c.color_width)
        self.c2 = relu_linear(c.color_width, 3)

    @property
    def planes(self) -> FactorisedGrid | None:
        """The mixing MLP's planes (None for the coordinate MLP)."""
        return self.grid["planes"] if isinstance(self.grid, GridSet) else self.grid

    def grid_coords(self, xn: torch.Tensor, t: torch.Tensor | None) -> torch.Tensor:
        """The grid's input from box coordinates xn (N, 3) and times t (N,) or None: xn (static)."""
        return xn

    @in_row_blocks
    def query(
        self, x: torch.Tensor, t: torch.Tensor | None = None, *, progress: float | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Density and colour features at world points (`Field.query`).

        sigma = softplus(shift [+ o0, with mlp_density] [+ the density planes' summed features]) x scale;
        "shared" density planes sum the first density_channels channels of each plane x line product.
        """
        self.check_time(t)
        xn = self.normalize(x)
        planes, c = self.planes, self.config
        f = None  # the curriculum-weighted plane features (N, 3C); None where they are all zero
        pre = xn.new_full((xn.shape[0],), c.density_shift)  # the density's pre-activation (N,)
        if planes is not None:
            coords, w = self.grid_coords(xn, t), self.curriculum.weights(progress)
            if w is None or bool(w.any()):  # before the curriculum starts the planes are skipped
                f = planes(coords)
                f = f if w is None else f * w.to(f.device, f.dtype)
            elif not c.use_coords:  # planes-only MLP before the curriculum: a zero input
                f = xn.new_zeros(xn.shape[0], planes.out_dim)
            if c.density_planes == "separate":
                pre = pre + self.grid["density"](coords).sum(-1).float()
        blocks = [(f, planes.out_dim)] if planes is not None else []  # the MLP input u = [f, t, xn]
        if self.dynamic:
            blocks.append((t.to(xn.dtype)[:, None], 1))
        if c.use_coords:
            blocks.append((xn, 3))
        h = F.relu_(self.l2(F.relu_(linear_over_blocks(self.l1, blocks))))
        o = self.l4(F.relu_(linear_over_blocks(self.l3, blocks + [(h, c.mlp_width)])))
        if c.mlp_density:
            pre = pre + o[:, 0].float()
        if c.density_planes == "shared" and f is not None:
            # (products, C, N): the grid's channels-first layout, whose rows the slice keeps contiguous
            per_product = f.t().reshape(-1, c.channels, f.shape[0])
            pre = pre + per_product[:, : c.density_channels].sum((0, 1)).float()
        sigma = F.softplus(pre.clamp(max=1e4)) * c.distance_scale
        return sigma, o[:, 1:]

    def color(
        self, features: torch.Tensor, d: torch.Tensor, t: torch.Tensor | None = None, ray: torch.Tensor | None = None
    ) -> torch.Tensor:
        """RGB (M, 3) in [0, 1] from features (M, feature_dim), the rays' unit view directions d (R, 3)
        and (dynamic) times t (R,), and the ray (M,) of each sample or None (`Field.color`)."""
        self.check_time(t)
        return color_head(self.c1, self.c2, self.config, features, d, t, ray)
