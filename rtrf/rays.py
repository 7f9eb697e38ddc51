"""A batch of rays: where they start, where they point, the part of them that counts, and when."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


@dataclass
class Rays:
    """N rays, all tensors on one device.

    origins: (N, 3) float32, world (scene) units.
    directions: (N, 3) float32 unit vectors (the renderer's distances are world units only for unit
        directions; this is not checked).
    near, far: (N,) float32, world units along each ray: only [near, far] is sampled (far may be inf).
    times: (N,) float32 in [-1, 1], the time each ray was seen at (dynamic scenes), or None for a
        static scene; a static field refuses rays with times.
    The shapes are checked on construction (a ValueError names the tensor).
    """

    origins: torch.Tensor
    directions: torch.Tensor
    near: torch.Tensor
    far: torch.Tensor
    times: torch.Tensor | None = None

    def __post_init__(self) -> None:
        if self.origins.ndim != 2 or self.origins.shape[1] != 3:
            raise ValueError(f"Rays.origins must be (N, 3), got {tuple(self.origins.shape)}")
        n = self.origins.shape[0]
        if tuple(self.directions.shape) != (n, 3):
            raise ValueError(f"Rays.directions must be ({n}, 3) like the origins, got {tuple(self.directions.shape)}")
        named = {"near": self.near, "far": self.far}
        if self.times is not None:
            named["times"] = self.times
        for name, value in named.items():
            if tuple(value.shape) != (n,):
                raise ValueError(f"Rays.{name} must be ({n},), one per ray, got {tuple(value.shape)}")

    @staticmethod
    def make(
        origins: torch.Tensor,
        directions: torch.Tensor,
        near: float | torch.Tensor = 0.0,
        far: float | torch.Tensor = math.inf,
        times: float | torch.Tensor | None = None,
    ) -> Rays:
        """Rays from origins and unit directions (N, 3), with near, far (world units) and times
        given as one value for all rays or (N,) each."""
        n = origins.shape[0]

        def per_ray(v: float | torch.Tensor) -> torch.Tensor:
            if torch.is_tensor(v):
                return v
            return torch.full((n,), v, dtype=origins.dtype, device=origins.device)

        return Rays(origins, directions, per_ray(near), per_ray(far), None if times is None else per_ray(times))

    def __len__(self) -> int:
        return self.origins.shape[0]

    def __getitem__(self, index) -> Rays:
        """The rays at `index` (a slice, an index tensor or a boolean mask over the N rays)."""
        return Rays(
            self.origins[index],
            self.directions[index],
            self.near[index],
            self.far[index],
            None if self.times is None else self.times[index],
        )


def field_time(time: float | torch.Tensor) -> float | torch.Tensor:
    """A capture's time in [0, 1] (D-NeRF's `time`) -> the fields' time in [-1, 1]: 2 time - 1."""
    return 2 * time - 1
