"""Shared fixtures for the pipeline tests: small procedural captures and helpers that read what a
run printed and what it left in its output folder."""

from __future__ import annotations

import contextlib
import io
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

STAGE_LINE = re.compile(r"^\[(\w+)\] (?:(reused) \(\w+\)|running: (.*))$")


@dataclass
class CliResult:
    code: int
    out: str
    err: str


def run_main(argv) -> CliResult:
    """`pipeline.cli.main(argv)` with its stdout and stderr (progress bars included) captured."""
    from pipeline.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return CliResult(code, out.getvalue(), err.getvalue())


def stage_actions(text: str) -> dict[str, tuple[str, str]]:
    """Stage name -> ("ran", reason) or ("reused", "") from the `[stage] ...` lines a run printed."""
    actions = {}
    for line in text.splitlines():
        m = STAGE_LINE.match(line.strip())
        if m:
            name, reused, reason = m.groups()
            actions[name] = ("reused", "") if reused else ("ran", reason)
    return actions


def committed_entries(out: Path, stage: str) -> list[Path]:
    """Cache entries of `stage` that were committed (have a manifest)."""
    return sorted((Path(out) / "cache" / stage).glob("*/manifest.json"))


def tmp_leftovers(out: Path) -> list[Path]:
    """Anything left in the cache's temporary folder."""
    tmp = Path(out) / "cache" / ".tmp"
    return sorted(tmp.iterdir()) if tmp.exists() else []


TINY_TRAINING = (
    "train.batch_rays=256",
    "train.max_samples=24",
    "train.upsample_at=[]",
    "train.occupancy_at=[]",
    "train.voxels_init=13824",
    "train.voxels_final=13824",
)
"""Cheap training steps: few rays with few samples, one fixed 24^3 grid (no grid upsampling or
occupancy updates, each of which costs seconds on a CPU)."""

TINY_SETS = (
    *TINY_TRAINING,
    "train.lr_grid=0.1",
    "train.lr_net=0.01",
    "train.eval_views=1",
    "train.max_side=48",
    "mesh.resolution=16",
    "video.frames=2",
    "video.max_side=32",
    "video.depth=false",
)
"""Tiny training for the runs whose point is not the field itself: no grid upsampling or occupancy
updates (each costs seconds on a CPU), few rays with few samples, learning rates high enough that
the density forms a surface within 20 steps, a coarse mesh, a two-frame low-resolution video."""


def as_sets(*items: str) -> list[str]:
    """`--set` before each KEY=VALUE: the command-line form of a list of overrides."""
    return [arg for item in items for arg in ("--set", item)]


def fast_run_argv(capture, out, outputs: str, *sets: str) -> list[str]:
    """`run CAPTURE --out OUT --preset fast --views 4 --outputs OUTPUTS`, then `--set` before each
    of `sets`."""
    head = ["run", str(capture), "--out", str(out), "--preset", "fast", "--views", "4", "--outputs", outputs]
    return head + as_sets(*sets)


def run_killed_at(argv, kill_at: int) -> CliResult:
    """`run_main(argv)` with the Trainer raising KeyboardInterrupt (as Ctrl-C would) when it
    reaches step `kill_at`."""
    import pipeline.stages.train as train_mod

    class KilledTrainer(train_mod.Trainer):
        def _loss(self, progress):
            if self.step == kill_at:
                raise KeyboardInterrupt
            return super()._loss(progress)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(train_mod, "Trainer", KilledTrainer)
        return run_main(argv)


def arc_cameras(n: int = 2, size: int = 16):
    """`n` pinhole cameras of size x size pixels (focal length 1.2 size, centred principal point)
    3 units from the z axis and 1 above the origin, looking at it, spread over a quarter turn."""
    import numpy as np

    from rtrf.camera_paths import look_at
    from rtrf.cameras import Cameras

    c2w = [
        look_at((3 * np.cos(a), 3 * np.sin(a), 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
        for a in np.linspace(0, np.pi / 2, n)
    ]
    return Cameras(np.stack(c2w), size * 1.2, size * 1.2, size / 2, size / 2, size, size)


class StopTraining(Exception):
    pass


def train_until(trainer, step: int) -> None:
    """Run `trainer.train()` and stop it right after step `step`, as a kill would (its progress
    callback raises StopTraining)."""

    def stop(tr, rec):
        if tr.step == step:
            raise StopTraining

    with pytest.raises(StopTraining):
        trainer.train(progress_bar=stop)


def tiny_train_config(**kw):
    """Tiny run (8^3 -> 12^3 grid) with the default schedule points unless a test sets its own; the
    steps alone set the schedule (no time budget) unless a test sets one."""
    from rtrf.trainer import TrainConfig

    base = dict(
        iters=40,
        time_budget_s=0.0,
        batch_rays=64,
        voxels_init=8**3,
        voxels_final=12**3,
        log_every=1,
        eval_every=10**9,
        checkpoint_every=20,
        seed=3,
    )
    base.update(kw)
    return TrainConfig(**base)


class Helpers:
    run_main = staticmethod(run_main)
    stage_actions = staticmethod(stage_actions)
    committed_entries = staticmethod(committed_entries)
    tmp_leftovers = staticmethod(tmp_leftovers)
    run_killed_at = staticmethod(run_killed_at)


@pytest.fixture(scope="session")
def helpers() -> type[Helpers]:
    return Helpers


@pytest.fixture(scope="session")
def blender_capture(tmp_path_factory) -> Path:
    """A small Blender/NeRF-synthetic capture (16 views, 100x75; 10 train, 2 val, 4 test): posed,
    so no structure from motion runs on it."""
    from examples.procedural import make_capture

    return make_capture(
        tmp_path_factory.mktemp("blender") / "capture", n_views=16, width=100, height=75, layout="blender"
    )


@pytest.fixture
def one_torch_thread():
    """One intra-op torch thread: the test machine's 2 cores are shared, and for the tiny tensors
    of the unit tests one thread is many times faster than two contending ones."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
