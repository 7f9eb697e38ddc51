"""Pin the RTRF method of method.md: the channel-wise curriculum's worked numbers, the factorised
(VM / HexPlane) encoding, the field's architecture, its parameter count and its initialisation."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

import rtrf.fields.color
import rtrf.fields.layers
from rtrf.curriculum import ChannelCurriculum
from rtrf.encoding import HEXPLANE_COMPONENTS, VM_COMPONENTS, FactorisedGrid
from rtrf.fields import FieldConfig, make_field
from rtrf.fields.layers import linear_over_blocks
from rtrf.fields.rtrf import RTRFField
from rtrf.sh import positional_encoding, sh_basis

AABB = torch.tensor([[-1.5, -1.5, -1.5], [1.5, 1.5, 1.5]])


pytestmark = pytest.mark.usefixtures("one_torch_thread")


# ---------------------------------------------------------------------------------------------
# channel-wise curriculum (lego: start 0.1, end 0.5, C = 48, 30k iterations)
# ---------------------------------------------------------------------------------------------
F32_MLP = 1e-5
"""Two float32 code paths through the small test MLPs (inputs met block by block, or concatenated):
a reordered sum of n terms errs like a random walk, sqrt(n) eps sum|w x| (Higham), which for layers
of up to 58 inputs with sum|w x| ~ 6 is 7.6 x 6e-8 x 6 = 2.7e-6 at a layer's output, carried with gain
~1 through the rest (a sigmoid's slope is at most 1/4): 1e-5 on outputs of order 1."""

LEGO = ChannelCurriculum(0.1, 0.5, 48)
ITERS = 30_000


def test_curriculum_channel_k_fully_on_first_at_3000_plus_250_k_plus_1():
    """Channel k's weight is exactly 1 at iteration 3000 + 250 (k + 1) and below 1 one step before."""
    for k in range(48):
        it = 3000 + 250 * (k + 1)
        at = LEGO.weights(it / ITERS)
        before = LEGO.weights((it - 1) / ITERS)
        assert at[k].item() == 1.0, (k, it)
        assert before[k].item() < 1.0, (k, it)
        if k + 1 < 48:
            assert at[k + 1].item() < 1.0  # the next channel is still fading in
    # nothing is on at or before the start (iteration 3000), the first channel starts right after it
    assert LEGO.weights(3000 / ITERS).max().item() == 0.0
    assert LEGO.weights(3001 / ITERS)[0].item() > 0.0


def test_curriculum_worked_numbers_at_p_0_2_and_0_5():
    w = LEGO.weights(0.2)
    assert int((w[:48] == 1).sum()) == 12
    assert bool((w[12:48] == 0).all())  # alpha = 12 exactly: channel 12 has not started
    assert LEGO.active_channels(0.2) == 12
    w = LEGO.weights(0.5)
    assert bool((w == 1).all()) and w.numel() == 3 * 48


def test_curriculum_matches_float64_formula():
    for p in (0.11, 0.2345, 0.333, 0.49):
        alpha = (p - 0.1) / (0.5 - 0.1) * 48
        ref = [(1 - math.cos(math.pi * min(max(alpha - k, 0.0), 1.0))) / 2 for k in range(48)]
        w = LEGO.weights(p)
        assert w.dtype == torch.float32
        # computed in float64 and cast: half a float32 ulp of a weight <= 1 is 6e-8
        assert torch.allclose(w[:48].double(), torch.tensor(ref, dtype=torch.float64), atol=1e-7)


def test_curriculum_identity_cases():
    assert LEGO.weights(None) is None  # evaluation
    assert ChannelCurriculum(0.3, 0.3, 48).weights(0.3) is None  # start == end: curriculum off
    assert ChannelCurriculum(0.0, 0.0, 48).weights(0.7) is None
    assert LEGO.weights(-0.01) is None
    assert LEGO.weights(1.0) is None
    assert LEGO.weights(1.5) is None
    assert LEGO.active_channels(None) == 48
    assert LEGO.weights(0.0) is not None  # inside [0, 1): not the identity


def test_curriculum_weights_repeat_per_component():
    w = LEGO.weights(0.3)
    assert w.shape == (3 * 48,)
    assert torch.equal(w[:48], w[48:96]) and torch.equal(w[:48], w[96:])
    assert bool((w[1:48] <= w[:47]).all())  # channels come on in order
    assert ChannelCurriculum(0.1, 0.5, 8, components=2).weights(0.3).shape == (16,)


# ---------------------------------------------------------------------------------------------
# FactorisedGrid
# ---------------------------------------------------------------------------------------------
def _vertices(n: int) -> torch.Tensor:
    return torch.linspace(-1, 1, n, dtype=torch.float64)


def _lerp(vals: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Manual linear interpolation (align_corners=True): vals (C, n) at x (N,) in [-1, 1] -> (N, C)."""
    n = vals.shape[1]
    if n == 1:
        return vals[:, 0].expand(x.shape[0], -1)
    u = (x + 1) / 2 * (n - 1)
    i0 = u.floor().long().clamp(0, n - 2)
    t = (u - i0)[:, None]
    return (1 - t) * vals[:, i0].t() + t * vals[:, i0 + 1].t()


def _bilinear(plane: torch.Tensor, xa: torch.Tensor, xb: torch.Tensor) -> torch.Tensor:
    """Manual bilinear lookup of a plane stored (1, C, H = res_b, W = res_a) at (xa, xb) -> (N, C)."""
    p = plane[0]
    _, h, w = p.shape
    u = (xa + 1) / 2 * (w - 1)
    v = (xb + 1) / 2 * (h - 1)
    i0 = u.floor().long().clamp(0, max(w - 2, 0))
    j0 = v.floor().long().clamp(0, max(h - 2, 0))
    tu, tv = (u - i0)[:, None], (v - j0)[:, None]
    i1, j1 = (i0 + 1).clamp(max=w - 1), (j0 + 1).clamp(max=h - 1)
    g = lambda j, i: p[:, j, i].t()  # noqa: E731
    return (1 - tu) * (1 - tv) * g(j0, i0) + tu * (1 - tv) * g(j0, i1) + (1 - tu) * tv * g(j1, i0) + tu * tv * g(j1, i1)


def _manual_factor(factor: torch.Tensor, coords: torch.Tensor, axes) -> torch.Tensor:
    if len(axes) == 2:
        return _bilinear(factor, coords[:, axes[0]], coords[:, axes[1]])
    return _lerp(factor[0, :, :, 0], coords[:, axes[0]])


def _manual_features(grid: FactorisedGrid, coords: torch.Tensor) -> torch.Tensor:
    feats = []
    for i, (a, b) in enumerate(grid.components):
        fa = _manual_factor(grid.factors[2 * i].detach().double(), coords, a)
        fb = _manual_factor(grid.factors[2 * i + 1].detach().double(), coords, b)
        feats.append(fa * fb)
    return torch.cat(feats, -1)


def test_grid_output_shapes_concat_and_sum():
    torch.manual_seed(0)
    x = torch.rand(17, 3) * 2 - 1
    cat = FactorisedGrid(VM_COMPONENTS, 5, [6, 7, 8])
    assert cat.out_dim == 15 and cat(x).shape == (17, 15)
    summed = FactorisedGrid(VM_COMPONENTS, 5, [6, 7, 8], combine="sum")
    summed.load_state_dict(cat.state_dict())
    assert summed.out_dim == 5 and summed(x).shape == (17, 5)
    c = cat(x)
    assert torch.allclose(summed(x), c[:, :5] + c[:, 5:10] + c[:, 10:], atol=1e-6)  # 3 float32 terms ~0.01: ~1e-9
    # storage: plane over (a, b) is (1, C, res_b, res_a), line over (c,) is (1, C, res_c, 1)
    assert [tuple(f.shape) for f in cat.factors] == [
        (1, 5, 7, 6),
        (1, 5, 8, 1),
        (1, 5, 8, 6),
        (1, 5, 7, 1),
        (1, 5, 8, 7),
        (1, 5, 6, 1),
    ]
    with pytest.raises(ValueError):
        FactorisedGrid(VM_COMPONENTS, 5, [6, 7, 8], combine="mean")


def test_grid_vm_component_is_plane_times_line_manual_bilinear():
    torch.manual_seed(1)
    grid = FactorisedGrid(VM_COMPONENTS, 3, [4, 5, 6])
    x = torch.tensor([[0.1, -0.3, 0.77], [-0.99, 0.5, -0.2], [0.0, 0.0, 0.0], [1.0, -1.0, 0.33], [0.61, 0.92, -0.48]])
    got = grid(x).double()
    # float32 bilinear x linear of ~0.1 values: ~1e-8
    assert torch.allclose(got, _manual_features(grid, x.double()), atol=1e-6)


def test_grid_vm_reproduces_bilinear_times_linear_functions():
    """Convention-level check: a plane holding g(x_a, x_b) (bilinear) and a line holding h(x_c)
    (linear) give exactly g * h at any point, so each pair really is plane(x_a, x_b) * line(x_c)."""
    res = [3, 4, 5]
    grid = FactorisedGrid(VM_COMPONENTS, 2, res).double()
    g = lambda a, b, c: (1 + c) + 0.5 * a - 0.3 * b + 0.2 * a * b  # noqa: E731  (c = channel)
    h = lambda x, c: 0.4 + (c + 1) * x  # noqa: E731
    with torch.no_grad():
        for i, ((a, b), (lc,)) in enumerate(VM_COMPONENTS):
            va, vb, vc = _vertices(res[a]), _vertices(res[b]), _vertices(res[lc])
            for c in range(2):
                grid.factors[2 * i][0, c] = g(va[None, :], vb[:, None], c)  # (H = res_b, W = res_a)
                grid.factors[2 * i + 1][0, c, :, 0] = h(vc, c)
    torch.manual_seed(2)
    x = torch.rand(50, 3, dtype=torch.float64) * 2 - 1
    out = grid(x)
    for i, ((a, b), (lc,)) in enumerate(VM_COMPONENTS):
        for c in range(2):
            ref = g(x[:, a], x[:, b], c) * h(x[:, lc], c)
            assert torch.allclose(out[:, 2 * i + c], ref, atol=1e-12), (i, c)  # float64, exact in exact arithmetic


def _away_from_vertices(n: int, res: list[int], seed: int, margin: float = 1e-3) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    pts = []
    while len(pts) < n:
        p = torch.rand(len(res), generator=gen, dtype=torch.float64) * 1.9 - 0.95
        ok = all(((p[d] - _vertices(r)).abs().min() > margin) for d, r in enumerate(res))
        if ok:
            pts.append(p)
    return torch.stack(pts)


def test_grid_gradcheck_wrt_factors_and_coordinates():
    torch.manual_seed(3)
    res = [3, 4, 5]
    grid = FactorisedGrid(VM_COMPONENTS, 2, res).double()
    coords = _away_from_vertices(6, res, seed=4)
    names = [n for n, _ in grid.named_parameters()]
    params = tuple(p.detach().clone().requires_grad_(True) for _, p in grid.named_parameters())

    def by_factors(*ps):
        return torch.func.functional_call(grid, dict(zip(names, ps)), (coords,))

    # float64 central differences of a function linear within each cell (points kept 1e-3 from the
    # vertices, beyond eps): no truncation error, rounding 2.2e-16 / 1e-6 = 2e-10, so atol 1e-6 (here and below)
    assert torch.autograd.gradcheck(by_factors, params, eps=1e-6, atol=1e-6)
    x = coords.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda c: grid(c), (x,), eps=1e-6, atol=1e-6)


def test_grid_gradcheck_sum_and_hexplane():
    torch.manual_seed(5)
    res = [3, 4, 3, 5]
    grid = FactorisedGrid(HEXPLANE_COMPONENTS, 2, res, combine="sum").double()
    x = _away_from_vertices(5, res, seed=6).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda c: grid(c), (x,), eps=1e-6, atol=1e-6)


def test_grid_upsample_nested_preserves_the_function_everywhere():
    """3 -> 5, 4 -> 7, 5 -> 9 vertices: each old cell splits in two, the piecewise-bilinear
    function (and so every plane * line product) is unchanged, at grid points and between them."""
    torch.manual_seed(7)
    grid = FactorisedGrid(VM_COMPONENTS, 4, [3, 4, 5])
    pts = torch.cartesian_prod(*[_vertices(n).float() for n in (3, 4, 5)])  # old grid points
    x = torch.cat([pts, torch.rand(200, 3) * 2 - 1])
    before = grid(x)
    grid.upsample([5, 7, 9])  # below: float32 re-interpolation of values ~0.1, ~1e-8; atol 1e-6
    assert grid.resolution == [5, 7, 9]
    assert tuple(grid.factors[0].shape) == (1, 4, 7, 5) and tuple(grid.factors[1].shape) == (1, 4, 9, 1)
    assert all(isinstance(p, torch.nn.Parameter) for p in grid.factors)
    assert torch.allclose(grid(x), before, atol=1e-6)


def test_grid_upsample_values_at_new_grid_points():
    """Non-nested 3 x 4 x 5 -> 4 x 6 x 7: the new vertices hold the old interpolated values."""
    torch.manual_seed(8)
    grid = FactorisedGrid(VM_COMPONENTS, 4, [3, 4, 5])
    new = [4, 6, 7]
    x = torch.cartesian_prod(*[_vertices(n).float() for n in new])
    before = grid(x)
    grid.upsample(new)
    assert torch.allclose(grid(x), before, atol=1e-6)


def test_grid_smoothness_manual_formula_and_width_one_guard():
    torch.manual_seed(9)
    grid = FactorisedGrid(VM_COMPONENTS, 3, [3, 4, 5])
    manual = 0.0
    for f in grid.factors:
        f = f.detach().double()
        if f.shape[2] > 1:
            manual += ((f[:, :, 1:] - f[:, :, :-1]) ** 2).mean().item()
        if f.shape[3] > 1:
            manual += ((f[:, :, :, 1:] - f[:, :, :, :-1]) ** 2).mean().item()
    assert grid.smoothness().item() == pytest.approx(manual, rel=1e-5)  # float32 means of < 100 squares: < 1e-6
    # a ramp along W (x_a) only: mean squared difference 1 along W, 0 along H, lines constant
    with torch.no_grad():
        for k, f in enumerate(grid.factors):
            if k % 2 == 0:
                f.copy_(torch.arange(f.shape[3], dtype=f.dtype).expand_as(f))
            else:
                f.fill_(0.5)
    assert grid.smoothness().item() == pytest.approx(3.0)  # small integers: exact
    # width-1 lines and 1x1 planes: no 0/0
    tiny = FactorisedGrid(VM_COMPONENTS, 3, [1, 1, 1])
    s = tiny.smoothness()
    assert math.isfinite(s.item()) and s.item() == 0.0


def test_grid_hexplane_4d_is_plane_times_plane():
    torch.manual_seed(10)
    res = [3, 4, 5, 6]
    grid = FactorisedGrid(HEXPLANE_COMPONENTS, 2, res)
    assert [tuple(f.shape) for f in grid.factors][:2] == [(1, 2, 4, 3), (1, 2, 6, 5)]
    x = torch.rand(20, 4) * 2 - 1
    out = grid(x)
    assert out.shape == (20, 6)
    assert torch.allclose(out.double(), _manual_features(grid, x.double()), atol=1e-6)  # as above
    grid.upsample([5, 7, 9, 11])
    assert torch.allclose(grid(x), out, atol=1e-6)  # nested refinement keeps the function
    assert math.isfinite(grid.smoothness().item())


# ---------------------------------------------------------------------------------------------
# RTRFField
# ---------------------------------------------------------------------------------------------
def _small_field(seed=0, **kw) -> RTRFField:
    torch.manual_seed(seed)
    cfg = FieldConfig(**{"channels": 4, "mlp_width": 16, "color_width": 16, **kw})
    return RTRFField(cfg, AABB, [6, 7, 8])


def test_field_shapes_and_ranges():
    field = _small_field()
    torch.manual_seed(1)
    xyz = torch.rand(33, 3) * 3 - 1.5
    for progress in (None, 0.0, 0.3, 0.99):
        sigma, feats = field.query(xyz, progress=progress)
        assert sigma.shape == (33,) and bool((sigma >= 0).all()) and sigma.dtype == torch.float32
        assert feats.shape == (33, field.config.feature_dim)
    d = F.normalize(torch.randn(33, 3), dim=-1)
    rgb = field.color(feats, d)
    assert rgb.shape == (33, 3) and bool(((rgb >= 0) & (rgb <= 1)).all())
    assert torch.equal(field.density(xyz), field.query(xyz, None)[0])


@pytest.mark.parametrize(
    "density_planes, mlp_density",
    [("none", True), ("shared", True), ("shared", False), ("separate", True), ("separate", False)],
    ids=["reference", "shared", "shared-planes", "separate", "separate-planes"],
)
def test_field_forward_is_the_method_md_architecture(density_planes, mlp_density):
    """u = [f * w, xn]; h = ReLU(L2(ReLU(L1 u))); o = L4(ReLU(L3 [u, h])); sigma = softplus(o0 - 10) * 25
    (the reference), or softplus(o0 + sum(f * w) - 10) * 25 with shared density planes, or
    softplus(o0 + sum(g) - 10) * 25 with separate ones (g their VM features summed over components,
    no curriculum), o0 left out without mlp_density (the planes' density alone);
    rgb = sigmoid(C2 ReLU(C1 [SH3(d), o1:28, d, PE2(d)]))."""
    field = _small_field(seed=3, density_planes=density_planes, mlp_density=mlp_density)
    torch.manual_seed(4)
    xyz = torch.rand(9, 3) * 3 - 1.5
    d = F.normalize(torch.randn(9, 3), dim=-1)
    p = 0.3
    xn = 2 * (xyz - AABB[0]) / (AABB[1] - AABB[0]) - 1
    f = field.planes(xn) * field.curriculum.weights(p)
    u = torch.cat([f, xn], -1)
    h = F.relu(field.l2(F.relu(field.l1(u))))
    o = field.l4(F.relu(field.l3(torch.cat([u, h], -1))))
    planes_sum = 0
    if density_planes == "shared":
        planes_sum = f.sum(-1)
    elif density_planes == "separate":
        planes_sum = field.grid["density"](xn).sum(-1)
    sigma_ref = F.softplus((o[:, 0] if mlp_density else 0) + planes_sum - 10) * 25
    sigma, feats = field.query(xyz, progress=p)
    # softplus(x) ~ e^x at x ~ -10: sigma's relative error is o0's absolute one, F32_MLP's few 1e-6
    assert torch.allclose(sigma, sigma_ref, rtol=1e-5, atol=1e-7)
    assert torch.allclose(feats, o[:, 1:], atol=F32_MLP)  # was 1e-6, below the reordering bound
    view = torch.cat([sh_basis(d, 3), feats, d, positional_encoding(d, 2)], -1)
    assert view.shape[1] == 16 + 27 + 3 + 12 == field.c1.in_features
    rgb_ref = torch.sigmoid(field.c2(F.relu(field.c1(view))))
    assert torch.allclose(field.color(feats, d), rgb_ref, atol=F32_MLP)  # was 1e-6: 58 inputs, see F32_MLP


def test_shared_density_sums_the_first_density_channels_of_each_product():
    """density_planes shared with density_channels k < channels: the density is softplus(sum over the
    three plane x line products of their first k channels - 10) * 25 (mlp_density off), so the other
    channels carry appearance alone: changing them moves the features, never the density."""
    field = _small_field(seed=5, density_planes="shared", mlp_density=False, density_channels=1)
    torch.manual_seed(6)
    xyz = torch.rand(11, 3) * 3 - 1.5
    f = field.planes(field.normalize(xyz)).view(11, 3, 4)  # the products' channels: components first (concatenated)
    sigma, feats = field.query(xyz)
    assert torch.allclose(sigma, F.softplus(f[:, :, 0].sum(-1) - 10) * 25, rtol=1e-5, atol=1e-7)
    with torch.no_grad():
        for factor in field.planes.factors:  # every plane and line: channels 1-3 only
            factor[:, 1:] += 1.0
    sigma2, feats2 = field.query(xyz)
    assert torch.equal(sigma2, sigma)
    assert not torch.allclose(feats2, feats)
    # density_channels >= channels: every channel joins it, as the default's sum
    every = _small_field(seed=5, density_planes="shared", mlp_density=False, density_channels=9)
    assert torch.allclose(every.query(xyz)[0], F.softplus(f.sum((1, 2)) - 10) * 25, rtol=1e-5, atol=1e-7)


def test_linear_over_blocks_is_the_layer_on_the_concatenation():
    """Blocks meet their own weight columns: equal to layer(cat) (a zero block given as None, a
    column-major block as the grid returns it), and blocks that do not cover the inputs are refused."""
    torch.manual_seed(0)
    layer = torch.nn.Linear(9, 5)
    a, b = torch.randn(11, 3), torch.randn(4, 11).t()
    ref = layer(torch.cat([a, torch.zeros(11, 2), b], -1))
    # 9 inputs of ~1 and weights ~0.17: even the worst case n eps sum|w x| = 9 x 6e-8 x 1.2 = 6.5e-7 < 1e-6
    assert torch.allclose(linear_over_blocks(layer, [(a, 3), (None, 2), (b, 4)]), ref, atol=1e-6)
    with pytest.raises(ValueError, match="cover"):
        linear_over_blocks(layer, [(a, 3), (b, 4)])
    # the gradients through the in-place accumulation are those through the concatenation
    w = [torch.randn(11, 3, requires_grad=True), torch.randn(11, 4, requires_grad=True)]
    linear_over_blocks(layer, [(w[0], 3), (None, 2), (w[1], 4)]).square().sum().backward()
    g = [x.grad.clone() for x in w]
    for x in w:
        x.grad = None
    layer(torch.cat([w[0], torch.zeros(11, 2), w[1]], -1)).square().sum().backward()
    assert all(torch.allclose(x.grad, gx, atol=1e-5) for x, gx in zip(w, g))  # gradients ~10: rtol 1e-5 + F32_MLP


@pytest.mark.parametrize("kind", ["rtrf", "tensorf-vm"])
def test_row_blocks_change_nothing_but_speed(monkeypatch, kind):
    """On the CPU, query and color run over blocks of CPU_ROW_BLOCK points: with blocks of 7 points
    (50 points: 7 full blocks and a part), sigma, features, colours and every parameter's gradient
    equal one call over all 50."""
    torch.manual_seed(0)
    extra = {"curriculum_start": 0.0, "curriculum_end": 0.0} if kind == "tensorf-vm" else {}
    field = make_field(FieldConfig(channels=4, mlp_width=16, color_width=16, kind=kind, **extra), AABB, [8, 8, 8])
    xyz, d = torch.rand(50, 3) * 2 - 1, F.normalize(torch.randn(50, 3), dim=-1)

    def run():
        field.zero_grad()
        sigma, feats = field.query(xyz, progress=0.7)
        rgb = field.color(feats, d)
        (sigma.sum() + rgb.square().sum()).backward()
        return [sigma, feats, rgb] + [p.grad.clone() for p in field.parameters() if p.grad is not None]

    whole = run()
    rows, inner = [], rtrf.fields.color.linear_over_blocks  # the colour head's layer, in both kinds
    monkeypatch.setattr(
        rtrf.fields.color,
        "linear_over_blocks",
        lambda layer, bl: rows.append(next(x for x, _ in bl if x is not None).shape[0]) or inner(layer, bl),
    )
    monkeypatch.setattr(rtrf.fields.layers, "CPU_ROW_BLOCK", 7)
    blocks = run()
    assert max(rows) == 7 and 1 in rows  # the colour head saw blocks: 7 x 7 points and 1
    assert len(whole) == len(blocks) > 3
    assert all(torch.allclose(a, b, atol=F32_MLP) for a, b in zip(whole, blocks))  # gradients: sums over 50 points


@pytest.mark.parametrize(
    "kind, extra",
    [("rtrf", {}), ("rtrf", {"feature_frequencies": 2}), ("tensorf-vm", {}), ("rtrf-dynamic", {})],
    ids=["rtrf", "rtrf-feature-pe", "tensorf-vm", "rtrf-dynamic"],
)
@pytest.mark.parametrize("block", [None, 7])
def test_color_of_samples_along_rays_is_the_head_on_each_samples_input(monkeypatch, kind, extra, block):
    """Samples given with their rays (R = 6 directions and times, each sample's ray index) get the
    colour of the whole input per sample, sigmoid(C2 ReLU(C1 [SH3(d), f, d, PE2(d)(, PE2([SH3(d), f]))
    (, t)])) with d and t their ray's, and the same gradients; with CPU blocks of 7 of the 40 samples
    too. The head forms C1's share of the ray's columns once per ray; the two sums differ in order
    only (F32_MLP, gradients summed over 40 samples: 1e-4)."""
    if block is not None:
        monkeypatch.setattr(rtrf.fields.layers, "CPU_ROW_BLOCK", block)
    torch.manual_seed(5)
    if kind == "tensorf-vm":
        extra = {"curriculum_start": 0.0, "curriculum_end": 0.0}
    field = make_field(FieldConfig(channels=4, mlp_width=16, color_width=16, kind=kind, **extra), AABB, [8, 8, 8])
    c = field.config
    d = F.normalize(torch.randn(6, 3), dim=-1)
    t = torch.rand(6) * 2 - 1 if field.dynamic else None
    ray = torch.tensor([0, 0, 1, 2, 2, 2, 5, 3] * 5)
    feats = torch.randn(40, c.feature_dim, requires_grad=True)

    def reference():
        dr, sh = d[ray], sh_basis(d[ray], 3)
        cols = [sh, feats, dr, positional_encoding(dr, 2)]
        if c.feature_frequencies:
            cols.append(positional_encoding(torch.cat([sh, feats], -1), 2))
        if t is not None:
            cols.append(t[ray, None])
        return torch.sigmoid(field.c2(F.relu(field.c1(torch.cat(cols, -1)))))

    def grads(rgb):
        field.zero_grad()
        feats.grad = None
        rgb.square().sum().backward()
        return [feats.grad.clone()] + [p.grad.clone() for p in (field.c1.weight, field.c1.bias, field.c2.weight)]

    rgb_ref = reference()
    g_ref = grads(rgb_ref)
    rgb = field.color(feats, d, t, ray)
    assert rgb.shape == (40, 3) and torch.allclose(rgb, rgb_ref, atol=F32_MLP)
    assert all(torch.allclose(a, b, atol=1e-4) for a, b in zip(grads(rgb), g_ref))
    assert torch.allclose(field.color(feats, d[ray], None if t is None else t[ray]), rgb_ref, atol=F32_MLP)


# Parameter count of the lego reference configuration, derived by hand from method.md:
#   VM grid, C = 48 at 48^3: 3 planes 48 x 48 x 48 = 331,776, 3 lines 48 x 48 = 6,912  -> 338,688
#   mixing MLP, u = 3C + 3 = 147 inputs, width 256, 1 + 27 outputs:
#     L1 147*256 + 256 = 37,888;  L2 256*256 + 256 = 65,792;
#     L3 (147 + 256)*256 + 256 = 103,424;  L4 256*28 + 28 = 7,196                     -> 214,300
#   colour MLP, input SH3 16 + 27 + d 3 + PE2(d) 12 = 58, one hidden layer of 256:
#     C1 58*256 + 256 = 15,104;  C2 256*3 + 3 = 771                                     -> 15,875
#   total 338,688 + 214,300 + 15,875 = 568,863.
# The reference (SynergyNeRF) reports 612,895 = 568,863 + 44,032, and 44,032 = 172 * 256: its lego
# config sets `app_fea_pe: 2`, so its colour MLP (General_MLP) also takes a 2-frequency positional
# encoding of its 43 feature inputs (SH 16 + 27): 2 * 2 * 43 = 172 more inputs to C1 (230 instead of
# 58). method.md's colour-head formula leaves that encoding out; the grid part is identical, which
# the 199^3 figure confirms: 6,005,407 - 44,032 = 5,961,375 is ours at 199^3.
LEGO_PARAMS_48 = 612_895  # the reference's own count at 48^3 (method.md)


def _n_params(module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_field_parameter_count_lego_reference_configuration():
    cfg = FieldConfig(channels=48, mlp_width=256, color_width=256, feature_frequencies=2)
    field = RTRFField(cfg, AABB, [48, 48, 48])
    assert _n_params(field) == LEGO_PARAMS_48
    assert _n_params(field.grid) == 338_688
    field.grid.upsample([199, 199, 199])
    assert _n_params(field) == 6_005_407  # and at 199^3 (method.md)


def test_field_coord_mlp_has_no_grid():
    field = _small_field(use_planes=False)
    assert field.grid is None
    assert not any("grid" in n for n, _ in field.named_parameters())
    assert field.l1.in_features == 3 and field.l3.in_features == 3 + 16
    sigma, feats = field.query(torch.zeros(4, 3), progress=0.3)
    assert sigma.shape == (4,) and feats.shape == (4, 27)
    with pytest.raises(ValueError):
        _small_field(use_planes=False, use_coords=False)


def test_field_before_curriculum_start_skips_the_planes():
    field = _small_field(seed=5)
    torch.manual_seed(6)
    xyz = torch.rand(21, 3) * 3 - 1.5
    zeroed = _small_field(seed=5)
    with torch.no_grad():
        for f in zeroed.grid.factors:
            f.zero_()

    def boom(*a, **k):
        raise AssertionError("the plane branch ran before the curriculum start")

    field.grid.forward = boom
    for p in (0.0, 0.05, 0.1):  # progress <= start: every weight is 0
        s, f = field.query(xyz, progress=p)
        s0, f0 = zeroed.query(xyz, None)
        assert torch.equal(s, s0) and torch.equal(f, f0)
    del field.grid.forward
    # after the start the planes do contribute
    assert not torch.equal(field.query(xyz, progress=0.3)[1], zeroed.query(xyz, progress=0.3)[1])


def test_field_init_xavier_uniform_relu_gain_zero_biases_and_plane_std():
    torch.manual_seed(11)
    field = RTRFField(FieldConfig(channels=48, mlp_width=256, color_width=256), AABB, [48, 48, 48])
    gain = math.sqrt(2.0)
    layers = [field.l1, field.l2, field.l3, field.l4, field.c1, field.c2]
    for layer in layers:
        assert torch.count_nonzero(layer.bias) == 0
        fan_out, fan_in = layer.weight.shape
        bound = gain * math.sqrt(6.0 / (fan_in + fan_out))
        w = layer.weight.detach()
        # statistics of n >= 768 draws from U(-bound, bound) (seed 11): all below 0.95 bound has
        # probability 0.95^768 = 1e-17; the std's relative standard error is sqrt(0.8 / 4n) <= 0.016,
        # so rel 0.1 is 6 of them; the mean's standard error is bound / sqrt(3n): 5 of them allowed
        # (was 0.05 bound, 2.4 standard errors for the 3 x 256 colour layer)
        assert w.abs().max().item() <= bound + 1e-6  # float32 rounding of the bound
        assert w.abs().max().item() > 0.95 * bound  # fills the whole interval
        assert w.std().item() == pytest.approx(bound / math.sqrt(3), rel=0.1)
        assert abs(w.mean().item()) < 5 * bound / math.sqrt(3 * w.numel())
    planes = torch.cat([f.detach().flatten() for f in field.grid.factors])
    # 338,688 normal draws: the std's relative standard error is 1 / sqrt(2n) = 1.2e-3 (0.02 is 16 of
    # them), the mean's 0.1 / sqrt(n) = 1.7e-4 (0.005 is 29 of them)
    assert planes.std().item() == pytest.approx(0.1, rel=0.02)
    assert abs(planes.mean().item()) < 0.005


# ---------------------------------------------------------------------------------------------
# the tensorf-vm baseline and the presets built from the same modules
# ---------------------------------------------------------------------------------------------
def _tensorf(**kw):
    cfg = FieldConfig(
        **{
            "kind": "tensorf-vm",
            "channels": 6,
            "density_channels": 4,
            "color_width": 16,
            "curriculum_start": 0.0,
            "curriculum_end": 0.0,
            **kw,
        }
    )
    torch.manual_seed(0)
    return make_field(cfg, AABB, [5, 6, 7])


def test_tensorf_density_is_the_summed_density_planes_through_the_shifted_softplus():
    """tensorf-vm's sigma equals softplus(sum over components and channels of plane x line + shift)
    x distance scale, computed here from the factors by hand in float64; features come from the
    appearance planes through the bias-free basis; gradients reach both grids."""
    field = _tensorf()
    xyz = (torch.rand(64, 3, dtype=torch.float64) * 3 - 1.5).float()
    sigma, feats = field.query(xyz)
    xn = field.normalize(xyz)
    dens = field.grid["density"]
    total = torch.zeros(64, dtype=torch.float64)
    for i, comp in enumerate(dens.components):
        a = dens._sample(dens.factors[2 * i].double(), xn.double(), comp[0])
        b = dens._sample(dens.factors[2 * i + 1].double(), xn.double(), comp[1])
        total += (a * b).sum(0)  # _sample gives (C, N)
    ref = F.softplus(total - 10.0) * 25.0
    # float32 sums of 12 products ~0.01 (error ~1e-8) through softplus ~ e^x: relative error ~1e-8; rtol 1e-5
    assert torch.allclose(sigma.double(), ref, rtol=1e-5, atol=1e-9)
    assert feats.shape == (64, 27) and field.basis.bias is None
    (sigma.sum() + field.color(feats, F.normalize(torch.randn(64, 3), dim=-1)).sum()).backward()
    for name in ("density", "appearance"):
        assert all(f.grad is not None and torch.isfinite(f.grad).all() for f in field.grid[name].factors)


def test_tensorf_parameter_count_and_upsampling_of_both_grids():
    """Parameters: density VM (C_d per factor) + appearance VM (C_a) + basis + colour head; upsampling
    resizes both grids; no mixing MLP exists."""
    field = _tensorf()
    res = [5, 6, 7]
    planes = res[0] * res[1] + res[0] * res[2] + res[1] * res[2]
    lines = res[2] + res[1] + res[0]
    grid_params = (4 + 6) * (planes + lines)
    head = field.c1.weight.numel() + field.c1.bias.numel() + field.c2.weight.numel() + field.c2.bias.numel()
    assert _n_params(field) == grid_params + 3 * 6 * 27 + head
    assert not hasattr(field, "l1")
    field.grid.upsample([9, 9, 9])
    assert all(g.resolution == [9, 9, 9] for g in field.grid.values())
    assert torch.isfinite(field.grid.smoothness()) and torch.isfinite(field.grid.l1())


def test_tensorf_refuses_a_curriculum_and_unknown_kinds_are_refused():
    with pytest.raises(ValueError, match="curriculum"):
        _tensorf(curriculum_start=0.1, curriculum_end=0.5)
    with pytest.raises(ValueError, match="unknown field kind"):
        make_field(FieldConfig(kind="nerf"), AABB, [4, 4, 4])


@pytest.mark.parametrize("preset", ["rtrf", "rtrf-paper", "tensorf-vm", "coord-mlp", "rtrf-no-curriculum"])
def test_every_method_preset_builds_trains_a_step_and_round_trips(preset, tmp_path):
    """Each preset of the method and its baselines is a configuration of the same modules: it
    builds a SceneModel, one optimiser step on random rays is finite, and save/load gives the
    same rendering; rtrf-paper has the reference's 612,895 parameters at 48^3."""
    from pipeline.config import load_config
    from rtrf.model import SceneModel, load_model, save_model
    from rtrf.rays import Rays

    cfg = load_config(preset).model
    res = [48, 48, 48] if preset == "rtrf-paper" else [8, 8, 8]
    model = SceneModel(cfg, AABB, res, "white", [8, 8, 8], max_samples=32)
    if preset == "rtrf-paper":
        assert _n_params(model.field) == 612_895
    if preset == "coord-mlp":
        assert model.field.grid is None
    o = torch.tensor([[0.0, 0.0, 4.0]]).repeat(16, 1)
    d = F.normalize(torch.randn(16, 3) * 0.1 + torch.tensor([0.0, 0.0, -1.0]), dim=-1)
    out = model.render(Rays.make(o, d), progress=0.6)
    out.rgb.sum().backward()
    assert torch.isfinite(out.rgb).all()
    assert all(p.grad is None or torch.isfinite(p.grad).all() for p in model.parameters())
    save_model(tmp_path / "m.pt", model)
    again, _ = load_model(tmp_path / "m.pt")
    with torch.no_grad():
        # the same weights through the same code: equal but for thread scheduling of float32 sums
        assert torch.allclose(again.render(Rays.make(o, d)).rgb, model.render(Rays.make(o, d)).rgb, atol=1e-6)


@pytest.mark.parametrize("old, new", [(True, "shared"), (False, "none")])
def test_a_model_saved_with_plane_density_loads_as_density_planes(old, new):
    """Models written before `density_planes` replaced the boolean `plane_density` rebuild the same
    field: true was the mixing planes' sum (shared), false the MLP's density alone (none)."""
    from rtrf.model import SceneModel

    model = SceneModel(FieldConfig(channels=2, mlp_width=8, color_width=8), AABB, [4, 4, 4], "white", [4, 4, 4])
    args = model.constructor_args()
    fc = {k: v for k, v in args["field_config"].items() if k != "density_planes"}
    again = SceneModel.from_args({**args, "field_config": {**fc, "plane_density": old}})
    assert again.field.config.density_planes == new
    assert again.field.config == FieldConfig(**{**fc, "density_planes": new})


def test_a_field_without_any_density_is_refused_by_name():
    """mlp_density off needs the planes' density: the config says which keys to set."""
    with pytest.raises(ValueError, match="mlp_density.*density_planes: shared or separate"):
        FieldConfig(mlp_density=False, density_planes="none").validate()
    with pytest.raises(ValueError, match="density_planes must be one of shared, separate, none, got 'sepärate'"):
        FieldConfig(density_planes="sepärate").validate()
    with pytest.raises(ValueError, match="use_planes: true"):
        FieldConfig(mlp_density=False, use_planes=False).validate()
    FieldConfig(mlp_density=False).validate()
