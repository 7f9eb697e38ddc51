"""Evaluation rendering with early ray termination agrees with the training renderer, and the
default sampling path (occupancy, early termination) with dense sampling."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from rtrf.background import ConstantBackground
from rtrf.fields import Field, FieldConfig
from rtrf.model import SceneModel
from rtrf.occupancy import OccupancyGrid
from rtrf.rays import Rays
from rtrf.render import render_chunked, render_rays
from rtrf.sampling import Sampler
from rtrf.trainer import TrainConfig

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _model(shift: float) -> SceneModel:
    torch.manual_seed(0)
    cfg = FieldConfig(channels=4, mlp_width=16, color_width=16, density_shift=shift)
    return SceneModel(cfg, torch.tensor([[-1.0] * 3, [1.0] * 3]), [32, 32, 32], "learned", [8, 8, 8], max_samples=256)


@pytest.mark.parametrize("shift", [-10.0, 0.0, 4.0])
def test_marching_matches_dense_rendering(shift):
    """Foggy, medium and opaque fields: colour and opacity of the marching renderer equal the dense
    renderer's up to the early-termination truncation (transmittance 1e-3), and opaque fields
    evaluate fewer samples."""
    model = _model(shift)
    g = torch.Generator().manual_seed(1)
    o = torch.randn(300, 3, generator=g) * 0.2 + torch.tensor([0.0, 0.0, 3.0])
    d = torch.nn.functional.normalize(torch.randn(300, 3, generator=g) * 0.3 + torch.tensor([0.0, 0.0, -1.0]), dim=-1)
    with torch.no_grad():
        dense = render_rays(model.field, model.background, Rays.make(o, d), model.sampler)
    march = render_chunked(model.field, model.background, Rays.make(o, d), model.sampler, chunk=128)
    # the marching renderer stops below transmittance 1e-3: the opacity and the colour (<= 1) behind it
    # are lost, at most 1e-3 each; 2e-3 adds float32 rounding of the two renderers' sums
    assert torch.allclose(march.rgb, dense.rgb, atol=2e-3)
    assert torch.allclose(march.acc, dense.acc, atol=2e-3)
    assert march.n_samples <= dense.n_samples
    if shift > 0:
        assert march.n_samples < 0.7 * dense.n_samples  # a requirement: early termination saves work


@pytest.mark.parametrize("shift", [0.0, 4.0])
def test_median_depth_is_where_the_opacity_reaches_one_half(shift):
    """The marching renderer's median depth is the distance of the first sample behind which the
    dense renderer's transmittance is at most 1/2, and 0 on rays whose opacity stays below 1/2."""
    from rtrf.render import ray_weights

    model = _model(shift)
    g = torch.Generator().manual_seed(2)
    o = torch.randn(300, 3, generator=g) * 0.2 + torch.tensor([0.0, 0.0, 3.0])
    d = torch.nn.functional.normalize(torch.randn(300, 3, generator=g) * 0.3 + torch.tensor([0.0, 0.0, -1.0]), dim=-1)
    with torch.no_grad():
        w, t, _ = ray_weights(model.field, Rays.make(o, d), model.sampler)
    march = render_chunked(model.field, model.background, Rays.make(o, d), model.sampler, chunk=128)
    cum = torch.cumsum(w, -1)
    reached = cum[:, -1] >= 0.5
    expected = torch.where(reached, t.gather(1, (cum >= 0.5).float().argmax(-1, keepdim=True))[:, 0], 0.0)
    close = (march.median - expected).abs() <= model.step * 1.01  # a crossing at exactly 1/2 may fall either side
    assert reached.any() and bool(close.all())
    # the same sample's distance t ~ 3 (float32 ulp 2.4e-7) in both: 1e-4 on 95 % of the rays, the rest
    # where the two renderers' float32 cumsums straddle 1/2; 0.49 keeps 0.01 away from that crossing
    assert float((march.median - expected).abs().le(1e-4).float().mean()) > 0.95
    assert bool((march.median[~reached & (march.acc < 0.49)] == 0).all())


