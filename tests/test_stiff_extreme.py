"""The stiff and extreme suite (issue 6): numerical stability of compositing, sampling, the density
activation, ray-box intersection, the smoothness term, autocast, the NaN guard and the occupancy grid.

Every test name contains "stiff" or "extreme", so `pytest -k "stiff or extreme"` selects this suite.
Where it makes sense a case is compared against a float64 reference computed in the test; each
test states the property it checks in its docstring.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from conftest import tiny_train_config

import rtrf.render as render_mod
from rtrf.background import ConstantBackground
from rtrf.encoding import VM_COMPONENTS, FactorisedGrid
from rtrf.fields import FieldConfig
from rtrf.fields.rtrf import RTRFField
from rtrf.model import SceneModel
from rtrf.occupancy import OccupancyGrid
from rtrf.rays import Rays
from rtrf.render import SIGMA_MAX, composite_weights, render_rays
from rtrf.sampling import Sampler, ray_aabb
from rtrf.schedule import decayed_lr
from rtrf.trainer import RayBank, TrainConfig, Trainer

BOX = torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _scene(seed=0, background="white", **kw) -> SceneModel:
    torch.manual_seed(seed)
    cfg = FieldConfig(**{"channels": 4, "mlp_width": 16, "color_width": 16, **kw})
    return SceneModel(cfg, BOX, [8, 8, 8], background, [8, 8, 8], 0.5, 64)


# ---------------------------------------------------------------------------------------------
# compositing
# ---------------------------------------------------------------------------------------------
DENSITIES = [0.0, 1e-12, 1.0, 1e10, math.inf]
STEPS = [0.0, 1e-12, 1e3]


def _stiff_batch():
    """Rays over every (density, step) pair: all 15 pairs in several orders, plus constant rays."""
    pairs = list(itertools.product(DENSITIES, STEPS))
    rng = np.random.default_rng(0)
    rows = [pairs, pairs[::-1]] + [[pairs[i] for i in rng.permutation(len(pairs))] for _ in range(6)]
    rows += [[(s, d)] * len(pairs) for s, d in pairs]
    sigma = torch.tensor([[s for s, _ in r] for r in rows], dtype=torch.float32)
    delta = torch.tensor([[d for _, d in r] for r in rows], dtype=torch.float32)
    return sigma, delta


def _weights_f64(sigma: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """float64 reference: +inf clamped to SIGMA_MAX (documented), w_i = T_i (1 - exp(-sigma_i delta_i))."""
    s = sigma.double().clamp(0, SIGMA_MAX)
    tau = s * delta.double()
    trans = torch.exp(-torch.cumsum(F.pad(tau, (1, 0)), -1))[:, :-1]
    return trans * (-torch.expm1(-tau))


def test_stiff_composite_weights_extreme_densities_and_steps():
    """Weights are >= 0, never NaN, sum to at most 1 (+1e-6), the transmittance 1 - cumsum(w) is never
    negative, the output is float32, and the weights match the float64 reference to 1e-6."""
    sigma, delta = _stiff_batch()
    w = composite_weights(sigma, delta)
    assert w.dtype == torch.float32 and w.shape == sigma.shape
    assert not bool(torch.isnan(w).any()) and bool(torch.isfinite(w).all())
    assert bool((w >= 0).all())
    # w_i = T_i - T_{i+1} in float32: each difference rounds relative to itself (6e-8 of the total 1),
    # and a sum or cumsum of 15 terms adds at most 15 half-ulps of 1 (9e-7): below 1e-6
    assert bool((w.sum(-1) <= 1 + 1e-6).all())
    assert bool(((1 - torch.cumsum(w, -1)) >= -1e-6).all())
    # against float64: the cumsum S of 15 taus errs by 15 eps S relative, which moves exp(-S) by at
    # most 15 eps S e^-S <= 15 x 6e-8 / e = 3.3e-7; the exp and the difference add ~1.2e-7: below 1e-6
    assert torch.allclose(w.double(), _weights_f64(sigma, delta), atol=1e-6, rtol=0)


def test_stiff_composite_weights_known_values():
    """A single opaque sample (1e10 or +inf with step 1e3) takes all the weight; zero density or zero
    step takes none; density 1 over step 1 gives 1 - e^-1 (float64 value)."""
    sigma = torch.tensor([[math.inf, 1.0, 1.0], [0.0, 1e10, 1.0], [1.0, 1.0, 0.0], [1e10, 1e10, 1e10]])
    delta = torch.tensor([[1e3, 1.0, 1.0], [1e3, 1e3, 1.0], [1.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    w = composite_weights(sigma, delta)
    assert w[0].tolist() == [1.0, 0.0, 0.0]
    assert w[1].tolist() == [0.0, 1.0, 0.0]
    assert w[2, 0].item() == pytest.approx(1 - math.exp(-1), abs=1e-7)  # 1 - e^-1 in float32: 1 ulp of exp (6e-8)
    assert w[2, 1].item() == 0.0 and w[2, 2].item() == 0.0
    assert w[3].tolist() == [0.0, 0.0, 0.0]


def test_stiff_composite_weights_gradients_finite():
    """Backward through the compositing gives finite gradients w.r.t. sigma for every finite
    density (0 to 1e10) and step (0 to 1e3), and also (zero, not NaN) where sigma is +inf."""
    sigma, delta = _stiff_batch()
    finite = torch.isfinite(sigma).all(-1)
    gen = torch.Generator().manual_seed(1)
    for rows in (finite, torch.ones_like(finite)):
        s = sigma[rows].clone().requires_grad_(True)
        w = composite_weights(s, delta[rows])
        (w * torch.randn(w.shape, generator=gen)).sum().backward()
        assert bool(torch.isfinite(s.grad).all())
    # float64 check of the gradient on a moderate ray
    s = torch.tensor([[0.5, 2.0, 0.0, 3.0]], requires_grad=True)
    d = torch.tensor([[0.3, 0.2, 1.0, 0.1]])
    composite_weights(s, d)[0, 1].backward()
    s64 = s.detach().double().requires_grad_(True)
    _weights_f64(s64, d)[0, 1].backward()
    assert torch.allclose(s.grad.double(), s64.grad, atol=1e-6)  # float32 backward of ~20 ops on O(1) values: ~1e-6


# ---------------------------------------------------------------------------------------------
# culled and empty rays
# ---------------------------------------------------------------------------------------------
def _assert_background_only(out, bg_rgb):
    assert torch.equal(out.rgb, bg_rgb.expand_as(out.rgb))
    assert bool((out.acc == 0).all())
    for t in (out.rgb, out.acc, out.depth):
        assert not bool(torch.isnan(t).any())


def test_extreme_render_rays_that_miss_the_box():
    """A batch in which no ray meets the box renders the background exactly, opacity 0, no NaN."""
    m = _scene()
    o = torch.tensor([[3.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, 0.0, -4.0], [3.0, 3.0, 3.0]])
    d = F.normalize(torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, -1.0], [1.0, 1.0, 1.0]]), dim=-1)
    out = render_rays(m.field, m.background, Rays.make(o, d), Sampler(m.step))
    assert out.n_samples == 0
    _assert_background_only(out, torch.ones(3))
    black = _scene(background="black")
    _assert_background_only(
        render_rays(black.field, black.background, Rays.make(o, d), Sampler(black.step)), torch.zeros(3)
    )


def test_extreme_render_rays_with_zero_samples():
    """Rays that clip a box corner over less than half a step get no sample: background exactly,
    also when they share the batch with rays that do get samples."""
    m = _scene()
    graze_o = torch.tensor([[0.99, 1.0, 0.0], [-0.99, -1.0, 0.3]])
    graze_d = F.normalize(torch.tensor([[1.0, -1.0, 0.0], [-1.0, 1.0, 0.0]]), dim=-1)
    t_near, t_far, hit = ray_aabb(graze_o, graze_d, BOX)
    assert bool(hit.all()) and bool(((t_far - t_near) < 0.5 * m.step).all())
    out = render_rays(m.field, m.background, Rays.make(graze_o, graze_d), Sampler(m.step))
    assert out.n_samples == 0
    _assert_background_only(out, torch.ones(3))
    # mixed batch: the grazing rays stay background, the central ray is sampled
    o = torch.cat([graze_o, torch.tensor([[0.0, 0.0, 3.0]])])
    d = torch.cat([graze_d, torch.tensor([[0.0, 0.0, -1.0]])])
    with torch.no_grad():
        m.field.l4.bias[0] = 12.0  # an opaque field, so the central ray is not background
    out = render_rays(m.field, m.background, Rays.make(o, d), Sampler(m.step))
    assert out.n_samples > 0
    _assert_background_only(type(out)(out.rgb[:2], out.depth[:2], out.acc[:2], 0), torch.ones(3))
    assert out.acc[2].item() > 0.5  # bias 12: softplus(2) x 25 over a box of depth 2 is opaque


def test_extreme_render_all_samples_culled_by_empty_occupancy():
    """An all-empty occupancy grid culls every sample of every ray (all of which cross the box):
    background exactly, opacity 0, no NaN, and the sampler returns an empty packed set."""
    m = _scene()
    m.occupancy.occupied.zero_()
    o = torch.tensor([[0.0, 0.0, 3.0]]).repeat(16, 1)
    d = F.normalize(
        torch.randn(16, 3, generator=torch.Generator().manual_seed(0)) * 0.1 + torch.tensor([0.0, 0.0, -1.0]), dim=-1
    )
    assert bool(ray_aabb(o, d, BOX)[2].all())
    s = Sampler(m.step, occupancy=m.occupancy).sample(Rays.make(o, d), BOX)
    assert s.ray.numel() == 0 and s.xyz.shape == (0, 3)
    out = m.render(Rays.make(o, d), m.sampler.jittered(torch.Generator().manual_seed(1)), progress=0.5)
    assert out.n_samples == 0
    _assert_background_only(out, torch.ones(3))


def test_extreme_all_culled_batch_does_not_crash_coord_mlp_training():
    """A coord-mlp model whose occupancy grid is empty renders every batch as background; training
    must go on (the step is a no-op), not raise in backward."""
    m = _scene(use_planes=False)
    m.occupancy.occupied.zero_()
    bank = _constant_bank()
    trainer = Trainer(
        m,
        TrainConfig(
            iters=3,
            batch_rays=32,
            occupancy_at=[],
            upsample_at=[],
            log_every=1,
            eval_every=10**9,
            checkpoint_every=10**9,
        ),
        bank,
    )
    trainer.train()
    assert trainer.step == 3


# ---------------------------------------------------------------------------------------------
# density activation at extreme pre-activations
# ---------------------------------------------------------------------------------------------
def _field_with_bias(b: float) -> RTRFField:
    """A field whose density pre-activation is exactly b (o0 = b: L4's weights zero, no plane density)."""
    torch.manual_seed(0)
    field = RTRFField(FieldConfig(channels=4, mlp_width=16, color_width=16, density_planes="none"), BOX, [6, 6, 6])
    with torch.no_grad():
        field.l4.weight.zero_()
        field.l4.bias.zero_()
        field.l4.bias[0] = b
    return field


@pytest.mark.parametrize("bias", [-1e4, -30.0, 0.0, 10.0, 40.0, 1e4, 1e6, 1e30])
def test_extreme_softplus_shift_and_distance_scale(bias):
    """sigma = 25 softplus(o0 - 10) is finite and >= 0 with a finite gradient for o0 from -1e4 to 1e30,
    and equals the float64 value (pre-activation clamped at 1e4 as the field documents)."""
    field = _field_with_bias(bias)
    xyz = torch.rand(8, 3, generator=torch.Generator().manual_seed(0)) * 2 - 1
    sigma, _ = field.query(xyz, None)
    assert bool(torch.isfinite(sigma).all()) and bool((sigma >= 0).all())
    pre = min(bias - 10.0, 1e4)
    ref = 25.0 * (math.log1p(math.exp(pre)) if pre < 30 else pre)
    # float32: the last layer's dot product, softplus and the scale 25 (~20 roundings of 6e-8): rel 1e-5;
    # abs 1e-30 accepts an underflow to 0 where the float64 value is below float32's range
    assert sigma[0].item() == pytest.approx(ref, rel=1e-5, abs=1e-30)
    sigma.sum().backward()
    g = field.l4.bias.grad[0].item()
    assert math.isfinite(g)
    slope = 0.0 if bias - 10 > 1e4 else 25.0 / (1.0 + math.exp(-pre)) if pre > -700 else 0.0
    assert g == pytest.approx(8 * slope, rel=1e-5, abs=1e-30)  # as sigma: 8 float32 terms summed
    for p in field.parameters():
        if p.grad is not None:
            assert bool(torch.isfinite(p.grad).all())


def test_extreme_softplus_field_renders_finite():
    """An opaque (o0 = 1e4) and an empty (o0 = -1e4) field composite to opacity 1 and 0, no NaN."""
    o = torch.tensor([[0.0, 0.0, 3.0], [0.2, -0.1, 3.0]])
    d = torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    white = ConstantBackground((1.0, 1.0, 1.0))
    full = render_rays(_field_with_bias(1e4), white, Rays.make(o, d), Sampler(0.05))
    empty = render_rays(_field_with_bias(-1e4), white, Rays.make(o, d), Sampler(0.05))
    assert torch.allclose(full.acc, torch.ones(2), atol=1e-6)  # T = exp(-huge) = 0 exactly: 1 to a few ulp
    assert bool(torch.isfinite(full.rgb).all()) and bool(torch.isfinite(full.depth).all())
    # first sample; float32 ulp at 2 is 2.4e-7
    assert full.depth.tolist() == pytest.approx([2.0 + 0.025, 2.0 + 0.025], abs=1e-5)
    assert bool((empty.acc == 0).all()) and torch.equal(empty.rgb, torch.ones(2, 3))


# ---------------------------------------------------------------------------------------------
# ray-box intersection
# ---------------------------------------------------------------------------------------------
def _slab_f64(o, d, lo=-1.0, hi=1.0, near=0.0):
    """float64 analytic slab test; parallel axes constrain only by whether o lies in the slab."""
    t0, t1 = -math.inf, math.inf
    for k in range(3):
        if d[k] == 0.0:
            if not (lo <= o[k] <= hi):
                return None
            continue
        a, b = (lo - o[k]) / d[k], (hi - o[k]) / d[k]
        t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
    t0 = max(t0, near)
    return (t0, t1) if t1 > t0 else None


RAYS = {
    "parallel_inside_slab": ((-3.0, 0.3, -0.2), (1.0, 0.0, 0.0)),
    "parallel_outside_slab": ((-3.0, 1.5, 0.0), (1.0, 0.0, 0.0)),
    "parallel_outside_slab_low": ((-3.0, -2.0, 0.0), (1.0, 0.0, 0.0)),
    "parallel_two_axes_negative_zero": ((0.5, 0.2, 4.0), (-0.0, 0.0, -1.0)),
    "starts_inside": ((0.1, -0.2, 0.3), (0.0, 0.6, 0.8)),
    "starts_at_centre_diagonal": ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)),
    "points_away": ((-3.0, 0.0, 0.0), (-1.0, 0.0, 0.0)),
    "points_away_diagonal": ((2.0, 2.0, 2.0), (1.0, 1.0, 1.0)),
    "along_the_min_edge": ((-3.0, -1.0, -1.0), (1.0, 0.0, 0.0)),
    "along_a_min_face": ((-3.0, 0.25, -1.0), (1.0, 0.0, 0.0)),
    "through_corners": ((-3.0, -3.0, -3.0), (1.0, 1.0, 1.0)),
    "oblique": ((2.0, -3.0, 0.5), (-0.4, 0.9, 0.1)),
}
# rays lying exactly in the plane of a face on the max side of the box (the box is closed:
# OccupancyGrid.query counts points with x == aabb_max as inside)
MAX_FACE_RAYS = {
    "along_the_max_edge": ((-3.0, 1.0, 1.0), (1.0, 0.0, 0.0)),
    "along_a_max_face": ((-3.0, 0.25, 1.0), (1.0, 0.0, 0.0)),
    "along_a_max_face_y": ((0.3, 1.0, 5.0), (0.0, 0.0, -1.0)),
}


