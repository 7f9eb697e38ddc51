"""The training loop: exact resume, time budgets, checkpoint robustness, the model file and the log."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import torch
from conftest import arc_cameras as _cameras
from conftest import tiny_train_config as _cfg
from conftest import train_until

from rtrf.fields import FieldConfig
from rtrf.model import SceneModel, load_model, save_model
from rtrf.rays import Rays
from rtrf.trainer import CHECKPOINT_FORMAT, DepthBank, RayBank, Trainer, depth_loss

BOX = torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _gradient_images(n=2, size=16) -> list[np.ndarray]:
    u = np.linspace(0, 1, size)
    img = np.stack(np.broadcast_arrays(u[None, :], u[:, None], np.full((size, size), 0.5)), -1)
    return [img.astype(np.float32) for _ in range(n)]


@pytest.fixture(scope="module")
def bank() -> RayBank:
    """Rays through every pixel of a 16x16 coloured gradient seen from 2 cameras (512 rays)."""
    return RayBank.from_images(_cameras(), _gradient_images())


def _model(seed=0, **kw) -> SceneModel:
    torch.manual_seed(seed)
    cfg = FieldConfig(**{"channels": 4, "mlp_width": 16, "color_width": 16, **kw})
    return SceneModel(cfg, BOX, [8, 8, 8], "white", [8, 8, 8], 0.5, 64)


def _losses(logs, after=0):
    return {r["step"]: r["loss"] for r in logs if "loss" in r and r["step"] > after}


def test_exact_resume_matches_uninterrupted_run(bank, tmp_path):
    """40 steps in one go vs 20 steps, save_checkpoint, a fresh Trainer (and a differently seeded
    model), load_checkpoint, 20 more: the final parameters, occupancy grid, resolution and the
    logged losses after step 20 are the same. The uninterrupted run's own step-20 checkpoint resumes
    to the same result too."""
    logs_a = []
    model_a = _model()
    ta = Trainer(model_a, _cfg(), bank, checkpoint_path=tmp_path / "auto.pt", log_fn=logs_a.append)
    ta.train()
    assert ta.step == 40 and (tmp_path / "auto.pt").exists()

    # interrupted run: stop right after step 20, as a kill would
    tb = Trainer(_model(), _cfg(), bank)
    train_until(tb, 20)
    assert tb.step == 20
    tb.save_checkpoint(tmp_path / "manual.pt")

    for ckpt in ("manual.pt", "auto.pt"):
        logs_c = []
        model_c = _model(seed=123)
        tc = Trainer(model_c, _cfg(), bank, log_fn=logs_c.append)
        assert tc.load_checkpoint(tmp_path / ckpt)
        assert tc.step == 20 and tc.progress() == 0.5
        tc.train()
        assert tc.step == 40
        assert model_c.resolution == model_a.resolution == [12, 12, 12]
        sa, sc = model_a.state_dict(), model_c.state_dict()
        assert sa.keys() == sc.keys()
        for k in sa:
            if sa[k].is_floating_point():
                # the resume replays the same float32 operations from the saved state (RNG included):
                # equal but for the order of threaded reductions, ~1e-7 relative a step, which Adam turns
                # into ~1e-7 x lr (<= 0.02) per step over 20 steps: far below 1e-6 (and the losses' 1e-6)
                assert torch.allclose(sa[k], sc[k], atol=1e-6), (ckpt, k)
            else:
                assert torch.equal(sa[k], sc[k]), (ckpt, k)
        la, lc = _losses(logs_a, after=20), _losses(logs_c)
        assert sorted(lc) == list(range(21, 41))
        assert [lc[s] for s in sorted(lc)] == pytest.approx([la[s] for s in sorted(lc)], rel=1e-6, abs=1e-9)


def test_the_limit_reached_first_ends_training(bank):
    """With both limits set, progress is the larger of step / iters and elapsed / budget: a step
    limit far inside the budget ends the run at exactly that step, a budget far inside the step
    limit ends it on the clock, and `stopped_by` names which."""
    tr = Trainer(_model(), _cfg(iters=15, time_budget_s=1e6), bank)
    tr.train()
    assert tr.step == 15 and tr.progress() == 1.0 and tr.stopped_by() == "steps"
    tr = Trainer(_model(), _cfg(iters=10**9, time_budget_s=0.5, checkpoint_every=10**9), bank)
    tr.train()
    assert tr.elapsed >= 0.5 and tr.step < 10**9 and tr.stopped_by() == "time budget"
    tr = Trainer(_model(), _cfg(iters=100, time_budget_s=10.0), bank)
    tr.step, tr.elapsed = 10, 5.0
    assert tr.progress() == pytest.approx(0.5)  # the clock is further along (5 / 10: exact)
    tr.elapsed = 0.5
    assert tr.progress() == pytest.approx(0.1)  # the steps are


def test_time_budget_finishes_on_time_with_events_in_order(bank):
    """time_budget_s = 2: progress reaches 1 at the first step that ends past 2 s of loop time (the
    step before it ended inside the budget), every occupancy update and upsample fires once, in
    schedule order, and none fires before its point on the progress axis."""
    # warm the process up (first-call costs of the kernels) so the budget is spent on training
    Trainer(_model(), _cfg(iters=2, occupancy_at=[], upsample_at=[]), bank).train()
    logs = []
    cfg = _cfg(
        time_budget_s=2.0,
        iters=10**9,
        checkpoint_every=10**9,
        log_every=1,
        occupancy_at=[0.067, 0.133],
        upsample_at=[0.12, 0.17, 0.23, 0.3, 0.37, 0.43, 0.5],
    )
    tr = Trainer(_model(), cfg, bank, log_fn=logs.append)
    t0 = time.perf_counter()
    tr.train()
    wall = time.perf_counter() - t0
    assert tr.progress() == 1.0 and tr.done()
    steps = [r for r in logs if "loss" in r]
    assert steps[-1]["progress"] == 1.0 and steps[-1]["step"] == tr.step
    assert steps[-2]["wall_s"] <= 2.0 < tr.elapsed  # it stopped at the first step past the budget
    # "roughly 2 s": the budget plus one step of this 8^3 model (milliseconds; 1 s allowed for a loaded
    # machine), the wall adding the set-up and the checkpoint writes (6 s allowed)
    assert tr.elapsed < 3.0 and wall < 8.0
    assert [r["progress"] for r in steps] == sorted(r["progress"] for r in steps)
    events = [r for r in logs if "event" in r]
    occ = [r for r in events if r["event"].startswith("occupancy update")]
    ups = [r for r in events if r["event"].startswith("grid upsampled")]
    assert [r["event"].split(":")[0].removesuffix(" skipped") for r in occ] == [
        f"occupancy update {k + 1}" for k in range(len(cfg.occupancy_at))
    ]
    assert len(ups) == len(cfg.upsample_at) and len(events) == len(occ) + len(ups)
    res = [int(r["event"].split("[")[1].split(",")[0]) for r in ups]
    assert res == sorted(res) and res[-1] == 12 and tr.model.resolution == [12, 12, 12]
    for r, point in list(zip(occ, cfg.occupancy_at)) + list(zip(ups, cfg.upsample_at)):
        assert r["wall_s"] / cfg.time_budget_s >= point
    assert [r["step"] for r in events] == sorted(r["step"] for r in events)
    order = [r["event"].split(":")[0].split(" to ")[0].removesuffix(" skipped") for r in events]
    first_up = order.index("grid upsampled")
    assert order.index("occupancy update 2") < first_up + 2  # 0.133 comes between 0.12 and 0.17


def test_truncated_checkpoint_starts_over(bank, tmp_path):
    """A truncated checkpoint, a file of garbage bytes, a missing file and a model file (wrong format)
    make load_checkpoint return False, and the trainer is left untouched (step 0, same parameters)."""
    tr = Trainer(_model(), _cfg(iters=4, occupancy_at=[], upsample_at=[]), bank)
    tr.train()
    path = tmp_path / "checkpoint.pt"
    tr.save_checkpoint(path)
    data = path.read_bytes()
    (tmp_path / "truncated.pt").write_bytes(data[: len(data) // 2])
    (tmp_path / "cut_tail.pt").write_bytes(data[:-100])
    (tmp_path / "garbage.pt").write_bytes(b"not a checkpoint\x00" * 50)
    (tmp_path / "empty.pt").write_bytes(b"")
    save_model(tmp_path / "model.pt", tr.model)

    fresh = Trainer(_model(seed=9), _cfg(iters=4), bank)
    before = {k: v.clone() for k, v in fresh.model.state_dict().items()}
    for name in ("truncated.pt", "cut_tail.pt", "garbage.pt", "empty.pt", "missing.pt", "model.pt"):
        assert fresh.load_checkpoint(tmp_path / name) is False, name
        assert fresh.step == 0 and fresh.model.resolution == [8, 8, 8]
        for k, v in fresh.model.state_dict().items():
            assert torch.equal(v, before[k]), (name, k)
    assert fresh.load_checkpoint(path) is True and fresh.step == 4


def test_foreign_torch_file_is_not_a_checkpoint(bank, tmp_path):
    """A readable torch file that is not a dict (a saved tensor) is refused with False, not a crash."""
    torch.save(torch.zeros(3), tmp_path / "tensor.pt")
    tr = Trainer(_model(), _cfg(), bank)
    assert tr.load_checkpoint(tmp_path / "tensor.pt") is False


def test_save_model_load_model_round_trip_and_weights_only(bank, tmp_path):
    """After training (upsampled grid, updated occupancy) save_model / load_model rebuilds a model
    that renders bit-identical images; both the model file and the training checkpoint load with
    torch.load(weights_only=True); load_model refuses a training checkpoint."""
    tr = Trainer(_model(), _cfg(iters=12), bank)
    model = tr.train()
    assert model.resolution != [8, 8, 8]
    save_model(tmp_path / "model.pt", model, extra={"psnr": 12.5, "views": [0, 1]})
    loaded, extra = load_model(tmp_path / "model.pt")
    assert extra == {"psnr": 12.5, "views": [0, 1]}
    assert loaded.resolution == model.resolution and loaded.step == model.step
    assert torch.equal(loaded.occupancy.occupied, model.occupancy.occupied)
    cams = _cameras()
    for i in range(len(cams)):
        a, b = model.render_camera(cams, i), loaded.render_camera(cams, i)
        for key in ("rgb", "depth", "acc"):
            assert np.array_equal(a[key], b[key]), key
    data = torch.load(tmp_path / "model.pt", weights_only=True)
    assert data["format"] == "rtrf-model-v1"
    tr.save_checkpoint(tmp_path / "ckpt.pt")
    ckpt = torch.load(tmp_path / "ckpt.pt", weights_only=True)
    assert ckpt["format"] == CHECKPOINT_FORMAT and ckpt["state"]["step"] == 12
    assert not (tmp_path / "ckpt.tmp").exists()  # written atomically via a temporary file
    with pytest.raises(ValueError):
        load_model(tmp_path / "ckpt.pt")


def test_log_records_are_complete_and_finite(bank):
    """Each log record (issue 4, item 7) carries step, wall seconds, loss, training PSNR, rays/s,
    samples per ray and skipped steps, all finite; the held-out PSNR appears at eval steps."""
    logs = []
    eval_set = (_cameras().resized(0.5), [img[::2, ::2] for img in _gradient_images()])
    tr = Trainer(_model(), _cfg(iters=10, log_every=5, eval_every=5), bank, eval_set=eval_set, log_fn=logs.append)
    tr.train()
    recs = [r for r in logs if "loss" in r]
    assert [r["step"] for r in recs] == [5, 10]
    for r in recs:
        for key in ("step", "wall_s", "loss", "psnr", "rays_per_s", "samples_per_ray", "skipped", "heldout_psnr"):
            assert key in r and r[key] is not None and math.isfinite(r[key]), key
        assert r["samples_per_ray"] > 0 and r["rays_per_s"] > 0 and r["skipped"] == 0


def test_rgba_bank_stores_premultiplied_colour_and_alpha():
    """RGBA images give a bank with alpha (N,) and the colour as given (premultiplied); RGB images
    give no alpha."""
    imgs = [
        np.concatenate([img * 0.5, np.full(img.shape[:2] + (1,), 0.5, np.float32)], -1) for img in _gradient_images()
    ]
    bank = RayBank.from_images(_cameras(), imgs)
    assert bank.alpha is not None and bank.alpha.shape == (2 * 16 * 16,) and torch.all(bank.alpha == 0.5)
    assert torch.allclose(bank.rgb, torch.from_numpy(np.stack(imgs)[..., :3].reshape(-1, 3)))  # copied: defaults
    assert RayBank.from_images(_cameras(), _gradient_images()).alpha is None
    assert bank.to("cpu").alpha is not None


def test_random_background_teaches_a_transparent_scene_to_stay_empty():
    """Fully transparent masked images (alpha 0): every batch is composited over a random colour per
    ray, which the render also gets as its background. A field that starts half opaque and white
    (which would match a white background exactly) must clear itself: after 60 steps the mean
    opacity of the training rays is below a tenth of its start. The same start trained on the white
    composite keeps more than half of it (nothing tells it the white is background). The
    distortion loss, which clears uniform fog on its own, is off: this pins the background alone."""
    clear = [np.zeros((16, 16, 4), np.float32) for _ in range(2)]
    white = [np.ones((16, 16, 3), np.float32) for _ in range(2)]
    acc = {}
    for name, images in (("random", clear), ("white", white)):
        model = _model(seed=1)
        with torch.no_grad():
            model.field.l4.bias[0] = 6.0  # softplus(6 - 10) * 25 = 0.45 per unit: half opaque
            model.field.c2.bias.fill_(6.0)  # white: sigmoid(6) ~ 0.998
        bank = RayBank.from_images(_cameras(), images)
        with torch.no_grad():
            start = float(model.render(Rays.make(bank.origins, bank.dirs)).acc.mean())
        assert start > 0.3  # the premise: 0.45 per unit over the box's ~2 units is 1 - e^-0.9 = 0.6
        seen = []
        render = model.render
        model.render = lambda *a, seen=seen, render=render, **kw: (
            seen.append(kw.get("background_rgb")),
            render(*a, **kw),
        )[1]
        Trainer(
            model, _cfg(iters=60, occupancy_at=[], upsample_at=[], lr_net=1e-2, distortion_weight=0.0), bank
        ).train()
        with torch.no_grad():
            acc[name] = float(render(Rays.make(bank.origins, bank.dirs)).acc.mean()) / start
        if name == "random":
            bgs = [b for b in seen if b is not None]
            # uniform random colours: std 1 / sqrt(12) = 0.29, so above 0.1
            assert len(bgs) == 60 and bgs[0].shape == (64, 3) and float(bgs[0].std()) > 0.1
        else:
            assert all(b is None for b in seen)
    assert acc["random"] < 0.1 and acc["white"] > 0.5, acc  # requirements (the docstring's)


def _weights_at(t: torch.Tensor, mass: dict[float, float]) -> torch.Tensor:
    """(1, S) weights with `mass[d]` on the slot nearest each distance d."""
    w = torch.zeros(1, t.shape[1])
    for d, m in mass.items():
        w[0, int(torch.argmin((t[0] - d).abs()))] += m
    return w


def test_depth_loss_is_lowest_with_the_opacity_at_the_point():
    """A ray of 100 slots 0.02 apart whose point is at 1.0 (sigma 0.03): all its opacity at the point
    costs least; the same opacity on fog in front, on a surface behind, or a ray that sees nothing
    cost more; zero weights stay finite; the loss matches its formula on one slot."""
    t = (torch.arange(100) * 0.02 + 0.01)[None]
    delta = torch.full_like(t, 0.02)
    depth = torch.tensor([1.0])
    loss = {
        name: float(depth_loss(_weights_at(t, m), t, delta, depth, 0.03))
        for name, m in {
            "at the point": {1.0: 0.95},
            "fog in front": {0.3: 0.3, 0.6: 0.3, 1.0: 0.35},
            "surface behind": {1.3: 0.95},
            "nothing": {},
        }.items()
    }
    assert loss["at the point"] < min(loss["fog in front"], loss["surface behind"], loss["nothing"]), loss
    assert all(math.isfinite(v) and v >= 0 for v in loss.values())
    one = torch.zeros(1, 100)
    one[0, 49] = 0.5  # t = 0.99
    g = torch.exp(-0.5 * ((t - 1.0) / 0.03) ** 2) / (0.03 * math.sqrt(2 * math.pi))
    expected = float((-torch.log(one + 1e-5) * g * delta).sum())
    # the same float32 formula summed over 100 samples in another order: 100 x 6e-8 = 6e-6 at worst,
    # sqrt(100) x 6e-8 = 6e-7 as a random walk; rel 1e-5 (was 1e-6, at the random-walk estimate itself)
    assert float(depth_loss(one, t, delta, depth, 0.03)) == pytest.approx(expected, rel=1e-5)


def test_depth_bank_rays_end_at_their_points_and_skip_points_outside():
    """Each kept observation gives a unit ray from its camera whose depth reaches the point; points
    outside the box or nearer than the camera's near bound are left out; no observation: None."""
    cams = _cameras().with_bounds(np.array([0.5, 0.5]), np.array([6.0, 6.0]))
    points = np.array([[0.2, 0.1, 0.0], [0.0, -0.5, 0.3], [5.0, 0.0, 0.0]])  # the last: outside
    obs = np.array([[0, 0], [1, 0], [1, 1], [0, 2]])
    b = DepthBank.from_points(cams, points, obs, BOX.numpy())
    assert len(b.depth) == 3
    # float32 unit vectors: a few ulp (6e-8); the ends, o + d t with t up to ~5: ulp 4.8e-7, so 1e-5
    np.testing.assert_allclose(torch.linalg.norm(b.dirs, dim=1).numpy(), 1.0, atol=1e-6)
    ends = (b.origins + b.dirs * b.depth[:, None]).numpy()
    np.testing.assert_allclose(ends, points[[0, 0, 1]], atol=1e-5)
    assert bool((b.far > b.depth).all()) and bool((b.near < b.depth).all())
    near = cams.with_bounds(np.array([5.0, 5.0]), np.array([9.0, 9.0]))
    assert DepthBank.from_points(near, points, obs, BOX.numpy()) is None
    assert DepthBank.from_points(cams, points, np.zeros((0, 2), np.int64), BOX.numpy()) is None


