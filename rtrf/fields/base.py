"""The Field protocol: what the renderer, the trainer, the occupancy grid and the mesh code may ask
of a radiance field, and nothing more.

A field lives over an axis-aligned box `aabb` (2, 3) in world (scene) units. Points x are (N, 3)
world positions; directions d are (N, 3) unit vectors; times t are (N,) in [-1, 1] (one per point)
or None. Densities sigma are (N,) float32 per world unit (>= 0); colours (N, 3) in [0, 1].

The renderer evaluates a field in two halves, `query` at every sample and `color` only at the
samples whose weight counts, so both are part of the protocol; `density` and `forward` are the
whole-field views of them at evaluation (no curriculum). A static field (`dynamic = False`) takes
t=None only and raises a ValueError naming itself when given a time.
"""

from __future__ import annotations

from abc import ABCMeta, abstractmethod
from typing import ClassVar

import torch
from torch import nn

from ..contraction import CONTRACTED_EXTENT, box_coords, contract
from .config import FieldConfig


class Field(nn.Module, metaclass=ABCMeta):
    """Abstract radiance field over a box.

    Attributes every kind sets:
        config: its FieldConfig (a checkpoint rebuilds the field from it).
        aabb: (2, 3) float32 buffer, the box in world units.
        grid: the factorised grids (`FactorisedGrid` or a set of them) or None for a field without
            any: the trainer gives their parameters the grid learning rate.
        dynamic: class flag, True for fields of space and time.
        contracted: False for a field over its box; True for one over all of space, contracted
            (`rtrf.contraction`) into a cube twice the box (set by its `SceneModel`).
    """

    dynamic: ClassVar[bool] = False
    contracted: bool = False
    grid: nn.Module | None

    def __init__(self, config: FieldConfig, aabb: torch.Tensor) -> None:
        """Raises `FieldConfig.validate`'s ValueError for a configuration no field can use."""
        config.validate()
        super().__init__()
        self.config = config
        self.register_buffer("aabb", torch.as_tensor(aabb, dtype=torch.float32).reshape(2, 3).clone())

    # -- what each kind implements ---------------------------------------------------------------
    @abstractmethod
    def query(
        self, x: torch.Tensor, t: torch.Tensor | None = None, *, progress: float | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Density and colour features at world points.

        x: (N, 3) world units; t: (N,) in [-1, 1] or None; progress: training progress in [0, 1)
        for the curriculum, None when evaluating. Returns sigma (N,) float32 per world unit (>= 0)
        and features (N, feature_dim) for `color`.
        """

    @abstractmethod
    def color(
        self, features: torch.Tensor, d: torch.Tensor, t: torch.Tensor | None = None, ray: torch.Tensor | None = None
    ) -> torch.Tensor:
        """RGB (M, 3) in [0, 1] from `query`'s features (M, feature_dim) at M samples, seen along
        rays with unit view directions d (R, 3) at times t (R,) or None: ray (M,) long is the row of
        d and t of each sample, or None when each sample has its own (R = M). The renderers pass the
        rays and their samples' rays, so what depends on the ray alone is formed once per ray."""

    # -- the protocol built on them --------------------------------------------------------------
    def density(self, x: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
        """sigma (N,) per world unit at world points x (N, 3) and times t (N,) or None, as at evaluation."""
        return self.query(x, t)[0]

    def forward(
        self, x: torch.Tensor, d: torch.Tensor, t: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """sigma (N,) per world unit and RGB (N, 3) in [0, 1] at world points x (N, 3) seen along
        unit directions d (N, 3) at times t (N,) or None, as at evaluation."""
        sigma, features = self.query(x, t)
        return sigma, self.color(features, d, t)

    def occupancy_density(self, x: torch.Tensor) -> torch.Tensor:
        """The density (N,) per world unit the occupancy grid marks cells from, at world points x
        (N, 3): a cell is empty only where this is low at every time. A static field's density."""
        return self.density(x)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """World points (N, 3) -> the grid's coordinates, [-1, 1]^3 over the field's domain: the box
        (outside points land outside), or for a `contracted` field all of space, the box's
        contraction (`rtrf.contraction`) halved, so that the box fills [-1/2, 1/2]^3."""
        xn = box_coords(x, self.aabb)
        return contract(xn) / CONTRACTED_EXTENT if self.contracted else xn

    def check_time(self, t: torch.Tensor | None) -> None:
        """Raise a ValueError when a static field is given a time or a dynamic one none."""
        if t is not None and not self.dynamic:
            raise ValueError(
                f"the {self.config.kind!r} field is static: it takes t=None, not times "
                f"(rays with times need a dynamic field)"
            )
        if t is None and self.dynamic:
            raise ValueError(
                f"the {self.config.kind!r} field is dynamic: it needs times t (N,) in [-1, 1], "
                f"got t=None (give the rays their times)"
            )

    def grid_resolution(self, spatial: list[int], stage: float) -> list[int]:
        """The grid's vertices per axis for `spatial` vertices per spatial axis (3 ints) at `stage`
        of the upsample schedule (0 at the start, 1 after the last upsample): a static field's are
        the spatial ones; a dynamic field appends its time axis."""
        return list(spatial)

    # -- the grids: upsampling and regularisers --------------------------------------------------
    def upsample(self, resolution: list[int]) -> None:
        """Resample the grids to `resolution` vertices per axis (`grid_resolution`'s: 3 ints, 4 for a
        dynamic field); no-op without grids."""
        if self.grid is not None:
            self.grid.upsample(resolution)

    def smoothness(self) -> torch.Tensor | None:
        """The grids' quadratic smoothness term (a scalar tensor), or None without grids; terms
        along the time axis (axis 3, dynamic grids only) weigh `time_smoothness_weight`."""
        return None if self.grid is None else self.grid.smoothness({3: self.config.time_smoothness_weight})

    def l1_penalty(self) -> torch.Tensor | None:
        """The grids' mean absolute value (a scalar tensor), or None without grids. (Not named `l1`:
        the RTRF field's first layer holds that name in its checkpoints.)"""
        return None if self.grid is None else self.grid.l1()

    def grid_parameters(self) -> list[nn.Parameter]:
        """The parameters trained at the grid learning rate (empty without grids)."""
        return [] if self.grid is None else list(self.grid.parameters())
