"""The whole command's time target: what the stages after training are counted to render, the rates
measured on a field, the training clock they give, and the plan's stages of a run."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from conftest import arc_cameras

from pipeline import stages as registry
from pipeline.config import Config
from pipeline.handoffs import Scene, Views
from pipeline.runs import RunOptions
from pipeline.stages import budget
from pipeline.stages.budget import MIN_TRAIN_SHARE, CommandClock, Rates, Work, later_work
from pipeline.stages.video import path_for
from rtrf.camera_paths import look_at
from rtrf.cameras import Cameras
from rtrf.fields import FieldConfig
from rtrf.model import SceneModel
from rtrf.trainer import RayBank

BOX = torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])


def _scene(n: int, width: int, height: int, turn: float = 2 * np.pi) -> tuple[Scene, Views]:
    """n cameras of width x height pixels spread over `turn` radians about the z axis (the last one
    short of a whole turn), 3 units out, looking at the origin; views 0, 2, .. train, 1, 3, .. are
    held out."""
    c2w = [
        look_at((3 * np.cos(a), 3 * np.sin(a), 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)) for a in np.arange(n) * turn / n
    ]
    cams = Cameras(np.stack(c2w), 19.2, 19.2, width / 2, height / 2, width, height).to_dicts()
    names = [f"v{k}" for k in range(n)]
    scene = Scene(
        names, names, names, [""] * n, "none", "photos", None, BOX.tolist(), np.eye(4).tolist(), [0, 0, 1], cams, []
    )
    train, held = list(range(0, n, 2)), list(range(1, n, 2))
    views = Views([names[i] for i in train], [names[i] for i in held], train, held, "spread", "rest")
    return scene, views


def test_later_work_counts_the_pixels_each_stage_renders(tmp_path):
    """800x600 views, train.max_side 400 and every 2nd of 4 held-out views: 2 x 400x300 rays to
    evaluate; the mesh's training views at 100 px and its 64^3 grid; the default video paths of a
    photo capture (turntable and fly-through, no trajectory file) at 200 px: 2 x frames x 200x150."""
    scene, views = _scene(8, 800, 600)
    cfg = Config()
    cfg.train.max_side, cfg.evaluate.every, cfg.mesh.resolution = 400, 2, 64
    cfg.video.max_side, cfg.video.frames = 200, 10
    cams = scene.camera_set()
    work = later_work(cfg, frozenset({"evaluate", "mesh", "video"}), scene, cams, views, tmp_path, False)
    assert work["evaluate"] == Work(2 * 400 * 300)
    assert work["mesh"] == Work(4 * 100 * 75, 64**3)
    assert work["video"] == Work(2 * 10 * 200 * 150)
    assert later_work(cfg, frozenset({"evaluate"}), scene, cams, views, tmp_path, False).keys() == {"evaluate"}
    cfg.video.max_side = 0  # 0: the training resolution
    assert later_work(cfg, frozenset({"video"}), scene, cams, views, tmp_path, False)["video"] == Work(
        2 * 10 * 400 * 300
    )


def test_a_capture_seen_from_one_side_renders_no_turntable(tmp_path):
    """8 cameras a sixteenth of a turn apart span 78.75 degrees and leave 281.25 unseen: the video
    counts the fly-through alone."""
    scene, views = _scene(8, 800, 600, turn=np.pi / 2)
    cfg = Config()
    cfg.video.max_side, cfg.video.frames = 200, 10
    work = later_work(cfg, frozenset({"video"}), scene, scene.camera_set(), views, tmp_path, False)
    assert work["video"] == Work(10 * 200 * 150)
    path, _, why = path_for("turntable", cfg.video, scene, scene.camera_set(), views, tmp_path, False)
    assert path is None and "281 degrees" in why and "fly-through" in why


def _model() -> SceneModel:
    torch.manual_seed(0)
    return SceneModel(FieldConfig(channels=4, mlp_width=16, color_width=16), BOX, [8, 8, 8], "white", [8, 8, 8])


def _bank() -> RayBank:
    return RayBank.from_images(arc_cameras(2, 16), [np.full((16, 16, 3), 0.5, np.float32)] * 2)


def test_rates_are_measured_on_the_field():
    model = _model()
    bank = _bank()
    clock = CommandClock(0.0, 1.0, {}, model, bank)
    assert len(clock.rays) == 512 and len(clock.points) == budget.PROBE_POINTS  # the bank has 512 rays: all of them
    assert bool(((clock.points >= BOX[0]) & (clock.points <= BOX[1])).all())
    r = Rates.measure(model, clock.rays, clock.points)
    assert r.per_ray > 0 and r.per_point > 0 and math.isfinite(r.per_ray + r.per_point)
    assert r.seconds(Work(1000, 8000)) == pytest.approx(1000 * r.per_ray + 8000 * r.per_point)


def test_the_clock_leaves_the_later_stages_their_time_and_never_drops_below_its_floor(monkeypatch):
    """1e-5 s per ray and 5e-7 per point: 10**6 video rays keep 10 s and a mesh grid of 8 * 10**6
    points 4 s, and the uncounted rest its share of the 150 s target; with 100 s left and 5 s
    trained, the clock is 5 + 100 - 14 - that share.
    With 10 s left the floor, a third of the target, holds and the reason says the command runs over."""
    monkeypatch.setattr(Rates, "measure", staticmethod(lambda model, rays, points: Rates(1e-5, 5e-7)))
    now = [1000.0]
    monkeypatch.setattr(budget.time, "monotonic", lambda: now[0])
    work = {"video": Work(10**6), "mesh": Work(0, 8 * 10**6)}
    clock = CommandClock(1100.0, 150.0, work, _model(), _bank())
    trainer = SimpleNamespace(model=None, elapsed=5.0)
    seconds, why = clock(trainer)
    rest = budget.UNCOUNTED_SHARE * 150.0
    assert seconds == pytest.approx(91.0 - rest) and "video 10 s, mesh 4 s, the rest" in why and "100 s left" in why
    now[0] = 1090.0
    seconds, why = clock(trainer)
    assert seconds == pytest.approx(MIN_TRAIN_SHARE * 150.0) and "run over" in why


def test_the_clock_counts_the_median_of_its_last_probes(monkeypatch):
    """Probes measuring 1e-5, 3e-5 (a busy moment), 1e-5, 2e-5 s per ray: the clock counts the
    median of the last RATE_WINDOW (3), so 10**6 video rays keep 10 s, then 20 s (two probes: their
    mean), then 10 s (the spike outvoted), then 20 s (the median of 3e-5, 1e-5, 2e-5)."""
    assert budget.RATE_WINDOW == 3
    probes = iter([1e-5, 3e-5, 1e-5, 2e-5])
    monkeypatch.setattr(Rates, "measure", staticmethod(lambda model, rays, points: Rates(next(probes), 0.0)))
    monkeypatch.setattr(budget.time, "monotonic", lambda: 1000.0)
    clock = CommandClock(2000.0, 1000.0, {"video": Work(10**6)}, _model(), _bank())
    trainer = SimpleNamespace(model=None, elapsed=0.0)
    reserves = [clock(trainer)[1].split("video ")[1].split(" s")[0] for _ in range(4)]
    assert reserves == ["10", "20", "10", "20"]


def test_a_run_names_the_stages_its_targets_need():
    posed = registry.Plan(Config(), Path("."), "blender")
    assert registry.needed(posed, ["evaluate"]) == {"ingest", "frame", "views", "train", "evaluate"}
    photos = registry.Plan(Config(), Path("."), "photos")
    assert registry.needed(photos, ["report"]) == set(registry.STAGE_NAMES)
    assert registry.needed(photos, ["poses"]) == {"ingest", "poses"}


def test_a_training_time_budget_turns_the_command_budget_off():
    """--time-budget asks for that much training whatever the stages after it take."""
    sets = dict(RunOptions(time_budget=5).overrides())
    assert sets["train.time_budget_s"] == 300.0 and sets["train.command_budget_s"] == 0
    assert "train.command_budget_s" not in dict(RunOptions().overrides())