def test_depth_loss_pulls_the_surface_to_the_sparse_points():
    """Grey images from 2 cameras and sparse points on the plane x = 0.3 seen from them: with the depth
    loss, the rays through the points end (median) within 0.12 units of them after 200 steps, and
    less than half as far as the same start trained without it (grey is explained by fog anywhere)."""
    cams = _cameras().with_bounds(np.array([1.0, 1.0]), np.array([6.0, 6.0]))
    grey = [np.full((16, 16, 3), 0.5, np.float32) for _ in range(2)]
    bank = RayBank.from_images(cams, grey)
    yz = np.stack(np.meshgrid(np.linspace(-0.6, 0.6, 7), np.linspace(-0.6, 0.6, 7)), -1).reshape(-1, 2)
    points = np.column_stack([np.full(len(yz), 0.3), yz])
    obs = np.array([(c, p) for c in range(2) for p in range(len(points))])
    depth = DepthBank.from_points(cams, points, obs, BOX.numpy())
    err = {}
    for weight in (0.0, 0.5):
        model = _model(seed=2)
        Trainer(
            model,
            _cfg(
                iters=200,
                occupancy_at=[],
                upsample_at=[],
                lr_net=1e-2,
                depth_weight=weight,
                depth_weight_final=0.5,  # a constant weight (0: the loss is off)
                depth_rays=64,
            ),
            bank,
            depth=depth,
        ).train()
        with torch.no_grad():
            out = model.render(Rays.make(depth.origins, depth.dirs, depth.near, depth.far))
        err[weight] = float((out.depth / out.acc.clamp(min=1e-6) - depth.depth).abs().median())
    assert err[0.5] < min(0.12, 0.5 * err[0.0]), err  # requirements (the docstring's)