def _check_aabb(rays: dict, near: float) -> None:
    names = list(rays)
    o = torch.tensor([rays[n][0] for n in names])
    d = F.normalize(torch.tensor([rays[n][1] for n in names]), dim=-1)
    if "parallel_two_axes_negative_zero" in names:
        d[names.index("parallel_two_axes_negative_zero"), 0] = -0.0
    t_near, t_far, hit = ray_aabb(o, d, BOX, near=near)
    for t in (t_near, t_far):
        assert bool(torch.isfinite(t).all())
    for i, name in enumerate(names):
        ref = _slab_f64(o[i].double().tolist(), d[i].double().tolist(), near=near)
        assert bool(hit[i]) == (ref is not None), name
        if ref is None:
            assert t_far[i].item() == t_near[i].item(), name
        else:
            # float32 slab test, (bound - o) / d on t up to ~8: two roundings, 2 x 6e-8 x 8 = 1e-6; 1e-5
            assert t_near[i].item() == pytest.approx(ref[0], abs=1e-5), name
            assert t_far[i].item() == pytest.approx(ref[1], abs=1e-5), name


@pytest.mark.parametrize("near", [0.0, 0.5])
def test_stiff_ray_aabb_degenerate_rays_vs_analytic(near):
    """Parallel rays (inside and outside the slab, +-0 components), rays starting inside the box
    (t_near == near), pointing away (hit False), along a min-side edge and face: no NaN or inf, hit and
    (t_near, t_far) as the float64 analytic slab test; a miss returns t_far == t_near."""
    _check_aabb(RAYS, near)
    names = list(RAYS)
    t_near, t_far, hit = ray_aabb(
        torch.tensor([RAYS[n][0] for n in names]),
        F.normalize(torch.tensor([RAYS[n][1] for n in names]), dim=-1),
        BOX,
        near,
    )
    i = names.index("along_the_min_edge")
    # rel 1e-6 (default): axis-aligned, so t is exact but for float32 rounding (1 ulp at 4 is 4.8e-7)
    assert bool(hit[i]) and (t_near[i].item(), t_far[i].item()) == pytest.approx((2.0, 4.0))
    assert t_near[names.index("starts_inside")].item() == near
    assert not bool(hit[names.index("points_away")]) and not bool(hit[names.index("points_away_diagonal")])


