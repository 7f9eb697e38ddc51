"""Pin the Field protocol (rtrf.fields), its one registry of kinds, and the Rays and Sampler the
renderers take: every registered kind implements the protocol, static fields refuse a time, the
registry is what the config accepts, and the times of rays reach the field in every renderer."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from pipeline.config import load_config
from pipeline.errors import PipelineError
from rtrf.background import ConstantBackground
from rtrf.fields import FIELD_KINDS, Field, FieldConfig, field_kinds, make_field
from rtrf.fields.rtrf import RTRFField
from rtrf.rays import Rays
from rtrf.render import ray_weights, render_chunked, render_marching, render_rays, render_segment
from rtrf.sampling import Sampler

BOX = torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
TINY = {"channels": 4, "density_channels": 3, "mlp_width": 16, "color_width": 16}
# Each registered static kind in a configuration it accepts (tensorf-vm has no curriculum), and the
# coord-mlp baseline, which is the rtrf kind without planes. (The dynamic kinds, which need times,
# have the same protocol tests in test_dynamic_field.py.)
CONFIGS = {kind: FieldConfig(**TINY, kind=kind) for kind, cls in FIELD_KINDS.items() if not cls.dynamic}
CONFIGS["tensorf-vm"] = FieldConfig(**TINY, kind="tensorf-vm", curriculum_start=0.0, curriculum_end=0.0)
CONFIGS["coord-mlp"] = FieldConfig(**TINY, kind="rtrf", use_planes=False)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _points(n=13, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(n, 3, generator=g) * 2 - 1, F.normalize(torch.randn(n, 3, generator=g), dim=-1)


@pytest.mark.parametrize("name", list(CONFIGS))
def test_every_kind_implements_the_protocol(name):
    """density (N,) float32 >= 0, forward (sigma (N,), rgb (N, 3) in [0, 1]) with the same sigma,
    query/color as the renderer calls them, t=None accepted, the occupancy density of a static
    field is its density, and the regularisers exist exactly when the field has grids."""
    torch.manual_seed(0)
    field = make_field(CONFIGS[name], BOX, [5, 6, 7])
    assert isinstance(field, Field) and not field.dynamic
    x, d = _points()
    sigma = field.density(x, None)
    assert sigma.shape == (13,) and sigma.dtype == torch.float32 and bool((sigma >= 0).all())
    s, rgb = field(x, d, t=None)
    assert torch.equal(s, sigma) and rgb.shape == (13, 3) and bool(((rgb >= 0) & (rgb <= 1)).all())
    q, feats = field.query(x, None, progress=0.7)
    assert q.shape == (13,) and feats.shape == (13, field.config.feature_dim)
    assert field.color(feats, d, None).shape == (13, 3)
    assert torch.equal(field.occupancy_density(x), sigma)
    assert torch.equal(field.normalize(BOX), BOX)  # the box is already [-1, 1]^3
    has_grid = field.grid is not None
    assert has_grid == (name != "coord-mlp") == bool(field.grid_parameters())
    for term in (field.smoothness(), field.l1_penalty()):
        assert (term is not None) == has_grid and (term is None or bool(torch.isfinite(term)))
    field.upsample([7, 8, 9])  # a no-op without grids
    assert field.density(x).shape == (13,)


@pytest.mark.parametrize("name", list(CONFIGS))
def test_static_fields_refuse_a_time(name):
    """A static field given times raises a ValueError that names the kind and says it takes t=None:
    at density, forward, query and color, and through the renderer from Rays with times."""
    field = make_field(CONFIGS[name], BOX, [5, 6, 7])
    x, d = _points()
    t = torch.zeros(13)
    match = f"{CONFIGS[name].kind!r} field is static: it takes t=None"
    for call in (
        lambda: field.density(x, t),
        lambda: field(x, d, t),
        lambda: field.query(x, t),
        lambda: field.color(field.query(x)[1], d, t),
    ):
        with pytest.raises(ValueError, match=match):
            call()
    rays = Rays.make(torch.tensor([[0.0, 0.0, 3.0]]), torch.tensor([[0.0, 0.0, -1.0]]), times=0.5)
    with pytest.raises(ValueError, match=match):
        render_rays(field, ConstantBackground((1.0, 1.0, 1.0)), rays, Sampler(0.1))


def test_the_registry_is_what_the_config_accepts(monkeypatch):
    """Every registered kind passes config validation, an unknown kind is refused naming every valid
    one, and a kind added to the registry is accepted without touching the config code."""
    assert field_kinds() == tuple(FIELD_KINDS) and "rtrf" in field_kinds() and "tensorf-vm" in field_kinds()
    for kind in field_kinds():
        assert load_config(overrides=[("model.kind", kind)]).model.kind == kind
    with pytest.raises(PipelineError) as e:
        load_config(overrides=[("model.kind", "nerf")])
    assert "model.kind" in str(e.value) and all(kind in e.value.hint for kind in field_kinds())
    monkeypatch.setitem(FIELD_KINDS, "test-kind", RTRFField)
    assert load_config(overrides=[("model.kind", "test-kind")]).model.kind == "test-kind"
    with pytest.raises(
        ValueError, match="unknown field kind 'nerf': use one of rtrf, tensorf-vm, rtrf-dynamic, hexplane, test-kind"
    ):
        make_field(FieldConfig(kind="nerf"), BOX, [4, 4, 4])


def test_rays_validate_shapes_and_broadcast_bounds():
    """Rays name the tensor whose shape is wrong; Rays.make turns one near/far/time into one per ray;
    indexing keeps every tensor's rows together."""
    o, d = torch.zeros(4, 3), F.normalize(torch.ones(4, 3), dim=-1)
    n4 = torch.zeros(4)
    for bad, name in [
        (lambda: Rays(torch.zeros(4, 2), d, n4, n4), "origins"),
        (lambda: Rays(o, torch.zeros(3, 3), n4, n4), "directions"),
        (lambda: Rays(o, d, torch.zeros(4, 1), n4), "near"),
        (lambda: Rays(o, d, n4, torch.zeros(5)), "far"),
        (lambda: Rays(o, d, n4, n4, torch.zeros(3)), "times"),
    ]:
        with pytest.raises(ValueError, match=f"Rays.{name} must be"):
            bad()
    rays = Rays.make(o, d, 0.5, math.inf, times=torch.linspace(-1, 1, 4))
    assert rays.near.tolist() == [0.5] * 4 and rays.far.tolist() == [math.inf] * 4 and rays.times.shape == (4,)
    assert Rays.make(o, d).times is None and len(rays) == 4
    part = rays[torch.tensor([3, 1])]
    assert len(part) == 2 and part.times.tolist() == [1.0, rays.times[1].item()]


