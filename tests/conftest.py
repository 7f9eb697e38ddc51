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


TINY_SETS = (
    "train.batch_rays=256",
    "train.max_samples=24",
    "train.upsample_at=[]",
    "train.occupancy_at=[]",
    "train.voxels_init=13824",
    "train.voxels_final=13824",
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


class Helpers:
    run_main = staticmethod(run_main)
    stage_actions = staticmethod(stage_actions)
    committed_entries = staticmethod(committed_entries)
    tmp_leftovers = staticmethod(tmp_leftovers)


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
