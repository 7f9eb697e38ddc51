"""Volume rendering of Rays through a Field: compositing, training and evaluation renderers.

The renderers see a field only through the `rtrf.fields.Field` protocol (`query` at every sample,
`color` where the weight counts) and take their samples from a `rtrf.sampling.Sampler`; the times
of the rays (if any) reach the field with every sample. Compositing is in float32 and telescoping,
so the weights of a ray sum to at most 1 by construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from .compositing import SIGMA_MAX, composite_weights  # noqa: F401 - SIGMA_MAX re-exported
from .fields import Field
from .occupancy import OccupancyGrid
from .rays import Rays
from .sampling import BoxSlots, Sampler, Samples, Slots

COLOR_THRESHOLD = 1e-4
"""Colour is evaluated only at samples whose weight exceeds this (the reference's rule; the weights
are detached for the selection only)."""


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


def _weighed_samples(
    field: Field, rays: Rays, sampler: Sampler, progress: float | None
) -> tuple[Samples, torch.Tensor, torch.Tensor, torch.Tensor] | None:
    """The sampler's samples, the field at them and their volume-rendering weights: (packed Samples,
    features (M, feature_dim), weights (R, S), segment lengths delta (R, S), 0 at empty slots), or
    None when no ray has a sample."""
    s = sampler.sample(rays, field.aabb, lambda x, t: field.query(x, t, progress=progress)[0])
    if s.ray.numel() == 0:
        return None
    r = len(rays)
    sigma, feats = field.query(s.xyz, s.times, progress=progress)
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
    return 2 * (weights * (t * w_before - wt_before)).sum(-1) + (weights**2 * delta).sum(-1) / 3


def render_rays(
    field: Field,
    background: nn.Module,
    rays: Rays,
    sampler: Sampler,
    progress: float | None = None,
    background_rgb: torch.Tensor | None = None,
    distortion: bool = False,
) -> RenderOutput:
    """Render R rays through `field` over `background` (directions (R, 3) -> RGB (R, 3)), with
    gradients.

    progress: training progress for the field's curriculum (None: evaluation); background_rgb:
    (R, 3) colours that replace `background(directions)`; distortion: also each ray's
    `distortion_loss` (world units). Colour is evaluated only where the weight exceeds COLOR_THRESHOLD.
    """
    r = len(rays)
    dirs = rays.directions
    marched = _weighed_samples(field, rays, sampler, progress)
    bg = background(dirs) if background_rgb is None else background_rgb
    if marched is None:
        zeros = rays.origins.new_zeros(r)
        return RenderOutput(bg, zeros, zeros, 0, distortion=zeros if distortion else None)
    s, feats, weights, delta = marched
    w = weights[s.ray, s.slot]
    use = w.detach() > COLOR_THRESHOLD
    rgb_s = torch.zeros(s.ray.shape[0], 3, device=dirs.device, dtype=torch.float32)
    if bool(use.any()):
        rgb_s = rgb_s.index_put(
            (use.nonzero(as_tuple=True)[0],), field.color(feats[use], dirs, rays.times, s.ray[use]).float()
        )
    acc = weights.sum(-1)
    rgb = torch.zeros(r, 3, device=dirs.device).index_add(0, s.ray, w[:, None] * rgb_s)
    t_dense = scatter_dense(s.distance, s, r)
    depth = (weights * t_dense).sum(-1)
    rgb = rgb + (1 - acc)[:, None] * bg
    dist = distortion_loss(weights, t_dense, delta) if distortion else None
    return RenderOutput(rgb, depth, acc, int(s.ray.numel()), distortion=dist)


def ray_weights(
    field: Field, rays: Rays, sampler: Sampler, progress: float | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The termination weights of R rays, sampled as `render_rays` samples them, without colour.

    Returns weights, t, delta (R, S): the volume-rendering weight of each sample slot, its distance
    along the ray and its segment length (world units; 0 at slots that hold no sample)."""
    r = len(rays)
    marched = _weighed_samples(field, rays, sampler, progress)
    if marched is None:
        zeros = rays.origins.new_zeros(r, 1)
        return zeros, zeros, zeros
    s, _, weights, delta = marched
    return weights, scatter_dense(s.distance, s, r), delta


MARCH_BLOCK = 8
"""Sample slots `render_marching` marches at a time."""