def test_stiff_ray_aabb_along_max_side_edge_and_face():
    """The box is closed on both sides: a ray exactly along the max-side edge or in a max-side face
    hits it like its min-side mirror image, with the analytic t values."""
    _check_aabb(MAX_FACE_RAYS, 0.0)


# ---------------------------------------------------------------------------------------------
# smoothness term
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("res", [[1, 1, 1], [1, 5, 1], [4, 1, 1], [2, 2, 2]])
def test_stiff_smoothness_width_one_lines_and_planes(res):
    """The quadratic TV on width-1 lines and 1x1 planes (the reference's 0/0) is finite, matches the
    float64 mean of squared differences over axes of extent > 1, and its gradient is finite."""
    torch.manual_seed(0)
    grid = FactorisedGrid(VM_COMPONENTS, 3, res)
    ref = 0.0
    for f in grid.factors:
        f = f.detach().double()
        for dim in (2, 3):
            if f.shape[dim] > 1:
                ref += f.diff(dim=dim).square().mean().item()
    s = grid.smoothness()
    # float32 mean of at most a few hundred squares: pairwise summation, log2(n) x 6e-8 ~ 6e-7; rel 1e-5;
    # abs 1e-12 for the grids whose every axis has extent 1 (ref 0)
    assert math.isfinite(s.item()) and s.item() == pytest.approx(ref, rel=1e-5, abs=1e-12)
    if s.requires_grad:
        s.backward()
        assert all(bool(torch.isfinite(p.grad).all()) for p in grid.parameters() if p.grad is not None)
    assert math.isfinite(grid.l1().item())


