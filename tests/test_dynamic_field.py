"""The dynamic kinds of the Field protocol (`rtrf-dynamic`, `hexplane`): shapes, required times,
the time axis of the grid and its schedule, the space-time smoothness against a hand-computed
value, occupancy as the maximum over time, the stiff and extreme cases on the time axis, training
on rays with times, and the exact resume of a dynamic checkpoint."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from conftest import arc_cameras, train_until
from conftest import tiny_train_config as _cfg

from rtrf.background import ConstantBackground
from rtrf.cameras import Cameras
from rtrf.encoding import HEXPLANE_COMPONENTS, FactorisedGrid
from rtrf.fields import FIELD_KINDS, Field, FieldConfig, make_field
from rtrf.model import SceneModel
from rtrf.rays import Rays, field_time
from rtrf.render import render_rays
from rtrf.sampling import Sampler
from rtrf.trainer import RayBank, Trainer

BOX = torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
TINY = {
    "channels": 4,
    "density_channels": 3,
    "mlp_width": 16,
    "color_width": 16,
    "time_cells_init": 4,
    "time_cells_final": 6,
}
DYNAMIC = {
    "rtrf-dynamic": FieldConfig(**TINY, kind="rtrf-dynamic"),
    "hexplane": FieldConfig(**TINY, kind="hexplane", curriculum_start=0.0, curriculum_end=0.0),
}

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _points(n=13, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (
        torch.rand(n, 3, generator=g) * 2 - 1,
        F.normalize(torch.randn(n, 3, generator=g), dim=-1),
        torch.rand(n, generator=g) * 2 - 1,
    )


def test_the_dynamic_kinds_are_every_registered_dynamic_kind():
    assert sorted(k for k, cls in FIELD_KINDS.items() if cls.dynamic) == sorted(DYNAMIC)


@pytest.mark.parametrize("name", list(DYNAMIC))
def test_dynamic_kinds_implement_the_protocol(name):
    """density (N,) >= 0, forward's sigma equal to it, rgb (N, 3) in [0, 1], query/color as the
    renderer calls them; the grid spans (x, y, z, t) with time_cells_init time vertices, and the
    regularisers are finite."""
    torch.manual_seed(0)
    field = make_field(DYNAMIC[name], BOX, [5, 6, 7])
    assert isinstance(field, Field) and field.dynamic
    x, d, t = _points()
    sigma = field.density(x, t)
    assert sigma.shape == (13,) and sigma.dtype == torch.float32 and bool((sigma >= 0).all())
    s, rgb = field(x, d, t)
    assert torch.equal(s, sigma) and rgb.shape == (13, 3) and bool(((rgb >= 0) & (rgb <= 1)).all())
    q, feats = field.query(x, t, progress=0.7)
    assert q.shape == (13,) and feats.shape == (13, field.config.feature_dim)
    assert field.color(feats, d, t).shape == (13, 3)
    grids = [m for m in field.modules() if isinstance(m, FactorisedGrid)]
    assert grids and all(g.components == HEXPLANE_COMPONENTS and g.resolution == [5, 6, 7, 4] for g in grids)
    for term in (field.smoothness(), field.l1_penalty()):
        assert bool(torch.isfinite(term))
    field.upsample([7, 8, 9, 6])
    assert all(g.resolution == [7, 8, 9, 6] for g in grids) and field.density(x, t).shape == (13,)
    with pytest.raises(ValueError, match="this grid spans 4 axes"):
        field.upsample([7, 8, 9])


@pytest.mark.parametrize("name", list(DYNAMIC))
def test_dynamic_kinds_require_times(name):
    """Without times a dynamic field raises a ValueError naming itself and asking for them: at
    density, forward, query, color and the occupancy grid's default, and through the renderer."""
    field = make_field(DYNAMIC[name], BOX, [5, 6, 7])
    x, d, t = _points()
    match = f"the {name!r} field is dynamic: it needs times"
    for call in (
        lambda: field.density(x),
        lambda: field(x, d),
        lambda: field.query(x),
        lambda: field.color(field.query(x, t)[1], d),
    ):
        with pytest.raises(ValueError, match=match):
            call()
    rays = Rays.make(torch.tensor([[0.0, 0.0, 3.0]]), torch.tensor([[0.0, 0.0, -1.0]]))
    with pytest.raises(ValueError, match=match):
        render_rays(field, ConstantBackground((1.0, 1.0, 1.0)), rays, Sampler(0.1))