@dataclass(frozen=True)
class MarchPlan:
    """What lets `render_marching` skip empty space in blocks of MARCH_BLOCK slots: `near`, the
    sampler's occupancy grid dilated so that a block whose middle falls in one of its empty cells
    holds no slot in an occupied cell; None where the slots cannot be judged so (no occupancy grid,
    or one over contracted space, whose outer slots are not evenly spaced)."""

    near: OccupancyGrid | None

    @staticmethod
    def of(sampler: Sampler, rays: Rays) -> MarchPlan:
        """The plan for `rays` (R) sampled by `sampler`: the slots of a block lie within
        (MARCH_BLOCK - 1) / 2 steps of its middle along the ray, so within that many steps times
        the largest direction component of it per axis; the grid is dilated by that many cells."""
        occ = sampler.occupancy
        if occ is None or occ.contracted or sampler.outer_samples > 0 or len(rays) == 0:
            return MarchPlan(None)
        reach = (MARCH_BLOCK - 1) / 2 * sampler.step * float(rays.directions.abs().max())
        return MarchPlan(occ.dilated(math.ceil(reach / float(occ.cell_size().min()))))


def _march_blocks(plan: MarchPlan, sl: Slots | BoxSlots, rays: Rays) -> torch.Tensor:
    """(R, G) long: for each ray, in increasing order and then -1, the blocks of its slots worth
    marching (block g holds slots g MARCH_BLOCK .. g MARCH_BLOCK + MARCH_BLOCK - 1): those with a
    valid slot and, with a plan's `near` grid (whose sampler lays its slots out as `BoxSlots`), a
    middle in an occupied cell of it. A block left out holds no slot the occupancy grid keeps:
    leaving it out changes nothing but the work."""
    r, n = len(rays), sl.width
    n_blocks = -(-n // MARCH_BLOCK)
    device = rays.origins.device
    rows, start = torch.arange(r, device=device), torch.arange(n_blocks, device=device) * MARCH_BLOCK
    if isinstance(sl, BoxSlots):  # the slots of a ray are valid up to its last one: test each block's first
        flags = sl.at(rows, start.expand(r, n_blocks))[2]  # (R, G)
    else:
        padded = torch.nn.functional.pad(sl.valid, (0, n_blocks * MARCH_BLOCK - n))
        flags = padded.reshape(r, n_blocks, MARCH_BLOCK).any(-1)  # (R, G)
    if plan.near is not None and r > 0:
        mid = sl.distance(rows, (start + (MARCH_BLOCK - 1) / 2).expand(r, n_blocks))  # (R, G)
        pts = rays.origins[:, None] + rays.directions[:, None] * mid[..., None]
        flags &= plan.near.lookup(pts.reshape(-1, 3)).reshape(r, n_blocks)
    blocks = torch.full((r, int(flags.sum(-1).max()) if r else 0), -1, dtype=torch.long, device=device)
    ray, block = flags.nonzero(as_tuple=True)  # row-major: each ray's blocks in increasing order
    blocks[ray, (torch.cumsum(flags, -1) - 1)[ray, block]] = block
    return blocks


@torch.no_grad()
def render_marching(
    field: Field,
    background: nn.Module,
    rays: Rays,
    sampler: Sampler,
    stop_transmittance: float = 1e-3,
    plan: MarchPlan | None = None,
) -> RenderOutput:
    """Evaluation rendering with early ray termination (no gradients, no curriculum).

    Marches each ray front to back MARCH_BLOCK sample slots at a time, only through the blocks
    `plan` (`MarchPlan.of(sampler, rays)` when None) cannot rule out, at slot centres (the sampler
    must not jitter), and drops a ray once its transmittance falls below `stop_transmittance`:
    empty space and the samples behind an opaque surface are never evaluated. Up to that
    truncation (at most `stop_transmittance` of the ray's colour), the result equals `render_rays`.
    """
    if sampler.jitter:
        raise ValueError("render_marching samples slot centres: give it a sampler without jitter")
    origins, dirs = rays.origins, rays.directions
    r = len(rays)
    device = origins.device
    sl = sampler.box_slots(rays, field.aabb) if sampler.outer_samples == 0 else sampler.slots(rays, field.aabb)
    blocks = _march_blocks(MarchPlan.of(sampler, rays) if plan is None else plan, sl, rays)
    in_block = torch.arange(MARCH_BLOCK, device=device)
    trans = torch.ones(r, device=device)
    rgb = torch.zeros(r, 3, device=device)
    depth = torch.zeros(r, device=device)
    median = torch.zeros(r, device=device)
    n_evaluated = 0
    coloured = []  # (features, ray, weight) of the samples whose weight counts, coloured after the march
    for j in range(blocks.shape[1]):
        alive = ((blocks[:, j] >= 0) & (trans > stop_transmittance)).nonzero(as_tuple=True)[0]
        if alive.numel() == 0:
            break
        slot = blocks[alive, j, None] * MARCH_BLOCK + in_block  # (A, B)
        t, delta, valid = sl.at(alive, slot)
        pts = origins[alive, None] + dirs[alive, None] * t[..., None]  # (A, B, 3)
        if sampler.occupancy is not None:
            valid &= sampler.occupancy.query(pts.reshape(-1, 3)).reshape(valid.shape)
        if not bool(valid.any()):
            continue
        a_idx, b_idx = valid.nonzero(as_tuple=True)
        ray_of = alive[a_idx]  # (M,) the ray of each sample
        times = None if rays.times is None else rays.times[ray_of]
        sigma_s, feats = field.query(pts[a_idx, b_idx], times)
        n_evaluated += int(a_idx.numel())
        sigma = torch.zeros(valid.shape, device=device)
        sigma[a_idx, b_idx] = sigma_s.float()
        w = composite_weights(sigma, torch.where(valid, delta, 0.0)) * trans[alive, None]  # (A, B)
        ws = w[a_idx, b_idx]
        use = ws > COLOR_THRESHOLD
        coloured.append((feats[use], ray_of[use], ws[use]))
        depth.index_add_(0, alive, (w * t).sum(-1))
        after = trans[alive, None] - torch.cumsum(w, -1)  # transmittance behind each sample
        halved = after <= 0.5
        crossing = halved.any(-1) & (trans[alive] > 0.5)
        median[alive[crossing]] = t[crossing, halved[crossing].float().argmax(-1)]
        trans[alive] = (trans[alive] - w.sum(-1)).clamp(min=0.0)
    if coloured:
        feats, ray_of, ws = (torch.cat(parts) for parts in zip(*coloured))
        rgb.index_add_(0, ray_of, ws[:, None] * field.color(feats, dirs, rays.times, ray_of).float())
    acc = 1 - trans
    rgb = rgb + trans[:, None] * background(dirs)
    return RenderOutput(rgb, depth, acc, n_evaluated, median)


@torch.no_grad()
def render_chunked(
    field: Field, background: nn.Module, rays: Rays, sampler: Sampler, chunk: int = 16384
) -> RenderOutput:
    """Evaluation rendering of many rays in memory-bounded chunks of `chunk` rays (`render_marching`)."""
    plan = MarchPlan.of(sampler, rays)
    outs = [
        render_marching(field, background, rays[i : i + chunk], sampler, plan=plan) for i in range(0, len(rays), chunk)
    ]
    return RenderOutput(
        torch.cat([o.rgb for o in outs]),
        torch.cat([o.depth for o in outs]),
        torch.cat([o.acc for o in outs]),
        sum(o.n_samples for o in outs),
        torch.cat([o.median for o in outs]),
    )


@torch.no_grad()
def render_segment(field: Field, rays: Rays, n_samples: int = 32) -> torch.Tensor:
    """Colour seen along short rays over [near, far] (finite), no background: rgb (R, 3) in [0, 1].

    Each ray gets `n_samples` evenly spaced samples at the centres of equal segments of its
    [near, far]. The composite is normalised by the ray's opacity (a ray that sees nothing returns
    the colour at its last sample), so surface colours are not darkened by the missing background.
    """
    r = len(rays)
    delta = (rays.far - rays.near) / n_samples  # (R,)
    slots = torch.arange(n_samples, device=rays.origins.device, dtype=rays.origins.dtype) + 0.5
    t = rays.near[:, None] + slots[None, :] * delta[:, None]  # (R, S)
    xyz = (rays.origins[:, None] + rays.directions[:, None] * t[..., None]).reshape(-1, 3)
    times = None if rays.times is None else rays.times[:, None].expand(r, n_samples).reshape(-1)
    sigma, feats = field.query(xyz, times)
    ray = torch.arange(r, device=xyz.device).repeat_interleave(n_samples)
    rgb = field.color(feats, rays.directions, rays.times, ray).float().reshape(r, n_samples, 3)
    weights = composite_weights(sigma.reshape(r, n_samples), delta[:, None].expand(r, n_samples))
    acc = weights.sum(-1, keepdim=True)
    out = (weights[..., None] * rgb).sum(1)
    return torch.where(acc > 1e-6, out / acc.clamp(min=1e-6), rgb[:, -1])
