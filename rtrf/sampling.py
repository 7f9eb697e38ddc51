"""Where rays are sampled: ray-box intersection, stratified samples with empty-space skipping, samples
behind the box for contracted fields, and early termination behind surfaces.

Samples are held as a dense (R, S) layout of slots with a validity mask; the network runs only on
the valid (packed) samples, so skipped space costs nothing but index bookkeeping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch

from .compositing import transmittance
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

    def subset(self, keep: torch.Tensor) -> Samples:
        """The samples where keep (M,) bool is set."""
        times = None if self.times is None else self.times[keep]
        return Samples(
            self.ray[keep], self.slot[keep], self.xyz[keep], self.delta[keep], self.distance[keep], self.n_slots, times
        )


@dataclass
class Slots:
    """The dense sample layout of R rays: t (R, S) distances along each ray, delta (R, S) the
    length of each sample's segment (world units) and valid (R, S) bool; the slots of a ray are in
    increasing t: those inside the box first, then those behind it."""

    t: torch.Tensor
    delta: torch.Tensor
    valid: torch.Tensor

    @property
    def width(self) -> int:
        """S, the slots per ray."""
        return self.t.shape[1]

    def at(self, rows: torch.Tensor, slot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """t, delta, valid (A, B) of slots `slot` (A, B) long (>= 0) of rays `rows` (A,) long; slots at
        or past S are not valid."""
        at = (rows[:, None], slot.clamp(max=self.width - 1))
        return self.t[at], self.delta[at], self.valid[at] & (slot < self.width)


@dataclass
class BoxSlots:
    """The evenly spaced slots of R rays inside the box, held per ray instead of per slot: slot k of
    ray r lies at t_near[r] + (first[r] + k + offset[r]) step and holds a sample while k < count[r]
    and it lies before t_far[r]; every slot's segment is `step` long.

    t_near, t_far: (R,) where each ray enters and leaves the box, world units; first: (R,) float,
    the slots skipped before the occupied cells' bounding box; offset: (R,) the jitter in [0, 1) of
    a slot (0.5: slot centres); count: (R,) float, the slots laid out (0 for a ray that misses);
    step: world units; width: S, the slots per ray of the dense layout (`dense`).
    """

    t_near: torch.Tensor
    t_far: torch.Tensor
    first: torch.Tensor
    offset: torch.Tensor
    count: torch.Tensor
    step: float
    width: int

    def distance(self, rows: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """(A, B) the distance along rays `rows` (A,) long of slot positions k (A, B) float (a
        fractional k lies between two slots)."""
        return self.t_near[rows, None] + (self.first[rows, None] + k + self.offset[rows, None]) * self.step

    def at(self, rows: torch.Tensor, slot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """t, delta, valid (A, B) of slots `slot` (A, B) long of rays `rows` (A,) long, as `dense`
        lays them out (the same arithmetic, so the same values); slots at or past `width` are not valid."""
        k = slot.to(self.t_near.dtype)
        t = self.distance(rows, k)
        valid = (t < self.t_far[rows, None]) & (k < self.count[rows, None]) & (slot < self.width)
        return t, torch.full_like(t, self.step), valid

    def dense(self) -> Slots:
        """The (R, width) layout of every slot."""
        r = self.t_near.shape[0]
        slot = torch.arange(self.width, device=self.t_near.device).expand(r, self.width)
        return Slots(*self.at(torch.arange(r, device=self.t_near.device), slot))


OUTER_REACH = 1e3
"""Outer samples of a ray without a finite far bound end this many box diagonals away."""


@dataclass(frozen=True, eq=False)
class Sampler:
    """How rays are sampled: every `step` world units inside the field's box, and (for a field over
    contracted space) `outer_samples` more behind the box, evenly spaced in inverse distance.

    step: sample spacing along a ray inside the box, world units (> 0).
    max_samples: cap on the sample slots of one ray inside the box (>= 1).
    occupancy: samples in cells it marks empty are dropped; None keeps every sample.
    outer_samples: slots between where a ray leaves the box (or, for a ray that misses it, its
        point nearest the box) and its far bound (`OUTER_REACH` box diagonals where that is
        infinite), spaced evenly in 1/t, as a contraction spaces them evenly; 0: only the box is
        sampled (a bounded field).
    termination: in training (`sample` with a density function), a sample is dropped when the
        transmittance in front of it, from a no-gradient pass of the field, is below this: the
        space behind a surface costs no gradient pass; 0 keeps every sample.
    jitter: each ray gets its own uniform offset in [0, 1) of a slot (per-ray stratified jitter, for
        training; the reference shares one offset across the batch); otherwise samples sit at slot
        centres (evaluation).
    generator: the CPU random generator of the jitter (None: torch's global one).
    """

    step: float
    max_samples: int = 1024
    occupancy: OccupancyGrid | None = None
    outer_samples: int = 0
    termination: float = 0.0
    jitter: bool = False
    generator: torch.Generator | None = None

    def __post_init__(self) -> None:
        if not 0 < self.step < math.inf:
            raise ValueError(f"Sampler.step must be a positive finite distance, got {self.step}")
        if self.max_samples < 1:
            raise ValueError(f"Sampler.max_samples must be at least 1, got {self.max_samples}")
        if self.outer_samples < 0:
            raise ValueError(f"Sampler.outer_samples must be >= 0, got {self.outer_samples}")
        if not 0 <= self.termination < 1:
            raise ValueError(f"Sampler.termination must be a transmittance in [0, 1), got {self.termination}")

    def jittered(self, generator: torch.Generator | None) -> Sampler:
        """This sampler with per-ray jitter drawn from `generator` (training)."""
        return replace(self, jitter=True, generator=generator)

    def slots(self, rays: Rays, aabb: torch.Tensor) -> Slots:
        """The dense layout of `rays`' samples (before occupancy): `Slots`, those in the box
        (`box_slots`) and, for a contracted field, those behind it."""
        box = self.box_slots(rays, aabb)
        slots = box.dense()
        if self.outer_samples == 0:
            return slots
        hit = box.t_far > box.t_near  # ray_aabb's t_far is t_near for a ray that misses
        return _concat(slots, self._outer(rays, aabb, box.t_far, hit, box.offset[:, None]))

    def box_slots(self, rays: Rays, aabb: torch.Tensor) -> BoxSlots:
        """The slots of `rays` inside the box aabb (2, 3): `BoxSlots`.

        Slot k of a ray sits at t_near + (k + offset) step, t_near where it enters the box; with an
        occupancy grid over the box only the slots across the bounding box of its occupied cells
        are laid out (the same positions, the empty ends left out); at most `max_samples`."""
        origins, dirs = rays.origins, rays.directions
        device, r = origins.device, origins.shape[0]
        t_near, t_far, hit = ray_aabb(origins, dirs, aabb, rays.near, rays.far)
        first, count = torch.zeros_like(t_near), torch.ceil((t_far - t_near) / self.step)
        tight = None if self.occupancy is None else self.occupancy.occupied_box()
        if tight is not None:
            lo, hi, hit_tight = ray_aabb(origins, dirs, tight, rays.near, rays.far)
            hit = hit & hit_tight
            first = torch.floor(((lo - t_near) / self.step).clamp(min=0))
            count = torch.ceil((hi - t_near) / self.step) - first
        count = torch.where(hit, count, 0.0)
        n = int(min(self.max_samples, max(1, int(count.max().item()) if r else 1)))
        offset = (
            torch.rand(r, generator=self.generator, device="cpu").to(device)
            if self.jitter
            else torch.full((r,), 0.5, device=device)
        )
        return BoxSlots(t_near, t_far, first, offset, count, self.step, n)

    def _outer(
        self, rays: Rays, aabb: torch.Tensor, t_exit: torch.Tensor, hit: torch.Tensor, offset: torch.Tensor
    ) -> Slots:
        """`outer_samples` slots per ray from behind the box to its far bound, even in 1/t."""
        origins, dirs = rays.origins, rays.directions
        diagonal = float(torch.linalg.norm(aabb[1] - aabb[0]))
        centre = (aabb[0] + aabb[1]) / 2
        closest = ((centre - origins) * dirs).sum(-1)  # the distance of the ray's point nearest the centre
        start = torch.where(hit, t_exit, torch.maximum(closest, rays.near)).clamp(min=1e-6 * diagonal)
        end = torch.minimum(rays.far, start + OUTER_REACH * diagonal)
        k = torch.arange(self.outer_samples + 1, device=origins.device, dtype=origins.dtype)
        u = k / self.outer_samples  # (K+1,) bin edges in [0, 1]
        inv_start, inv_end = 1 / start[:, None], 1 / end[:, None]
        edges = 1 / (inv_start + (inv_end - inv_start) * u)  # (R, K+1), increasing from start to end
        at = 1 / (inv_start + (inv_end - inv_start) * (k[:-1] + offset) / self.outer_samples)
        valid = (end > start)[:, None].expand_as(at)
        return Slots(at, edges[:, 1:] - edges[:, :-1], valid)

    def sample(self, rays: Rays, aabb: torch.Tensor, density_fn=None) -> Samples:
        """Samples of `rays` for the box aabb (2, 3), empty cells dropped: packed Samples.

        density_fn: (M, 3) world points, (M,) times or None -> sigma (M,) per world unit, called
        without gradients to drop the samples behind `termination`; None keeps them."""
        sl = self.slots(rays, aabb)
        ray, slot = sl.valid.nonzero(as_tuple=True)
        tt = sl.t[ray, slot]
        xyz = rays.origins[ray] + rays.directions[ray] * tt[:, None]
        keep = None
        if self.occupancy is not None and ray.numel():
            keep = self.occupancy.query(xyz)
        delta = sl.delta[ray, slot]
        times = None if rays.times is None else rays.times[ray]
        s = Samples(ray, slot, xyz, delta, tt, sl.t.shape[1], times)
        if keep is not None:
            s = s.subset(keep)
        if density_fn is not None and self.termination > 0 and s.ray.numel():
            s = s.subset(self._visible(s, density_fn, len(rays)))
        return s

    @torch.no_grad()
    def _visible(self, s: Samples, density_fn, n_rays: int) -> torch.Tensor:
        """(M,) bool: the samples whose transmittance in front is at least `termination`."""
        sigma = torch.zeros(n_rays, s.n_slots, device=s.xyz.device)
        sigma[s.ray, s.slot] = density_fn(s.xyz, s.times).float()
        delta = torch.zeros_like(sigma)
        delta[s.ray, s.slot] = s.delta
        return transmittance(sigma, delta)[s.ray, s.slot] >= self.termination


def _concat(a: Slots, b: Slots) -> Slots:
    return Slots(torch.cat([a.t, b.t], 1), torch.cat([a.delta, b.delta], 1), torch.cat([a.valid, b.valid], 1))