def test_the_depth_weight_fades_geometrically(monkeypatch):
    """`faded` runs from its start at progress 0 to its end at 1 through their geometric mean at 0.5,
    holds outside [0, 1], and is its start when the two are equal (0: off); the trainer's depth term
    is that weight times the loss (here 1). Tolerances: a few ulp of the float64 power."""
    from rtrf.schedule import faded

    assert faded(3e-2, 1e-4, 0.0) == pytest.approx(3e-2, rel=1e-12)
    assert faded(3e-2, 1e-4, 1.0) == pytest.approx(1e-4, rel=1e-12)
    assert faded(3e-2, 1e-4, 0.5) == pytest.approx(math.sqrt(3e-2 * 1e-4), rel=1e-12)
    assert faded(3e-2, 1e-4, -1.0) == faded(3e-2, 1e-4, 0.0) and faded(3e-2, 1e-4, 2.0) == faded(3e-2, 1e-4, 1.0)
    assert faded(0.0, 0.0, 0.5) == 0.0 and faded(2e-3, 2e-3, 0.7) == 2e-3
    p = np.linspace(0, 1, 11)
    assert np.all(np.diff([faded(3e-2, 1e-4, x) for x in p]) < 0)

    cams = _cameras().with_bounds(np.array([1.0, 1.0]), np.array([6.0, 6.0]))
    bank = RayBank.from_images(cams, [np.full((16, 16, 3), 0.5, np.float32) for _ in range(2)])
    points = np.array([[0.3, 0.0, 0.0], [0.3, 0.2, -0.1]])
    depth = DepthBank.from_points(cams, points, np.array([[0, 0], [1, 1]]), BOX.numpy())
    cfg = _cfg(iters=10, depth_weight=3e-2, depth_weight_final=1e-4, depth_rays=4)
    trainer = Trainer(_model(), cfg, bank, depth=depth)
    monkeypatch.setattr("rtrf.trainer.depth_loss", lambda *args: torch.tensor(1.0, dtype=torch.float64))
    for progress in (0.0, 0.3, 1.0):
        assert float(trainer._depth_term(progress)) == pytest.approx(faded(3e-2, 1e-4, progress), rel=1e-12)

    from pipeline.stages.train import depth_weight_text  # what the train stage's log says of the fade

    assert depth_weight_text(cfg) == "weight 0.03 falling to 0.0001 by the end"
    assert depth_weight_text(_cfg(depth_weight=2e-3, depth_weight_final=2e-3)) == "weight 0.002 throughout"