def test_distortion_loss_is_the_double_sum_and_lowest_for_a_surface():
    """distortion_loss equals its O(S^2) definition on random sorted rays (empty slots, weight 0,
    anywhere), is lowest when the opacity gathers in one slot, and grows as the same opacity spreads
    along the ray (fog); `render_rays` gives it per ray only when asked, with a gradient."""
    from rtrf.render import distortion_loss

    g = torch.Generator().manual_seed(0)
    w = torch.rand(6, 9, generator=g) * (torch.rand(6, 9, generator=g) > 0.3)
    t = torch.sort(torch.rand(6, 9, generator=g) * 4, -1)[0]
    delta = torch.rand(6, 9, generator=g) * 0.1
    pairs = (w[:, :, None] * w[:, None, :] * (t[:, :, None] - t[:, None, :]).abs()).sum((1, 2))
    # assert_close's float32 defaults (rtol 1.3e-6, atol 1e-5): the O(S) prefix sums over 9 slots and the
    # 81-term double sum round by ~sqrt(81) x 6e-8 of totals of ~10 (5e-6), inside the defaults
    torch.testing.assert_close(distortion_loss(w, t, delta), pairs + (w**2 * delta).sum(-1) / 3)

    t = (torch.arange(100) * 0.02 + 0.01)[None]
    delta = torch.full_like(t, 0.02)
    surface, fog_near, fog_wide = torch.zeros(1, 100), torch.zeros(1, 100), torch.zeros(1, 100)
    surface[0, 50] = 0.9
    fog_near[0, 45:55] = 0.09
    fog_wide[0, ::10] = 0.09
    losses = [float(distortion_loss(x, t, delta)) for x in (surface, fog_near, fog_wide)]
    assert losses[0] < losses[1] < losses[2]

    model = _model(0.0)
    o = torch.tensor([[0.0, 0.0, 3.0]] * 4)
    d = torch.nn.functional.normalize(
        torch.tensor([[0.1, 0.0, -1.0], [0.0, 0.1, -1.0], [0.0, 0.0, -1.0], [-0.1, 0.0, -1.0]]), dim=-1
    )
    sampler = Sampler(model.step, occupancy=model.occupancy)
    assert render_rays(model.field, model.background, Rays.make(o, d), sampler).distortion is None
    out = render_rays(model.field, model.background, Rays.make(o, d), sampler, distortion=True)
    assert out.distortion.shape == (4,) and bool((out.distortion > 0).all())
    out.distortion.sum().backward()
    assert any(p.grad is not None and bool(p.grad.abs().sum() > 0) for p in model.field.parameters())


class _Sphere(Field):
    """A known field: an opaque ball (sigma 1e3 per world unit) of radius 0.5 about the origin in the
    box [-1, 1]^3, empty elsewhere, its colour a smooth function of position (the features are the
    point itself)."""

    def __init__(self) -> None:
        super().__init__(FieldConfig(), torch.tensor([[-1.0] * 3, [1.0] * 3]))
        self.grid = None

    def query(self, x, t=None, *, progress=None):
        return torch.where(x.norm(dim=-1) < 0.5, 1e3, 0.0), x

    def color(self, features, d, t=None, ray=None):
        return torch.sigmoid(3 * features + (d if ray is None else d[ray]))


def _rays_at_the_ball(n: int, seed: int) -> Rays:
    g = torch.Generator().manual_seed(seed)
    target = (torch.rand(n, 3, generator=g) * 2 - 1) * 0.6
    o = torch.tensor([0.3, -0.2, 3.0]).expand(n, 3)
    return Rays.make(o, torch.nn.functional.normalize(target - o, dim=-1))


def test_the_sampler_agrees_with_dense_sampling_where_the_field_is_opaque():
    """The default sampling path (an occupancy grid updated from the field, training's early
    termination at `TrainConfig().termination`, the marching renderer's at 1e-3) against every
    sample of the same step, on the known ball: where a ray sees the ball (opacity > 0.999) the
    marched colours agree within 1e-3 and the trained ones within the training termination (a
    terminated ray's truncated colour is at most its transmittance times a colour difference <= 1),
    and the default path evaluates far fewer samples."""
    field, background = _Sphere(), ConstantBackground((1.0, 1.0, 1.0))
    rays = _rays_at_the_ball(400, seed=5)
    dense_sampler = Sampler(0.01)
    occupancy = OccupancyGrid(field.aabb, [32, 32, 32])
    occupancy.update(field.density, 0.01, 1e-3, generator=torch.Generator().manual_seed(0))
    fast = Sampler(0.01, occupancy=occupancy)
    with torch.no_grad():
        dense = render_rays(field, background, rays, dense_sampler)
        trained = render_rays(field, background, rays, replace(fast, termination=TrainConfig().termination))
    marched = render_chunked(field, background, rays, fast, chunk=128)
    opaque = dense.acc > 0.999
    assert int(opaque.sum()) > 100
    tol = 1e-3 + 1e-5  # the bound above, plus float32 rounding of sums of ~100 weights
    assert float((trained.rgb - dense.rgb)[opaque].abs().max()) <= TrainConfig().termination + 1e-5
    assert float((marched.rgb - dense.rgb)[opaque].abs().max()) <= tol
    # rays that miss the ball see the background in all three
    assert float((marched.rgb - dense.rgb)[dense.acc < 1e-6].abs().max()) <= 1e-6
    assert trained.n_samples < 0.2 * dense.n_samples and marched.n_samples < 0.2 * dense.n_samples


class _Shell(_Sphere):
    """A translucent thin shell (sigma 20 per world unit for 0.4 < |x| < 0.45): rays cross it twice
    and the empty space inside and around it."""

    def query(self, x, t=None, *, progress=None):
        r = x.norm(dim=-1)
        return torch.where((r > 0.4) & (r < 0.45), 20.0, 0.0), x


