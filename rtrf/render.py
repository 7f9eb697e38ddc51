"""Ray-box intersection, stratified sampling with empty-space skipping, and compositing.

Samples are held as a dense (R, S) layout with a validity mask; the network runs only on the
valid (packed) samples, so skipped space costs nothing but index bookkeeping. Compositing is in
float32 and telescoping, so the weights of a ray sum to at most 1 by construction.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .occupancy import OccupancyGrid

SIGMA_MAX = 1e10
"""Densities are clamped to this (per world unit) before compositing; +inf becomes it."""


def ray_aabb(origins: torch.Tensor, dirs: torch.Tensor, aabb: torch.Tensor,
             near: float | torch.Tensor = 0.0,
             far: float | torch.Tensor = math.inf) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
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
    xyz: (M, 3) world positions; delta: (M,) segment lengths, world units; t: (M,) distance;
    n_slots: S, the dense width.
    """

    ray: torch.Tensor
    slot: torch.Tensor
    xyz: torch.Tensor
    delta: torch.Tensor
    t: torch.Tensor
    n_slots: int


def sample_rays(origins: torch.Tensor, dirs: torch.Tensor, aabb: torch.Tensor, step: float,
                occupancy: OccupancyGrid | None = None, jitter: bool = False,
                generator: torch.Generator | None = None, max_samples: int = 1024,
                near: float | torch.Tensor = 0.0, far: float | torch.Tensor = math.inf) -> Samples:
    """Stratified samples every `step` world units inside the box, empty cells dropped.

    With `jitter`, each ray gets its own uniform offset in [0, step) (per-ray stratified
    jitter; the reference shares one offset across the batch). Returns packed Samples.
    """
    t_near, t_far, hit = ray_aabb(origins, dirs, aabb, near, far)
    span = (t_far - t_near).max() if hit.any() else torch.zeros(())
    n = int(min(max_samples, max(1, int(torch.ceil(span / step).item()))))
    r = origins.shape[0]
    offset = (torch.rand(r, 1, generator=generator, device="cpu").to(origins.device)
              if jitter else torch.full((r, 1), 0.5, device=origins.device))
    t = t_near[:, None] + (torch.arange(n, device=origins.device, dtype=origins.dtype) + offset) * step
    valid = (t < t_far[:, None]) & hit[:, None]
    ray, slot = valid.nonzero(as_tuple=True)
    tt = t[ray, slot]
    xyz = origins[ray] + dirs[ray] * tt[:, None]
    if occupancy is not None and ray.numel():
        keep = occupancy.query(xyz)
        ray, slot, tt, xyz = ray[keep], slot[keep], tt[keep], xyz[keep]
    delta = torch.full_like(tt, step)
    return Samples(ray, slot, xyz, delta, tt, n)