# ---------------------------------------------------------------------------------------------
# autocast
# ---------------------------------------------------------------------------------------------
# Tolerance: bf16 keeps an 8-bit significand (relative rounding 2^-9 ~ 2e-3 per op). Opacity: o0 ~ 10
# (the fixture's bias) is rounded to bf16's half ulp at 10, 2^-5 = 0.031; sigma = 25 softplus(o0 - 10)
# then moves by 0.031 x softplus'(0) / softplus(0) = 0.031 x 0.72 = 2.3 % relative, and the opacity
# 1 - exp(-tau) by tau e^-tau x 0.023 <= 0.023 / e = 8.4e-3; the hidden layers' 2e-3 relative add a
# little: 0.03 allowed. Colour: a sigmoid (slope <= 1/4) of a head output of order 1 rounded at three
# matmuls (~3 x 2e-3 x |x|) plus the weights' change: 0.02 max, 5e-3 mean. Depth: the weights' 8.4e-3
# times distances up to ~5 world units: 0.05.
BF16_RGB_ATOL, BF16_ACC_ATOL, BF16_RGB_MEAN, BF16_DEPTH_ATOL = 0.02, 0.03, 5e-3, 0.05


def _autocast_fixture(device="cpu"):
    torch.manual_seed(0)
    m = SceneModel(
        FieldConfig(channels=8, mlp_width=64, color_width=64), BOX, [16, 16, 16], "white", [8, 8, 8], 0.5, 128
    ).to(device)
    with torch.no_grad():
        m.field.l4.bias[0] = 10.0  # softplus(o0 - 10) ~ softplus(0): a moderately opaque field
    o = torch.tensor([[0.0, 0.0, 3.0]]).repeat(256, 1)
    d = F.normalize(
        torch.randn(256, 3, generator=torch.Generator().manual_seed(1)) * 0.2 + torch.tensor([0.0, 0.0, -1.0]), dim=-1
    )
    return m, o.to(device), d.to(device)


