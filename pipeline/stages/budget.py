"""The whole command's wall-clock target (`train.command_budget_s`), met by ending training early.

What runs after training is counted before it starts (`later_work`): the rays the evaluate and video
stages render, and the mesh stage's calibration rays and grid vertices. At each occupancy update
the trainer's field is timed on a fixed probe of training rays and box points (`Rates.measure`;
the median of the last RATE_WINDOW probes counts), and the training clock is set so that the
stages after it fit in what is left of the target (`CommandClock`). A slower machine measures
slower rates and so trains for less, but never for less than MIN_TRAIN_SHARE of the target: there
the command runs over rather than train a useless field.
What the count leaves out (image metrics, video encoding, the mesh's photo colours, the report,
the estimate's own error) gets UNCOUNTED_SHARE of the target; BENCHMARKS.md compares the estimates
with the stages' measured times.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
import torch

from rtrf.cameras import Cameras, pixel_count, views_at
from rtrf.mesh.views import CALIBRATION_MAX_SIDE
from rtrf.model import SceneModel
from rtrf.rays import Rays
from rtrf.render import MarchPlan, render_chunked

from ..config import Config
from ..handoffs import Scene, Views
from .video import video_rays

MIN_TRAIN_SHARE = 1 / 3
"""The command budget never cuts the training clock below this share of the budget."""
UNCOUNTED_SHARE = 0.08
"""The share of the target held back for the work the count leaves out (what the module's docstring
lists): on the fox's default command that came to 30-70 s of its 900 (BENCHMARKS.md, twentieth
session), and with 45 s held back the command ended 12 s inside its 900 (twenty-fifth session): 72 s
covers the most measured."""
PROBE_RAYS, PROBE_RUNS = 16384, 8
"""The render rate is measured on PROBE_RAYS training rays, one chunk of `SceneModel.render_camera`
(so that its fixed costs per chunk count as in a render), in PROBE_RUNS runs of consecutive pixels
spread evenly through the bank: rows of the images, as coherent as a camera's rays (rays strided
one by one through the bank measured 1.5 times slower on the fox than its held-out views render)."""
PROBE_POINTS = 65536
"""Points drawn uniformly in the box the density rate is measured on."""
RATE_WINDOW = 3
"""The clock uses the median of the rates its last RATE_WINDOW probes measured: one probe's time
swings by a third on a busy machine (the fox's command, twenty-sixth session: 24 us per ray at its
last update against 18-21 at the three before, which cut its training by 65 s), and the field's
cost changes little between updates once the grid has shed its fog."""


@dataclass(frozen=True)
class Work:
    """What one stage after training asks of the field: rays rendered, and the vertices of a grid
    (the mesh's), each counted as a density query: the field is queried only in the occupied cells,
    but the fill, marching cubes and smoothing pass over the whole grid (on the fox this estimates
    about half the stage's time: BENCHMARKS.md, twentieth session)."""

    rays: int = 0
    points: int = 0


def later_work(
    config: Config, stages: frozenset[str] | None, scene: Scene, cams: Cameras, views: Views, image_dir, dynamic: bool
) -> dict[str, Work]:
    """The work of the stages among `stages` (None: every stage) that render the trained field:
    evaluate (the held-out views it scores), mesh (its calibration views and grid), video (its
    paths' frames); `image_dir`: the image stage's entry (a posed dataset's render path lies there)."""
    stages = frozenset({"evaluate", "mesh", "video"}) if stages is None else stages
    work = {}
    if "evaluate" in stages:
        work["evaluate"] = Work(
            pixel_count(views_at(cams, views.heldout_index[:: config.evaluate.every], config.train.max_side))
        )
    if "mesh" in stages:
        calibration = pixel_count(views_at(cams, views.train_index, CALIBRATION_MAX_SIDE))
        work["mesh"] = Work(calibration, config.mesh.resolution**3)
    if "video" in stages:
        video = replace(config.video, max_side=config.video.max_side or config.train.max_side)
        work["video"] = Work(video_rays(video, scene, cams, views, image_dir, dynamic))
    return work


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


@dataclass(frozen=True)
class Rates:
    """A field's measured costs: seconds per rendered ray (its evaluation sampler) and per density
    query."""

    per_ray: float
    per_point: float

    @staticmethod
    @torch.no_grad()
    def measure(model: SceneModel, rays: Rays, points: torch.Tensor) -> Rates:
        """Each timed on one run, once what a stage pays once is paid: the dilation of the
        occupancy grid that the marching renderer skips empty space with (memoised until the grid
        changes, so every frame of a stage finds it made)."""

        def seconds(work) -> float:
            _synchronize(model.aabb.device)
            t0 = time.perf_counter()
            work()
            _synchronize(model.aabb.device)
            return time.perf_counter() - t0

        sampler = model.sampler
        MarchPlan.of(sampler, rays)  # makes the dilated grid, which the render below then finds memoised
        per_ray = seconds(lambda: render_chunked(model.field, model.background, rays, sampler)) / len(rays)
        per_point = seconds(lambda: model.field.occupancy_density(points)) / len(points)
        return Rates(per_ray, per_point)

    def seconds(self, work: Work) -> float:
        return work.rays * self.per_ray + work.points * self.per_point

    @staticmethod
    def median(rates: list[Rates]) -> Rates:
        """Each cost's median over `rates` (at least one)."""
        return Rates(float(np.median([r.per_ray for r in rates])), float(np.median([r.per_point for r in rates])))


class CommandClock:
    """The Trainer's `clock`: the training clock that leaves the stages after training their
    estimated time before `deadline` (a time.monotonic() value, `target_s` after the command began)."""

    def __init__(self, deadline: float, target_s: float, work: dict[str, Work], model: SceneModel, rays) -> None:
        self.deadline, self.target_s, self.work = deadline, target_s, work
        device = model.aabb.device
        n, run = len(rays.rgb), PROBE_RAYS // PROBE_RUNS
        starts = torch.linspace(0, max(n - run, 0), PROBE_RUNS).long()
        idx = torch.unique(starts[:, None] + torch.arange(min(run, n)))  # sorted, each ray once
        self.rays = rays.batch(idx.to(device))
        lo, hi = model.aabb
        u = torch.rand(PROBE_POINTS, 3, generator=torch.Generator().manual_seed(0)).to(device)
        self.points = lo + u * (hi - lo)
        self.measured: list[Rates] = []  # the last RATE_WINDOW probes' rates, newest last

    def __call__(self, trainer) -> tuple[float, str]:
        self.measured = (self.measured + [Rates.measure(trainer.model, self.rays, self.points)])[-RATE_WINDOW:]
        rates = Rates.median(self.measured)
        reserve = {name: rates.seconds(w) for name, w in self.work.items()}
        reserve["the rest"] = UNCOUNTED_SHARE * self.target_s
        left = self.deadline - time.monotonic()
        floor = MIN_TRAIN_SHARE * self.target_s
        clock = max(trainer.elapsed + left - sum(reserve.values()), floor)
        kept = ", ".join(f"{name} {s:.0f} s" for name, s in reserve.items())
        why = (
            f"{left:.0f} s left of the command's {self.target_s:.0f} s budget, kept for {kept} "
            f"({rates.per_ray * 1e6:.0f} us per ray, the median of the last {len(self.measured)} probes)"
        )
        if clock == floor:
            why += f"; never below {MIN_TRAIN_SHARE:.0%} of the budget, so the command will run over"
        return clock, why