def composite_weights(sigma: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """Volume-rendering weights from densities and segment lengths along rays.

    sigma, delta: (R, S), sigma per world unit (>= 0, +inf allowed), delta world units (>= 0).
    Returns weights (R, S), float32: w_i = T_i - T_{i+1} with T_i = exp(-sum_{j<i} sigma_j delta_j).
    The weights are non-negative and sum to 1 - T_S <= 1; gradients stay finite.
    """
    sigma = torch.nan_to_num(sigma.float(), nan=0.0, posinf=SIGMA_MAX).clamp(0.0, SIGMA_MAX)
    tau = sigma * delta.float().clamp(min=0.0)
    cum = torch.cumsum(tau, dim=-1)
    trans = torch.exp(-torch.cat([torch.zeros_like(cum[:, :1]), cum], -1))  # (R, S+1)
    return (trans[:, :-1] - trans[:, 1:]).clamp(min=0.0)


def scatter_dense(values: torch.Tensor, samples: Samples, n_rays: int) -> torch.Tensor:
    """Packed per-sample values (M, ...) -> dense (R, S, ...) with zeros at empty slots."""
    out = values.new_zeros((n_rays, samples.n_slots) + tuple(values.shape[1:]))
    out[samples.ray, samples.slot] = values
    return out


@dataclass
class RenderOutput:
    """Per-ray results: rgb (R, 3), depth (R,) expected distance (0 where empty; divide by acc for the surface distance), acc (R,) opacity,
    n_samples: valid samples evaluated by the network; median (R,): with evaluation rendering, the
    distance of the sample at which the ray's opacity reaches 1/2 (0 where it never does), else None;
    distortion (R,): `distortion_loss` of each ray when `render_rays` is asked for it, else None."""

    rgb: torch.Tensor
    depth: torch.Tensor
    acc: torch.Tensor
    n_samples: int
    median: torch.Tensor | None = None
    distortion: torch.Tensor | None = None


def _weighed_samples(field, origins: torch.Tensor, dirs: torch.Tensor, step: float,
                     occupancy: OccupancyGrid | None, progress: float | None, jitter: bool,
                     generator: torch.Generator | None, max_samples: int, near, far
                     ) -> tuple[Samples, torch.Tensor, torch.Tensor, torch.Tensor] | None:
    """`sample_rays`, the field at the samples and their volume-rendering weights: (packed Samples,
    features (M, feature_dim), weights (R, S), segment lengths delta (R, S), 0 at empty slots), or
    None when no ray has a sample."""
    s = sample_rays(origins, dirs, field.aabb, step, occupancy, jitter, generator, max_samples, near, far)
    if s.ray.numel() == 0:
        return None
    r = origins.shape[0]
    sigma, feats = field.query(s.xyz, progress)
    delta = scatter_dense(s.delta, s, r)
    return s, feats, composite_weights(scatter_dense(sigma, s, r), delta), delta


def distortion_loss(weights: torch.Tensor, t: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """Mip-NeRF 360's distortion loss of R rays: (R,) sum_ij w_i w_j |t_i - t_j| + 1/3 sum_i w_i^2 delta_i.

    weights, t, delta: (R, S) volume-rendering weights, sample distances and segment lengths, the
    slots of each ray in increasing t (slots without a sample hold weight 0). Small when a ray's
    weight gathers in one short interval, large when it spreads along the ray as fog does; in the
    units of t. The double sum in O(S): sum_i w_i (t_i W_i - T_i) twice, W_i and T_i the sums of
    w_j and w_j t_j over the slots before i.
    """
    w_before = torch.cumsum(weights, -1) - weights
    wt_before = torch.cumsum(weights * t, -1) - weights * t
    return 2 * (weights * (t * w_before - wt_before)).sum(-1) + (weights ** 2 * delta).sum(-1) / 3


def render_rays(field, background, origins: torch.Tensor, dirs: torch.Tensor, step: float,
                occupancy: OccupancyGrid | None = None, progress: float | None = None,
                jitter: bool = False, generator: torch.Generator | None = None,
                color_threshold: float = 1e-4, max_samples: int = 1024, near: float | torch.Tensor = 0.0,
                far: float | torch.Tensor = math.inf, background_rgb: torch.Tensor | None = None,
                distortion: bool = False) -> RenderOutput:
    """Render R rays through `field` (RTRFField-like) over `background`; near, far: one value or (R,);
    background_rgb: (R, 3) colours that replace `background(dirs)`; distortion: also each ray's
    `distortion_loss` (world units).

    Colour is evaluated only at samples whose weight exceeds `color_threshold` (the reference's
    rule; weights are detached for the selection only).
    """
    r = origins.shape[0]
    marched = _weighed_samples(field, origins, dirs, step, occupancy, progress, jitter, generator, max_samples,
                               near, far)
    bg = background(dirs) if background_rgb is None else background_rgb
    if marched is None:
        zeros = origins.new_zeros(r)
        return RenderOutput(bg, zeros, zeros, 0, distortion=zeros if distortion else None)
    s, feats, weights, delta = marched
    w = weights[s.ray, s.slot]
    use = w.detach() > color_threshold
    rgb_s = torch.zeros(s.ray.shape[0], 3, device=origins.device, dtype=torch.float32)
    if bool(use.any()):
        rgb_s = rgb_s.index_put((use.nonzero(as_tuple=True)[0],),
                                field.color(feats[use], dirs[s.ray[use]]).float())
    acc = weights.sum(-1)
    rgb = torch.zeros(r, 3, device=origins.device).index_add(0, s.ray, w[:, None] * rgb_s)
    t_dense = scatter_dense(s.t, s, r)
    depth = (weights * t_dense).sum(-1)
    rgb = rgb + (1 - acc)[:, None] * bg
    dist = distortion_loss(weights, t_dense, delta) if distortion else None
    return RenderOutput(rgb, depth, acc, int(s.ray.numel()), distortion=dist)


def ray_weights(field, origins: torch.Tensor, dirs: torch.Tensor, step: float,
                occupancy: OccupancyGrid | None = None, progress: float | None = None, jitter: bool = False,
                generator: torch.Generator | None = None, max_samples: int = 1024,
                near: float | torch.Tensor = 0.0, far: float | torch.Tensor = math.inf
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The termination weights of R rays, sampled as `render_rays` samples them, without colour.

    Returns weights, t, delta (R, S): the volume-rendering weight of each sample slot, its distance
    along the ray and its segment length (world units; 0 at slots that hold no sample)."""
    r = origins.shape[0]
    marched = _weighed_samples(field, origins, dirs, step, occupancy, progress, jitter, generator, max_samples,
                               near, far)
    if marched is None:
        zeros = origins.new_zeros(r, 1)
        return zeros, zeros, zeros
    s, _, weights, delta = marched
    return weights, scatter_dense(s.t, s, r), delta


@torch.no_grad()
def render_marching(field, background, origins: torch.Tensor, dirs: torch.Tensor, step: float,
                    occupancy: OccupancyGrid | None = None, block: int = 16, stop_transmittance: float = 1e-3,
                    color_threshold: float = 1e-4, max_samples: int = 1024, near: float = 0.0,
                    far: float = math.inf) -> RenderOutput:
    """Evaluation rendering with early ray termination (no gradients).

    Marches `block` sample slots at a time and drops a ray once its transmittance falls below
    `stop_transmittance`: the samples behind an opaque surface are never evaluated. Up to that
    truncation (at most `stop_transmittance` of the ray's colour), the result equals `render_rays`.
    """
    r = origins.shape[0]
    device = origins.device
    t_near, t_far, hit = ray_aabb(origins, dirs, field.aabb, near, far)
    span = float((t_far - t_near).max()) if bool(hit.any()) else 0.0
    n = int(min(max_samples, max(1, math.ceil(span / step))))
    trans = torch.ones(r, device=device)
    rgb = torch.zeros(r, 3, device=device)
    depth = torch.zeros(r, device=device)
    median = torch.zeros(r, device=device)
    n_evaluated = 0
    for s0 in range(0, n, block):
        alive = (hit & (trans > stop_transmittance)).nonzero(as_tuple=True)[0]
        if alive.numel() == 0:
            break
        slots = torch.arange(s0, min(s0 + block, n), device=device, dtype=origins.dtype) + 0.5
        t = t_near[alive, None] + slots * step                                   # (A, B)
        valid = t < t_far[alive, None]
        pts = origins[alive, None] + dirs[alive, None] * t[..., None]            # (A, B, 3)
        if occupancy is not None:
            valid &= occupancy.query(pts.reshape(-1, 3)).reshape(valid.shape)
        if not bool(valid.any()):
            continue
        a_idx, b_idx = valid.nonzero(as_tuple=True)
        sigma_s, feats = field.query(pts[a_idx, b_idx], None)
        n_evaluated += int(a_idx.numel())
        sigma = torch.zeros(valid.shape, device=device)
        sigma[a_idx, b_idx] = sigma_s.float()
        w = composite_weights(sigma, torch.full_like(sigma, step)) * trans[alive, None]   # (A, B)
        ws = w[a_idx, b_idx]
        use = ws > color_threshold
        if bool(use.any()):
            c = field.color(feats[use], dirs[alive[a_idx[use]]]).float()
            rgb.index_add_(0, alive[a_idx[use]], ws[use, None] * c)
        depth.index_add_(0, alive, (w * t).sum(-1))
        after = trans[alive, None] - torch.cumsum(w, -1)                        # transmittance behind each sample
        halved = after <= 0.5
        crossing = halved.any(-1) & (trans[alive] > 0.5)
        median[alive[crossing]] = t[crossing, halved[crossing].float().argmax(-1)]
        trans[alive] = (trans[alive] - w.sum(-1)).clamp(min=0.0)
    acc = 1 - trans
    rgb = rgb + trans[:, None] * background(dirs)
    return RenderOutput(rgb, depth, acc, n_evaluated, median)


@torch.no_grad()
def render_chunked(field, background, origins: torch.Tensor, dirs: torch.Tensor, step: float,
                   occupancy: OccupancyGrid | None = None, chunk: int = 16384, near: float = 0.0,
                   max_samples: int = 1024, far: float = math.inf) -> RenderOutput:
    """Evaluation rendering of many rays in memory-bounded chunks (early termination, no gradients)."""
    outs = [render_marching(field, background, origins[i:i + chunk], dirs[i:i + chunk], step, occupancy,
                            max_samples=max_samples, near=near, far=far) for i in range(0, origins.shape[0], chunk)]
    return RenderOutput(torch.cat([o.rgb for o in outs]), torch.cat([o.depth for o in outs]),
                        torch.cat([o.acc for o in outs]), sum(o.n_samples for o in outs),
                        torch.cat([o.median for o in outs]))


@torch.no_grad()
def render_segment(field, origins: torch.Tensor, dirs: torch.Tensor, near: float, far: float,
                   n_samples: int = 32) -> torch.Tensor:
    """Colour seen along short rays over t in [near, far], no background: rgb (R, 3) in [0, 1].

    The composite is normalised by the ray's opacity (a ray that sees nothing returns the colour
    at its last sample), so surface colours are not darkened by the missing background.
    """
    r = origins.shape[0]
    delta = (far - near) / n_samples
    t = near + (torch.arange(n_samples, device=origins.device, dtype=origins.dtype) + 0.5) * delta
    xyz = (origins[:, None] + dirs[:, None] * t[None, :, None]).reshape(-1, 3)
    sigma, feats = field.query(xyz, None)
    d = dirs[:, None].expand(r, n_samples, 3).reshape(-1, 3)
    rgb = field.color(feats, d).float().reshape(r, n_samples, 3)
    weights = composite_weights(sigma.reshape(r, n_samples), torch.full((r, n_samples), delta, device=origins.device))
    acc = weights.sum(-1, keepdim=True)
    out = (weights[..., None] * rgb).sum(1)
    return torch.where(acc > 1e-6, out / acc.clamp(min=1e-6), rgb[:, -1])