def _render_autocast(m, o, d, device_type, dtype, monkeypatch):
    seen = {}
    orig = render_mod.composite_weights

    def spy(sigma, delta):
        w = orig(sigma, delta)
        seen["weights"] = w.dtype
        return w

    monkeypatch.setattr(render_mod, "composite_weights", spy)
    with torch.no_grad():
        ref = m.render(Rays.make(o, d))
        assert seen["weights"] == torch.float32
        seen.clear()
        with torch.autocast(device_type, dtype=dtype):
            out = m.render(Rays.make(o, d))
    return ref, out, seen


def _check_autocast(ref, out, seen, rgb_atol, acc_atol, rgb_mean, depth_atol):
    assert seen["weights"] == torch.float32  # compositing stays float32 under autocast
    assert out.rgb.dtype == torch.float32 and out.acc.dtype == torch.float32
    assert 0.2 < ref.acc.mean().item() < 0.99  # the fixture is neither empty nor opaque (its premise)
    for t in (out.rgb, out.acc, out.depth):
        assert bool(torch.isfinite(t).all())
    assert (out.rgb - ref.rgb).abs().max().item() < rgb_atol
    assert (out.rgb - ref.rgb).abs().mean().item() < rgb_mean
    assert (out.acc - ref.acc).abs().max().item() < acc_atol
    assert (out.depth - ref.depth).abs().max().item() < depth_atol
    assert bool((out.acc <= 1 + 1e-6).all())  # float32 compositing, as in the weights test above