def test_time_enters_the_mixing_mlp_raw():
    """Without planes the dynamic RTRF field's only time input is the raw t of u = [t, xn]: the
    density at one point differs between two times; with planes on, its first layer has 3C + 1 + 3
    inputs and the colour head one more than the static field's."""
    torch.manual_seed(0)
    field = make_field(FieldConfig(**{**TINY, "use_planes": False}, kind="rtrf-dynamic"), BOX, [5, 5, 5])
    x, _, _ = _points()
    a, b = field.density(x, torch.full((13,), -0.5)), field.density(x, torch.full((13,), 0.5))
    assert not torch.allclose(a, b)
    dyn = make_field(DYNAMIC["rtrf-dynamic"], BOX, [5, 5, 5])
    static = make_field(FieldConfig(**TINY), BOX, [5, 5, 5])
    assert dyn.l1.in_features == 3 * 4 + 1 + 3 == static.l1.in_features + 1
    assert dyn.c1.in_features == static.c1.in_features + 1


def test_time_vertices_grow_linearly_over_the_upsample_steps():
    """grid_resolution appends round(init + stage (final - init)) time vertices: 16 -> 24 over 7
    upsamples gives 16, 17, 18, 19, 21, 22, 23, 24 (16 + 8k/7 rounded); a static field adds none."""
    field = make_field(FieldConfig(kind="rtrf-dynamic", channels=2, mlp_width=8, color_width=8), BOX, [3, 3, 3])
    got = [field.grid_resolution([3, 4, 5], k / 7)[3] for k in range(8)]
    assert got == [16, 17, 18, 19, 21, 22, 23, 24]
    assert make_field(FieldConfig(channels=2), BOX, [3, 3, 3]).grid_resolution([3, 4, 5], 0.5) == [3, 4, 5]
    with pytest.raises(ValueError, match="time_cells_final"):
        make_field(FieldConfig(kind="rtrf-dynamic", time_cells_init=8, time_cells_final=6), BOX, [3, 3, 3])
    with pytest.raises(ValueError, match="time_cells_init"):
        make_field(FieldConfig(kind="rtrf-dynamic", time_cells_init=1), BOX, [3, 3, 3])


def test_space_time_smoothness_against_a_hand_computed_value():
    """One channel, resolution (x, y, z, t) = (2, 2, 2, 3). All factors zero except:
    the XY plane (H = y, W = x) [[0, 2], [0, 2]]: differences along x are 2, 2 -> mean square 4,
    along y 0; and the ZT plane (H = t, W = z) [[0, 0], [1, 1], [3, 3]]: differences along t are
    1, 1, 2, 2 -> mean square (1 + 1 + 4 + 4) / 4 = 2.5, along z 0.
    Unweighted: 4 + 2.5 = 6.5; with the time axis weighted 2.5: 4 + 2.5 x 2.5 = 10.25. The field's
    smoothness uses its config's time_smoothness_weight (2.5 by default)."""
    field = make_field(
        FieldConfig(kind="rtrf-dynamic", channels=1, mlp_width=8, color_width=8, time_cells_init=3, time_cells_final=3),
        BOX,
        [2, 2, 2],
    )
    grid = field.grid
    assert [tuple(f.shape) for f in grid.factors][:2] == [(1, 1, 2, 2), (1, 1, 3, 2)]
    with torch.no_grad():
        for f in grid.factors:
            f.zero_()
        grid.factors[0].copy_(torch.tensor([[0.0, 2.0], [0.0, 2.0]]).view(1, 1, 2, 2))
        grid.factors[1].copy_(torch.tensor([[0.0, 0.0], [1.0, 1.0], [3.0, 3.0]]).view(1, 1, 3, 2))
    # sums of squared differences of small integers, scaled by binary fractions: exact in float32,
    # so rel 1e-6 is loose (here and below)
    assert grid.smoothness().item() == pytest.approx(6.5, rel=1e-6)
    assert grid.smoothness({3: 2.5}).item() == pytest.approx(10.25, rel=1e-6)
    assert field.config.time_smoothness_weight == 2.5
    assert field.smoothness().item() == pytest.approx(10.25, rel=1e-6)