def test_distortion_loss_gathers_each_rays_weight():
    """Grey images from 2 cameras (fog anywhere explains grey): after 300 steps with the distortion
    loss (weight 1), the training rays' mean distortion is below half of what the same start reaches
    without it, and the colour fits about as well (mean squared error within 1.2 times)."""
    from rtrf.render import render_rays
    from rtrf.sampling import Sampler

    cams = _cameras().with_bounds(np.array([1.0, 1.0]), np.array([6.0, 6.0]))
    grey = [np.full((16, 16, 3), 0.5, np.float32) for _ in range(2)]
    bank = RayBank.from_images(cams, grey)
    dist, mse = {}, {}
    for weight in (0.0, 1.0):
        model = _model(seed=2)
        Trainer(
            model, _cfg(iters=300, occupancy_at=[], upsample_at=[], lr_net=1e-2, distortion_weight=weight), bank
        ).train()
        with torch.no_grad():
            out = render_rays(
                model.field,
                model.background,
                Rays.make(bank.origins, bank.dirs, bank.near, bank.far),
                Sampler(model.step, occupancy=model.occupancy),
                distortion=True,
            )
        dist[weight] = float(out.distortion.mean())
        mse[weight] = float(((out.rgb - bank.rgb) ** 2).mean())
    assert dist[1.0] < 0.5 * dist[0.0], dist  # requirements (the docstring's)
    assert mse[1.0] < 1.2 * mse[0.0], mse