def test_stiff_autocast_bf16_cpu_vs_float32(monkeypatch):
    """bf16 autocast on CPU renders the same random field as float32 within the stated tolerance,
    and the compositing weights stay float32."""
    m, o, d = _autocast_fixture()
    ref, out, seen = _render_autocast(m, o, d, "cpu", torch.bfloat16, monkeypatch)
    _check_autocast(ref, out, seen, BF16_RGB_ATOL, BF16_ACC_ATOL, BF16_RGB_MEAN, BF16_DEPTH_ATOL)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16], ids=["fp16", "bf16"])
def test_stiff_autocast_cuda_vs_float32(dtype, monkeypatch):
    """fp16 / bf16 autocast on CUDA vs float32 on CUDA within the same tolerances (fp16 has a longer
    significand than bf16, so the bf16 bound covers both); compositing stays float32."""
    m, o, d = _autocast_fixture("cuda")
    ref, out, seen = _render_autocast(m, o, d, "cuda", dtype, monkeypatch)
    _check_autocast(ref, out, seen, BF16_RGB_ATOL, BF16_ACC_ATOL, BF16_RGB_MEAN, BF16_DEPTH_ATOL)


def test_stiff_autocast_bf16_training_matches_float32():
    """train.precision = "bf16" (autocast of the network's matmuls): from the same start, the first
    step's loss is within 2 % of float32's, every gradient is finite, and 30 steps fit the same constant
    colour as float32 to within 0.01 (the loss stays in float32, so bf16 rounding does not stall it)."""
    losses, final = {}, {}
    for precision in ("float32", "bf16"):
        model = _autocast_fixture()[0]
        tr = Trainer(model, _tiny_cfg(precision=precision, occupancy_at=[]), _constant_bank())
        loss, _, _ = tr._loss(0.6)
        loss.backward()
        assert all(bool(torch.isfinite(p.grad).all()) for p in model.parameters() if p.grad is not None)
        losses[precision] = float(loss.detach())
        model.zero_grad(set_to_none=True)
        tr.train()
        with torch.no_grad():
            final[precision] = float(
                torch.mean((model.render(Rays.make(tr.rays.origins, tr.rays.dirs)).rgb - tr.rays.rgb) ** 2)
            )
    # the loss is a mean of squared residuals: a render off by ~1 % (above) moves it by ~2 % where the
    # residuals are of the render's size; the fit after 30 steps is a requirement (0.01 of MSE)
    assert losses["bf16"] == pytest.approx(losses["float32"], rel=0.02)
    assert final["bf16"] < final["float32"] + 0.01 and math.isfinite(final["bf16"])