def test_sampler_validates_and_marching_refuses_jitter():
    """A step must be positive and finite and the cap at least 1; the marching renderer samples slot
    centres and refuses a jittering sampler."""
    for bad in (dict(step=0.0), dict(step=math.inf), dict(step=0.1, max_samples=0)):
        with pytest.raises(ValueError, match="Sampler"):
            Sampler(**bad)
    field = make_field(CONFIGS["rtrf"], BOX, [5, 5, 5])
    rays = Rays.make(torch.tensor([[0.0, 0.0, 3.0]]), torch.tensor([[0.0, 0.0, -1.0]]))
    jittered = Sampler(0.1).jittered(torch.Generator().manual_seed(0))
    assert jittered.jitter and not Sampler(0.1).jitter
    with pytest.raises(ValueError, match="without jitter"):
        render_marching(field, ConstantBackground((1.0, 1.0, 1.0)), rays, jittered)


class _TimeField(Field):
    """A dynamic test field: sigma = 1 + t everywhere (per world unit), colour (1 + t) / 2 grey."""

    dynamic = True

    def __init__(self) -> None:
        super().__init__(FieldConfig(kind="time-test"), BOX)
        self.grid = None

    def query(self, x, t=None, *, progress=None):
        assert t is not None and t.shape == (x.shape[0],)
        return 1 + t, torch.zeros(x.shape[0], 1)

    def color(self, features, d, t=None, ray=None):
        t = t if ray is None else t[ray]  # the rays' times, at their samples
        return ((1 + t) / 2)[:, None].expand(-1, 3)


def test_ray_times_reach_the_field_in_every_renderer():
    """Rays straight through the box (length 2) at times t in [-1, 1] through a field with
    sigma = 1 + t and grey (1 + t) / 2: every renderer sees each ray's own time, so the opacity is
    1 - exp(-2 (1 + t)) and the colour over black is that opacity times (1 + t) / 2.

    Tolerances: render_rays and ray_weights sum 20 float32 terms of at most 0.2 (about 1e-6 of
    rounding); the marching renderer stops a ray below transmittance 1e-3 (its documented
    truncation); render_segment normalises by the opacity, leaving the colour exactly (1 + t) / 2."""
    field, black = _TimeField(), ConstantBackground((0.0, 0.0, 0.0))
    t = torch.linspace(-1, 1, 9)
    o = torch.stack([torch.linspace(-0.8, 0.8, 9), torch.zeros(9), torch.full((9,), 3.0)], -1)
    d = torch.tensor([[0.0, 0.0, -1.0]]).repeat(9, 1)
    rays = Rays.make(o, d, times=t)
    acc = 1 - torch.exp(-2 * (1 + t))
    rgb = (acc * (1 + t) / 2)[:, None].expand(-1, 3)
    dense = render_rays(field, black, rays, Sampler(0.1))
    torch.testing.assert_close(dense.acc, acc, atol=1e-5, rtol=0)
    torch.testing.assert_close(dense.rgb, rgb, atol=1e-5, rtol=0)
    w, _, _ = ray_weights(field, rays, Sampler(0.1))
    torch.testing.assert_close(w.sum(-1), acc, atol=1e-5, rtol=0)
    march = render_chunked(field, black, rays, Sampler(0.1), chunk=4)
    torch.testing.assert_close(march.acc, acc, atol=1e-3, rtol=0)
    torch.testing.assert_close(march.rgb, rgb, atol=1e-3, rtol=0)
    seg = render_segment(field, Rays.make(o, d, 2.0, 4.0, times=t))
    torch.testing.assert_close(seg, ((1 + t) / 2)[:, None].expand(-1, 3), atol=1e-6, rtol=0)
    sigma, colour = field(o, d, t)
    assert torch.equal(sigma, 1 + t) and torch.equal(colour[:, 0], (1 + t) / 2)