def test_set_clock_keeps_the_schedule_continuous_and_ends_at_the_new_limit(bank):
    """Setting the clock's limit mid-run leaves progress where it was (nothing fires twice or is
    skipped) and runs it linearly to 1 at the new limit; a limit above time_budget_s is cut to it,
    and one already passed ends training; a checkpoint keeps the limit and where it was set."""
    tr = Trainer(_model(), _cfg(iters=0, time_budget_s=100.0), bank)
    tr.elapsed = 10.0
    assert tr.progress() == pytest.approx(0.1)
    tr.set_clock(50.0)
    assert tr.progress() == pytest.approx(0.1) and tr.clock_s == 50.0
    tr.elapsed = 30.0  # half way from 10 s to 50 s: 0.1 + 0.9 / 2
    assert tr.progress() == pytest.approx(0.55)
    tr.elapsed = 50.0
    assert tr.progress() == 1.0 and tr.done()
    tr.elapsed = 20.0
    tr.set_clock(1e6)
    assert tr.clock_s == 100.0  # time_budget_s caps it
    tr.set_clock(5.0)
    assert tr.done()
    tr = Trainer(_model(), _cfg(iters=40, time_budget_s=0.0), bank)  # steps only: an infinite clock
    tr.step = 10
    assert tr.progress() == pytest.approx(0.25) and math.isinf(tr.clock_s)
    tr.elapsed = 3.0
    tr.set_clock(13.0)  # from 0.25 at 3 s (the steps' progress) to 1 at 13 s
    tr.elapsed = 8.0
    assert tr.progress() == pytest.approx(0.625)
    state = tr.state()
    assert state["clock_s"] == 13.0 and state["clock_from"] == [pytest.approx(0.25), 3.0]


def test_the_clock_callback_runs_after_each_occupancy_update_and_ends_training(bank, tmp_path):
    """`clock` is asked at every occupancy update; its limit ends the run on the clock, the log
    says so with its reason, and a resumed run keeps the limit its checkpoint saved."""
    asked, logs = [], []

    def clock(trainer):
        asked.append(trainer.step)
        return 2.0, "a test's reason"

    # the first update within the first steps, the second half way to the new limit (a second in)
    cfg = _cfg(iters=10**9, time_budget_s=60.0, occupancy_at=[1e-4, 0.5], checkpoint_every=10**9)
    tr = Trainer(_model(), cfg, bank, log_fn=logs.append, clock=clock)
    tr.train()
    assert len(asked) == 2 and tr.stopped_by() == "time budget" and 2.0 <= tr.elapsed < 60.0
    lines = [r["event"] for r in logs if "training clock" in r.get("event", "")]
    assert lines == ["training clock 2 s (was 60): a test's reason", "training clock 2 s: a test's reason"]
    tr.save_checkpoint(tmp_path / "c.pt")
    again = Trainer(_model(), cfg, bank)
    assert again.load_checkpoint(tmp_path / "c.pt") and again.clock_s == 2.0 and again.done()