# ---------------------------------------------------------------------------------------------
# the NaN guard
# ---------------------------------------------------------------------------------------------
def _constant_bank(n=300, rgb=(0.8, 0.3, 0.1)) -> RayBank:
    gen = torch.Generator().manual_seed(0)
    o = torch.tensor([[0.0, 0.0, 3.0]]).repeat(n, 1)
    d = F.normalize(torch.randn(n, 3, generator=gen) * 0.2 + torch.tensor([0.0, 0.0, -1.0]), dim=-1)
    return RayBank(o, d, torch.tensor(rgb).repeat(n, 1), torch.zeros(n), torch.full((n,), math.inf))


def _tiny_cfg(**kw) -> TrainConfig:
    """conftest's tiny run at 30 steps to a 10^3 grid, no checkpoints, with TrainConfig's own seed
    and time budget (these runs check the guards under the default schedule)."""
    base = dict(
        iters=30,
        voxels_final=10**3,
        checkpoint_every=10**9,
        time_budget_s=TrainConfig.time_budget_s,
        seed=TrainConfig.seed,
    )
    return tiny_train_config(**{**base, **kw})


def _all_finite(model) -> bool:
    return all(bool(torch.isfinite(t).all()) for t in model.state_dict().values() if t.is_floating_point())


def test_extreme_learning_rate_100x_too_high_finishes_finite():
    """lr_grid = 2.0 and lr_net = 0.1 (100x the defaults): the run reaches progress 1 with every
    parameter finite; every skipped step is logged, counted, and halves the learning rate."""
    m = _scene()
    logs = []
    trainer = Trainer(m, _tiny_cfg(lr_grid=2.0, lr_net=0.1), _constant_bank(), log_fn=logs.append)
    trainer.train()
    assert trainer.progress() == 1.0 and trainer.step == 30
    assert _all_finite(m)
    skips = [r for r in logs if "non-finite" in r.get("event", "")]
    assert len(skips) == trainer.skipped
    assert trainer.lr_mult == 0.5**trainer.skipped
    for r in logs:
        if "loss" in r and r["loss"] is not None:
            assert math.isfinite(r["loss"])
    assert logs[-1]["skipped"] == trainer.skipped


class _NaNGrad(torch.autograd.Function):
    """Identity forward, NaN backward: a finite loss whose gradient is not."""

    @staticmethod
    def forward(ctx, x):
        return x.clone()

    @staticmethod
    def backward(ctx, g):
        return torch.full_like(g, float("nan"))