@pytest.mark.parametrize("name", list(DYNAMIC))
def test_occupancy_density_is_the_maximum_over_the_time_vertices(name):
    torch.manual_seed(1)
    field = make_field(DYNAMIC[name], BOX, [5, 6, 7])
    x, _, _ = _points(50)
    times = torch.linspace(-1, 1, 4)  # time_cells_init = 4 vertices
    assert torch.equal(field.occupancy_times(), times)
    manual = torch.stack([field.density(x, torch.full((50,), float(t))) for t in times]).amax(0)
    assert torch.equal(field.occupancy_density(x), manual)


def test_a_static_config_builds_no_time_planes():
    """The static kinds' grids span 3 axes only (no factor over axis 3) and their SceneModel
    resolution has 3 entries; the dynamic one's 4."""
    for cfg in (
        FieldConfig(channels=2),
        FieldConfig(kind="tensorf-vm", channels=2, curriculum_start=0.0, curriculum_end=0.0),
    ):
        model = SceneModel(cfg, BOX, [5, 5, 5], "white", [4, 4, 4])
        grids = [m for m in model.modules() if isinstance(m, FactorisedGrid)]
        assert grids and all(g.n_axes == 3 and not g.has_time for g in grids)
        assert all(3 not in axes for g in grids for comp in g.components for axes in comp)
        assert all(f.ndim == 4 and f.shape[-1] in (1, 5) for g in grids for f in g.factors)
        assert model.resolution == [5, 5, 5]
    assert SceneModel(DYNAMIC["rtrf-dynamic"], BOX, [5, 5, 5], "white", [4, 4, 4]).resolution == [5, 5, 5, 4]


# -- stiff and extreme cases on the time axis ------------------------------------------------------
def _grads_finite(module) -> bool:
    return all(bool(torch.isfinite(p.grad).all()) for p in module.parameters() if p.grad is not None)


@pytest.mark.parametrize("name", list(DYNAMIC))
@pytest.mark.parametrize("t_end", [-1.0, 1.0])
def test_extreme_times_at_the_ends_of_the_range(name, t_end):
    """t = -1 and t = 1 exactly (the first and last time vertex, align_corners=True): density and
    colour finite, the gradient of every parameter finite and the time planes' reached."""
    torch.manual_seed(2)
    field = make_field(DYNAMIC[name], BOX, [5, 6, 7])
    x, d, _ = _points()
    t = torch.full((13,), t_end)
    sigma, rgb = field(x, d, t)
    assert bool(torch.isfinite(sigma).all() & torch.isfinite(rgb).all())
    (sigma.sum() + rgb.sum()).backward()
    assert _grads_finite(field)
    assert any(p.grad is not None and bool(p.grad.abs().sum() > 0) for p in field.grid_parameters())


@pytest.mark.parametrize("name", list(DYNAMIC))
def test_extreme_all_rays_at_one_time_render_with_finite_gradients(name):
    """A batch whose rays all share one time renders finite colours with finite gradients."""
    torch.manual_seed(3)
    field = make_field(DYNAMIC[name], BOX, [5, 6, 7])
    n = 32
    o = torch.tensor([[0.0, 0.0, 3.0]]).repeat(n, 1)
    d = F.normalize(torch.randn(n, 3) * 0.2 + torch.tensor([0.0, 0.0, -1.0]), dim=-1)
    out = render_rays(
        field, ConstantBackground((1.0, 1.0, 1.0)), Rays.make(o, d, times=0.25), Sampler(0.1), progress=0.6
    )
    assert bool(torch.isfinite(out.rgb).all())
    out.rgb.sum().backward()
    assert _grads_finite(field)


# -- training on rays with times -----------------------------------------------------------------
def _cameras(n, size=12) -> Cameras:
    return arc_cameras(n, size)


def _timed_images(times01, size=12) -> list[np.ndarray]:
    """A colour gradient whose blue channel is the capture time in [0, 1]: the scene changes with time."""
    u = np.linspace(0, 1, size)
    return [
        np.stack(np.broadcast_arrays(u[None, :], u[:, None], np.full((size, size), t)), -1).astype(np.float32)
        for t in times01
    ]


