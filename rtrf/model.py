"""A trained scene: the field, its background and its occupancy grid, saved without pickled code."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .background import CONTRACTED, make_background
from .cameras import Cameras
from .contraction import CONTRACTED_EXTENT
from .fields import FieldConfig, make_field
from .occupancy import OccupancyGrid
from .rays import Rays
from .render import RenderOutput, render_chunked, render_rays
from .sampling import Sampler

CHECKPOINT_FORMAT = "rtrf-model-v1"


class SceneModel(nn.Module):
    """Field + background + occupancy grid over one box, with the sampling step it renders at.

    resolution: grid vertices per spatial axis (3 ints; a dynamic field adds its time axis) or per
        grid axis (`Field.grid_resolution`'s 4 for a dynamic field, as checkpoints store them).
    step_ratio: sample spacing as a fraction of the mean grid cell size (reference: 0.5).
    max_samples: cap on the samples across the box's diagonal (sets the finest step).
    background: `rtrf.background.make_background`'s kind; "contracted" also makes the field one over
        all of space (`Field.contracted`).
    outer_samples: with a contracted field, the samples of a ray behind
        the box (`rtrf.sampling.Sampler`); a bounded field samples the box only and ignores it.
    """

    def __init__(
        self,
        field_config: FieldConfig,
        aabb: torch.Tensor,
        resolution: list[int],
        background: str,
        occupancy_resolution: list[int],
        step_ratio: float = 0.5,
        max_samples: int = 1024,
        outer_samples: int = 0,
    ) -> None:
        super().__init__()
        self.field = make_field(field_config, aabb, resolution)
        self.field.contracted = background == CONTRACTED
        self.background_kind = background
        self.background = make_background(background)
        self.occupancy = OccupancyGrid(aabb, occupancy_resolution, outer_samples if self.field.contracted else 0)
        self.step_ratio = step_ratio
        self.max_samples = max_samples
        self.outer_samples = outer_samples
        self.resolution = (
            self.field.grid_resolution(list(resolution), 0.0) if len(resolution) == 3 else list(resolution)
        )

    @property
    def aabb(self) -> torch.Tensor:
        return self.field.aabb

    @property
    def step(self) -> float:
        """Sample spacing along rays in the box, world units: step_ratio x the mean grid cell size
        there (a contracted field's grid spans twice the box)."""
        size = (self.aabb[1] - self.aabb[0]).cpu()
        extent = size * (CONTRACTED_EXTENT if self.field.contracted else 1.0)
        cells = extent / (torch.tensor(self.resolution[:3], dtype=torch.float32) - 1)
        step = float(cells.mean()) * self.step_ratio
        diag = float(size.norm())
        return max(step, diag / self.max_samples)

    @property
    def sampler(self) -> Sampler:
        """The evaluation sampler: slot centres every `step`, at most `max_samples`, behind the box
        `outer_samples` for a contracted field, empty cells of the occupancy grid skipped
        (`.jittered(generator)` for training)."""
        outer = self.outer_samples if self.field.contracted else 0
        return Sampler(self.step, self.max_samples, self.occupancy, outer_samples=outer)

    def refine_occupancy(self, threshold: float) -> str:
        """Replace the occupancy grid by its `OccupancyGrid.refined` one (after training, for
        rendering), judged at alpha `threshold`; what was done, in words. Two grids are kept: a
        dynamic field's (its cells are judged at every vertex of the time axis, 16 to 24 of them,
        so refining would cost that many times a static field's refinement) and one the training
        never updated (every cell occupied: it knows nothing of the field, and refining it would
        evaluate the field all over the box)."""
        before = self.occupancy
        if self.field.dynamic:
            return "kept as trained (a dynamic field's is judged at every time vertex)"
        if bool(before.occupied.all()):
            return "kept as trained (never updated: every cell occupied)"
        self.occupancy = before.refined(self.field.occupancy_density, self.step, threshold)
        shape = "x".join(str(n) for n in self.occupancy.occupied.shape)
        return (
            f"refined to {shape} cells for rendering: {self.occupancy.box_fraction():.1%} of the box "
            f"occupied (the training grid's {before.box_fraction():.1%})"
        )

    def set_resolution(self, resolution: list[int]) -> None:
        self.field.upsample(resolution)
        self.resolution = list(resolution)

    def render(
        self,
        rays: Rays,
        sampler: Sampler | None = None,
        progress: float | None = None,
        background_rgb: torch.Tensor | None = None,
        distortion: bool = False,
    ) -> RenderOutput:
        """Render R rays with gradients (`rtrf.render.render_rays`): sampler None is `self.sampler`;
        progress: training progress for the curriculum (None: evaluation); background_rgb: (R, 3)
        colours behind the rays instead of the background model's (training on masked data);
        distortion: also each ray's distortion loss."""
        return render_rays(
            self.field,
            self.background,
            rays,
            self.sampler if sampler is None else sampler,
            progress,
            background_rgb,
            distortion,
        )

    @torch.no_grad()
    def render_camera(
        self, cameras: Cameras, i: int, chunk: int = 16384, time: float | None = None
    ) -> dict[str, np.ndarray]:
        """Render camera i at `time` (field time in [-1, 1]; None for a static field): rgb (H, W, 3),
        depth (H, W) (expected distance x opacity, world units along the ray), median_depth (H, W)
        (where the opacity reaches 1/2; 0 where it does not), acc (H, W)."""
        device = self.aabb.device
        o, d = cameras.rays(i, device)
        rays = Rays.make(o, d, float(cameras.near[i]), float(cameras.far[i]), None if time is None else float(time))
        out = render_chunked(self.field, self.background, rays, self.sampler, chunk)
        h, w = int(cameras.height[i]), int(cameras.width[i])
        return {
            "rgb": out.rgb.reshape(h, w, 3).clamp(0, 1).cpu().numpy(),
            "depth": out.depth.reshape(h, w).cpu().numpy(),
            "median_depth": out.median.reshape(h, w).cpu().numpy(),
            "acc": out.acc.reshape(h, w).cpu().numpy(),
        }

    def constructor_args(self) -> dict:
        return {
            "field_config": self.field.config.to_dict(),
            "aabb": self.aabb.cpu().tolist(),
            "resolution": self.resolution,
            "background": self.background_kind,
            "occupancy_resolution": list(self.occupancy.occupied.shape),
            "step_ratio": self.step_ratio,
            "max_samples": self.max_samples,
            "outer_samples": self.outer_samples,
        }

    @staticmethod
    def from_args(args: dict) -> SceneModel:
        a = dict(args)
        fc = dict(a["field_config"])
        if "plane_density" in fc:  # a model saved before density_planes replaced the boolean
            fc["density_planes"] = "shared" if fc.pop("plane_density") else "none"
        a["field_config"] = FieldConfig(**fc)
        a["aabb"] = torch.tensor(a["aabb"])
        return SceneModel(**a)


def torch_bytes(obj) -> bytes:
    """`obj` as `torch.save` writes it. Files are written from these bytes with a plain `write`, so a
    full disk raises OSError (ENOSPC), which callers report as such, where torch's own file writer
    raises a RuntimeError ("unexpected pos ...") that names no cause."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def save_model(path: Path, model: SceneModel, extra: dict | None = None) -> None:
    """Constructor arguments + state_dict (+ JSON-able extras); loads with weights_only=True."""
    Path(path).write_bytes(
        torch_bytes(
            {
                "format": CHECKPOINT_FORMAT,
                "args": model.constructor_args(),
                "state_dict": model.state_dict(),
                "extra": extra or {},
            }
        )
    )


def load_model(path: Path, device: torch.device | str = "cpu") -> tuple[SceneModel, dict]:
    """Rebuild a SceneModel from `save_model`'s file; returns (model, extra)."""
    data = torch.load(path, map_location="cpu", weights_only=True)
    if data.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not an rtrf model file (format {data.get('format')!r})")
    model = SceneModel.from_args(data["args"])
    model.load_state_dict(data["state_dict"])
    return model.to(device), data["extra"]