@pytest.mark.parametrize("kind", ["loss", "gradient"])
def test_extreme_injected_nan_skips_restores_and_halves_lr(kind):
    """A NaN loss (or a finite loss with a NaN gradient) injected once: the step is skipped, the
    parameters go back to the last snapshot (taken at the last log step), lr_mult halves, the event
    is logged and counted, the next step's learning rate is half the schedule, and the run ends finite."""
    m = _scene()
    logs, snaps = [], {}
    cfg = _tiny_cfg(iters=20, log_every=5, occupancy_at=[], upsample_at=[])
    trainer = Trainer(m, cfg, _constant_bank(), log_fn=logs.append)
    orig = trainer._loss
    bad_step = 7  # steps 6 and 7 change the parameters after the snapshot at step 5

    def patched(p):
        if trainer.step == bad_step + 1:
            snaps["after"] = {k: v.clone() for k, v in m.state_dict().items()}
            snaps["lr"] = [g["lr"] for g in trainer.optimizer.param_groups]
            snaps["p"] = p
        loss, mse, n = orig(p)
        if trainer.step == bad_step:
            loss = loss * float("nan") if kind == "loss" else _NaNGrad.apply(loss)
        return loss, mse, n

    trainer._loss = patched

    def bar(tr, rec):
        if tr.step == 5:
            snaps["good"] = {k: v.clone() for k, v in m.state_dict().items()}

    trainer.train(progress_bar=bar)
    assert trainer.skipped == 1 and trainer.lr_mult == 0.5
    events = [r for r in logs if "non-finite" in r.get("event", "")]
    assert len(events) == 1 and events[0]["step"] == bad_step + 1
    for k, v in snaps["good"].items():
        assert torch.equal(snaps["after"][k], v), k  # restored to the last good state
    for g, lr in zip(trainer.optimizer.param_groups, snaps["lr"]):
        # the same float64 formula
        assert lr == pytest.approx(0.5 * decayed_lr(g["base_lr"], snaps["p"], 0.0, cfg.lr_final_factor))
    assert trainer.step == 20 and _all_finite(m)
    assert [r for r in logs if "skipped" in r][-1]["skipped"] == 1


def test_extreme_nan_at_an_upsample_step_keeps_the_scheduled_resolution():
    """A non-finite step right when the grid is upsampled must not leave the run at the old resolution."""
    m = _scene()
    cfg = _tiny_cfg(iters=20, log_every=10, occupancy_at=[], upsample_at=[0.5], voxels_final=12**3)
    trainer = Trainer(m, cfg, _constant_bank())
    orig = trainer._loss

    def patched(p):
        loss, mse, n = orig(p)
        return (loss * float("nan") if trainer.step == 10 else loss), mse, n

    trainer._loss = patched
    trainer.train()
    assert trainer.skipped == 1
    assert m.resolution == [12, 12, 12]


# ---------------------------------------------------------------------------------------------
# occupancy grid
# ---------------------------------------------------------------------------------------------
def test_extreme_occupancy_query_outside_box_is_empty():
    """Points outside the box (just beyond a face, far away, +-1e30) are never occupied, even with
    every cell occupied; points on the boundary are inside."""
    occ = OccupancyGrid(BOX, [4, 5, 6])
    pts = torch.tensor(
        [
            [1.0001, 0.0, 0.0],
            [-1.0001, 0.0, 0.0],
            [0.0, 1.5, 0.0],
            [0.0, 0.0, -7.0],
            [1e30, 1e30, 1e30],
            [-1e30, 0.0, 0.0],
            [2.0, 2.0, 2.0],
        ]
    )
    assert not bool(occ.query(pts).any())
    edge = torch.tensor([[1.0, 1.0, 1.0], [-1.0, -1.0, -1.0], [0.0, 0.0, 0.0], [1.0, -1.0, 0.3]])
    assert bool(occ.query(edge).all())


def test_extreme_occupancy_update_zero_and_huge_density():
    """A zero-density field marks nothing occupied even after the 3^3 dilation; a huge (1e10 or
    o0 = 1e4) density marks every cell; the returned fraction agrees."""
    occ = OccupancyGrid(BOX, [6, 7, 8])
    gen = torch.Generator().manual_seed(0)
    assert occ.update(lambda x: torch.zeros(x.shape[0]), 0.05, 1e-4, generator=gen) == 0.0
    assert not bool(occ.occupied.any())
    assert occ.update(lambda x: torch.full((x.shape[0],), 1e10), 0.05, 1e-4, generator=gen) == 1.0
    assert bool(occ.occupied.all())
    assert occ.update(_field_with_bias(-1e4).density, 0.05, 1e-4, generator=gen) == 0.0
    assert occ.update(_field_with_bias(1e4).density, 0.05, 1e-4, generator=gen) == 1.0
    # one occupied cell survives as a 3x3x3 block after dilation
    target = torch.tensor([2, 3, 4])

    def spot(x):
        return (occ.cell_index(x) == target).all(-1).float() * 1e3

    occ.update(spot, 0.05, 1e-4, generator=gen)
    assert int(occ.occupied.sum()) == 27