def _dynamic_bank(times01) -> RayBank:
    times01 = np.asarray(times01, np.float32)
    return RayBank.from_images(_cameras(len(times01)), _timed_images(times01), field_time(times01))


def _model(kind="rtrf-dynamic", seed=0) -> SceneModel:
    torch.manual_seed(seed)
    return SceneModel(DYNAMIC[kind], BOX, [8, 8, 8], "white", [8, 8, 8], 0.5, 64)


def test_raybank_carries_the_times_of_its_images_into_batches():
    bank = _dynamic_bank([0.0, 0.5, 1.0])
    assert bank.times.shape == (3 * 144,) and torch.equal(bank.times[[0, 144, 431]], torch.tensor([-1.0, 0.0, 1.0]))
    rays = bank.batch(torch.tensor([0, 200, 431]))
    assert torch.equal(rays.times, torch.tensor([-1.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match="2 times for 3 images"):
        RayBank.from_images(_cameras(3), _timed_images([0, 0.5, 1]), np.zeros(2))


def test_trainer_refuses_a_mismatch_of_field_and_times():
    with pytest.raises(ValueError, match="dynamic: its training rays need times"):
        Trainer(_model(), _cfg(), RayBank.from_images(_cameras(2), _timed_images([0, 1])))
    static = SceneModel(FieldConfig(channels=2, mlp_width=8, color_width=8), BOX, [8, 8, 8], "white", [8, 8, 8])
    with pytest.raises(ValueError, match="static: its training rays must not carry times"):
        Trainer(static, _cfg(), _dynamic_bank([0, 1]))
    with pytest.raises(ValueError, match="need one time each"):
        Trainer(_model(), _cfg(), _dynamic_bank([0, 1]), eval_set=(_cameras(2), _timed_images([0, 1])))


@pytest.mark.parametrize("kind", list(DYNAMIC))
def test_a_tiny_dynamic_run_learns(kind):
    """80 steps on four views at four times, the held-out log view rendered at its own time: the
    mean loss of the last 10 steps is below that of the first 10, the grids reach the last scheduled
    resolution with 6 time vertices, and the held-out PSNR is finite."""
    times = [0.0, 1 / 3, 2 / 3, 1.0]
    bank = _dynamic_bank(times)
    logs = []
    cams = _cameras(4)
    tr = Trainer(
        _model(kind),
        _cfg(iters=80, eval_every=40, checkpoint_every=10**9, batch_rays=128),
        bank,
        eval_set=(cams.subset([1]), [_timed_images([times[1]])[0]]),
        eval_times=field_time(np.array([times[1]])),
        log_fn=logs.append,
    )
    tr.train()
    losses = [r["loss"] for r in logs if r.get("loss") is not None]
    assert len(losses) == 80 and np.mean(losses[-10:]) < np.mean(losses[:10])
    assert tr.model.resolution == [12, 12, 12, 6]
    held = [r["heldout_psnr"] for r in logs if "heldout_psnr" in r]
    assert held and all(math.isfinite(v) for v in held)


def test_extreme_a_single_training_time_trains_finite():
    """Every training image at one time, t = 1 exactly (the end of the range): the run finishes
    with every parameter finite and no skipped step, occupancy updates included."""
    tr = Trainer(_model(), _cfg(iters=30, occupancy_at=[0.3, 0.6]), _dynamic_bank([1.0, 1.0, 1.0]))
    tr.train()
    assert tr.skipped == 0
    assert all(bool(torch.isfinite(v).all()) for v in tr.model.state_dict().values() if v.is_floating_point())


def test_resume_of_a_dynamic_checkpoint_reproduces_the_model(tmp_path):
    """40 steps in one go vs 20, a checkpoint (its 4-axis resolution), a fresh Trainer on a
    differently seeded model, 20 more: the same parameters, occupancy and resolution."""
    bank = _dynamic_bank([0.0, 0.5, 1.0])
    model_a = _model()
    Trainer(model_a, _cfg(), bank).train()

    tb = Trainer(_model(), _cfg(), bank)
    train_until(tb, 20)
    tb.save_checkpoint(tmp_path / "dyn.pt")
    assert len(tb.model.resolution) == 4

    model_c = _model(seed=123)
    tc = Trainer(model_c, _cfg(), bank)
    assert tc.load_checkpoint(tmp_path / "dyn.pt") and tc.step == 20
    tc.train()
    assert model_c.resolution == model_a.resolution == [12, 12, 12, 6]
    sa, sc = model_a.state_dict(), model_c.state_dict()
    assert sa.keys() == sc.keys()
    for k in sa:
        if sa[k].is_floating_point():
            assert torch.allclose(sa[k], sc[k], atol=1e-6), k  # a resume replays the same float32 steps: rounding only
        else:
            assert torch.equal(sa[k], sc[k]), k


def test_mesh_of_a_dynamic_model_reads_the_density_at_its_time():
    """occupied_density at a time is the field's density at that time (in occupied cells); a mesh at
    a time refuses photo colours and refinement, whose photos show other times."""
    from rtrf.mesh.trained import ModelMeshOptions
    from rtrf.mesh.views import occupied_density

    model = _model()
    x, _, _ = _points(20)
    for t in (-1.0, 0.0, 0.5):
        assert torch.equal(occupied_density(model, t)(x), model.field.density(x, torch.full((20,), t)))
    common = dict(resolution=8, level_alpha=None, min_component_fraction=0.0, max_faces=None, fill_radius=0.0, smooth=0)
    ModelMeshOptions(**common, refine=0.0, colors="field", time=0.0)
    for bad in (dict(refine=0.0, colors="photos"), dict(refine=0.01, colors="field")):
        with pytest.raises(ValueError, match="colors 'field' and refine 0"):
            ModelMeshOptions(**common, **bad, time=0.0)


def test_dynamic_field_with_separate_density_planes_spans_space_and_time():
    """density_planes: separate on the space-time field: its density planes are HexPlane's too (4 axes,
    the time vertices of the upsample schedule), the density varies with t through them alone
    (mlp_density off), and every factor of both grids gets a gradient."""
    cfg = FieldConfig(
        kind="rtrf-dynamic", channels=2, density_channels=3, mlp_width=8, color_width=8,
        density_planes="separate", mlp_density=False, time_cells_init=4, time_cells_final=6,
    )  # fmt: skip
    torch.manual_seed(0)
    field = make_field(cfg, BOX, [5, 5, 5])
    dens = field.grid["density"]
    assert dens.components == HEXPLANE_COMPONENTS and dens.resolution == [5, 5, 5, 4] and dens.out_dim == 3
    x, t = torch.rand(16, 3) * 2 - 1, torch.linspace(-1, 1, 16)
    with torch.no_grad():  # with mlp_density off the density is the density planes' alone: it moves with t
        assert not torch.allclose(field.query(x, t, progress=0.5)[0], field.query(x, torch.zeros(16), progress=0.5)[0])
    field.zero_grad()
    s, feats = field.query(x, t, progress=0.5)
    (s.sum() + feats.sum()).backward()
    assert all(f.grad is not None for name in ("planes", "density") for f in field.grid[name].factors)
    field.upsample(field.grid_resolution([7, 7, 7], 1.0))
    assert dens.resolution == [7, 7, 7, 6] and field.grid["planes"].resolution == [7, 7, 7, 6]


def test_a_dynamic_model_keeps_its_training_grid_and_a_static_one_is_refined():
    """`refine_occupancy` leaves a dynamic model's grid (judged at every time vertex, refining would
    cost that many static refinements) and a grid never updated (all occupied), and doubles the
    cells per axis of a static one's that was."""
    dynamic = _model()
    dynamic.occupancy.occupied[0] = False
    grid = dynamic.occupancy
    assert "kept" in dynamic.refine_occupancy(1e-2) and dynamic.occupancy is grid
    static = SceneModel(FieldConfig(channels=2, mlp_width=8, color_width=8), BOX, [8, 8, 8], "white", [8, 8, 8])
    grid = static.occupancy
    assert "never updated" in static.refine_occupancy(1e-2) and static.occupancy is grid
    static.occupancy.occupied[0] = False
    assert "refined to 16x16x16" in static.refine_occupancy(1e-2)
    assert list(static.occupancy.occupied.shape) == [16, 16, 16]
