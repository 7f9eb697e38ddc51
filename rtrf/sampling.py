"""Where rays are sampled: ray-box intersection and stratified samples with empty-space skipping.

Samples are held as a dense (R, S) layout of slots with a validity mask; the network runs only on
the valid (packed) samples, so skipped space costs nothing but index bookkeeping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch

from .occupancy import OccupancyGrid
from .rays import Rays


def ray_aabb(
    origins: torch.Tensor,
    dirs: torch.Tensor,
    aabb: torch.Tensor,
    near: float | torch.Tensor = 0.0,
    far: float | torch.Tensor = math.inf,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Slab intersection of rays with a box, limited to [near, far] along each ray.

    origins, dirs: (R, 3); aabb: (2, 3); near, far: one value or (R,), world units. Returns
    t_near (R,), t_far (R,) (clamped to [near, far], so rays starting inside the box begin at
    `near`) and hit (R,) bool (t_far > t_near).
    Rays parallel to a face hit when their origin lies in that face's slab (closed), never NaN.
    """
    tiny = 1e-12
    big = 1e30
    parallel = dirs.abs() < tiny
    inv = 1.0 / torch.where(parallel, torch.ones_like(dirs), dirs)
    t0 = (aabb[0] - origins) * inv
    t1 = (aabb[1] - origins) * inv
    # An axis the ray is parallel to constrains nothing if the origin lies in its (closed) slab,
    # and excludes the ray otherwise.
    inside = (origins >= aabb[0]) & (origins <= aabb[1])
    t0 = torch.where(parallel, torch.where(inside, -big, big), t0)
    t1 = torch.where(parallel, torch.full_like(t1, big), t1)
    t_near = torch.minimum(t0, t1).amax(-1)
    t_far = torch.maximum(t0, t1).amin(-1)
    if isinstance(near, torch.Tensor):
        t_near, t_far = torch.maximum(t_near, near), torch.minimum(t_far, far)
    else:
        t_near, t_far = t_near.clamp(min=near), t_far.clamp(max=far)
    hit = t_far > t_near
    return t_near, torch.where(hit, t_far, t_near), hit


@dataclass
class Samples:
    """Packed samples along a batch of R rays.

    ray: (M,) long, the ray of each valid sample; slot: (M,) long, its index along the ray;
    xyz: (M, 3) world positions; delta: (M,) segment lengths, world units; distance: (M,) distance
    along the ray, world units; n_slots: S, the dense width; times: (M,) the time of each sample's
    ray, or None for rays without times.
    """

    ray: torch.Tensor
    slot: torch.Tensor
    xyz: torch.Tensor
    delta: torch.Tensor
    distance: torch.Tensor
    n_slots: int
    times: torch.Tensor | None = None


@dataclass(frozen=True, eq=False)
class Sampler:
    """How rays are sampled: every `step` world units inside the field's box.

    step: sample spacing along a ray, world units (> 0).
    max_samples: cap on the sample slots of one ray (>= 1).
    occupancy: samples in cells it marks empty are dropped; None keeps every sample.
    jitter: each ray gets its own uniform offset in [0, step) (per-ray stratified jitter, for
        training; the reference shares one offset across the batch); otherwise samples sit at slot
        centres (evaluation).
    generator: the CPU random generator of the jitter (None: torch's global one).
    """

    step: float
    max_samples: int = 1024
    occupancy: OccupancyGrid | None = None
    jitter: bool = False
    generator: torch.Generator | None = None

    def __post_init__(self) -> None:
        if not 0 < self.step < math.inf:
            raise ValueError(f"Sampler.step must be a positive finite distance, got {self.step}")
        if self.max_samples < 1:
            raise ValueError(f"Sampler.max_samples must be at least 1, got {self.max_samples}")

    def jittered(self, generator: torch.Generator | None) -> Sampler:
        """This sampler with per-ray jitter drawn from `generator` (training)."""
        return replace(self, jitter=True, generator=generator)

    def sample(self, rays: Rays, aabb: torch.Tensor) -> Samples:
        """Stratified samples of `rays` inside the box aabb (2, 3), empty cells dropped: packed Samples."""
        origins, dirs = rays.origins, rays.directions
        t_near, t_far, hit = ray_aabb(origins, dirs, aabb, rays.near, rays.far)
        span = (t_far - t_near).max() if hit.any() else torch.zeros(())
        n = int(min(self.max_samples, max(1, int(torch.ceil(span / self.step).item()))))
        r = origins.shape[0]
        offset = (
            torch.rand(r, 1, generator=self.generator, device="cpu").to(origins.device)
            if self.jitter
            else torch.full((r, 1), 0.5, device=origins.device)
        )
        t = t_near[:, None] + (torch.arange(n, device=origins.device, dtype=origins.dtype) + offset) * self.step
        valid = (t < t_far[:, None]) & hit[:, None]
        ray, slot = valid.nonzero(as_tuple=True)
        tt = t[ray, slot]
        xyz = origins[ray] + dirs[ray] * tt[:, None]
        if self.occupancy is not None and ray.numel():
            keep = self.occupancy.query(xyz)
            ray, slot, tt, xyz = ray[keep], slot[keep], tt[keep], xyz[keep]
        delta = torch.full_like(tt, self.step)
        times = None if rays.times is None else rays.times[ray]
        return Samples(ray, slot, xyz, delta, tt, n, times)