def test_marching_skips_the_blocks_far_from_occupied_cells_and_changes_nothing():
    """The march through the blocks its plan keeps (a block whose middle has no occupied cell
    within its reach is left out) against the march through every block: the same samples are
    evaluated in the same order, since a block left out holds no sample the occupancy grid keeps,
    so the outputs agree to float32 rounding; and the plan leaves out blocks, inside the shell and
    beside it."""
    from rtrf.render import MARCH_BLOCK, MarchPlan, _march_blocks, render_marching

    field, background = _Shell(), ConstantBackground((1.0, 1.0, 1.0))
    rays = _rays_at_the_ball(600, seed=8)
    occupancy = OccupancyGrid(field.aabb, [32, 32, 32])
    occupancy.update(field.density, 0.01, 1e-3, generator=torch.Generator().manual_seed(0))
    sampler = Sampler(0.01, occupancy=occupancy)
    plan = MarchPlan.of(sampler, rays)
    skipping = render_marching(field, background, rays, sampler, plan=plan)
    every = render_marching(field, background, rays, sampler, plan=MarchPlan(None))
    assert skipping.n_samples == every.n_samples > 0
    # The same terms summed in the same order; an elementwise exp may still round differently by
    # where a value falls in a vectorised loop (1 ulp, 6e-8 on values <= 1, 2.4e-7 on depths < 4),
    # carried through a few products and sums: 1e-6 and 4e-6.
    for name, tol in (("rgb", 1e-6), ("acc", 1e-6), ("depth", 4e-6), ("median", 0.0)):
        assert float((getattr(skipping, name) - getattr(every, name)).abs().max()) <= tol, name
    slots = sampler.box_slots(rays, field.aabb)
    kept = int((_march_blocks(plan, slots, rays) >= 0).sum())
    every_block = int((_march_blocks(MarchPlan(None), slots, rays) >= 0).sum())
    assert MARCH_BLOCK > 1 and kept < 0.8 * every_block


def test_the_refined_grid_keeps_what_the_field_shows_and_drops_the_margins():
    """The shell's training grid (32^3, dilated by one cell) refined for rendering: twice the cells
    per axis, a subset of the training grid's space, under 3/4 of its volume (the margins a coarse
    dilation leaves beside a thin surface: the shell's 0.05 grows by about three coarse cells of 1/16
    in the training grid, 0.24, and by three fine ones in the refined grid, 0.14, so about 0.6 of
    the volume, 0.75 with room for the cells a sphere cuts); the marching renderer with it evaluates fewer samples
    and draws the same image: the samples it drops are ones where the field is empty, so the
    images differ only where a ray is cut (a tighter occupied box moves the blocks along a ray, and
    with them where a ray found opaque is dropped), by at most that transmittance, 1e-3, times a
    colour difference <= 1, plus float32 rounding."""
    field, background = _Shell(), ConstantBackground((1.0, 1.0, 1.0))
    coarse = OccupancyGrid(field.aabb, [32, 32, 32])
    coarse.update(field.density, 0.01, 1e-2, generator=torch.Generator().manual_seed(0))
    fine = coarse.refined(field.density, 0.01, 1e-2)
    assert list(fine.occupied.shape) == [64, 64, 64]
    under = coarse.occupied.repeat_interleave(2, 0).repeat_interleave(2, 1).repeat_interleave(2, 2)
    assert not bool((fine.occupied & ~under).any())
    assert 0 < int(fine.occupied.sum()) < 0.75 * int(under.sum())
    rays = _rays_at_the_ball(800, seed=11)
    before = render_chunked(field, background, rays, Sampler(0.01, occupancy=coarse), chunk=256)
    after = render_chunked(field, background, rays, Sampler(0.01, occupancy=fine), chunk=256)
    assert after.n_samples < 0.8 * before.n_samples
    assert float(before.acc.max()) > 0.5  # the rays cross the shell
    for name in ("rgb", "acc"):
        assert float((getattr(after, name) - getattr(before, name)).abs().max()) <= 1e-3 + 1e-5, name


@pytest.mark.parametrize("stride", [1, 2, 3])
def test_strided_cameras_see_every_strided_pixel(stride):
    """`Cameras.strided(s)`: pixel (u, v) is pixel (s u, s v) of the full camera, ray for ray (both
    from the same float64 arithmetic, rounded to float32 once: 1e-6), over an odd-sized image with
    an off-centre principal point, so its size is ceil(W / s) x ceil(H / s)."""
    from rtrf.cameras import Cameras

    c2w = np.eye(4)[None].copy()
    c2w[0, :3, :3] = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))[0]
    c2w[0, :3, 3] = [0.3, -1.0, 2.0]
    cam = Cameras(c2w, np.array([9.0]), np.array([7.5]), np.array([3.1]), np.array([2.2]), np.array([7]), np.array([5]))
    sub = cam.strided(stride)
    assert (int(sub.width[0]), int(sub.height[0])) == (-(-7 // stride), -(-5 // stride))
    o, d = cam.rays(0)
    o_s, d_s = sub.rays(0)
    keep = d.reshape(5, 7, 3)[::stride, ::stride].reshape(-1, 3)
    assert torch.allclose(d_s, keep, atol=1e-6) and torch.equal(o_s, o[: len(o_s)])
