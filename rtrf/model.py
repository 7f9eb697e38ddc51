"""A trained scene: the field, its background and its occupancy grid, saved without pickled code."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .cameras import Cameras
from .field import ConstantBackground, DirectionalBackground, FieldConfig, make_field
from .occupancy import OccupancyGrid
from .render import RenderOutput, render_chunked, render_rays

BACKGROUND_COLORS = {"white": (1.0, 1.0, 1.0), "black": (0.0, 0.0, 0.0)}
CHECKPOINT_FORMAT = "rtrf-model-v1"


def make_background(kind: str) -> nn.Module:
    """"white"/"black": constant (masked data); "learned": a direction MLP (unmasked captures)."""
    if kind in BACKGROUND_COLORS:
        return ConstantBackground(BACKGROUND_COLORS[kind])
    if kind == "learned":
        return DirectionalBackground()
    raise ValueError(f"unknown background {kind!r}: use white, black or learned")


class SceneModel(nn.Module):
    """Field + background + occupancy grid over one box, with the sampling step it renders at.

    step_ratio: sample spacing as a fraction of the mean grid cell size (reference: 0.5).
    """

    def __init__(self, field_config: FieldConfig, aabb: torch.Tensor, resolution: list[int],
                 background: str, occupancy_resolution: list[int], step_ratio: float = 0.5,
                 max_samples: int = 1024) -> None:
        super().__init__()
        self.field = make_field(field_config, aabb, resolution)
        self.background_kind = background
        self.background = make_background(background)
        self.occupancy = OccupancyGrid(aabb, occupancy_resolution)
        self.step_ratio = step_ratio
        self.max_samples = max_samples
        self.resolution = list(resolution)

    @property
    def aabb(self) -> torch.Tensor:
        return self.field.aabb

    @property
    def step(self) -> float:
        """Sample spacing along rays, world units: step_ratio x the mean grid cell size."""
        size = (self.aabb[1] - self.aabb[0]).cpu()
        cells = size / (torch.tensor(self.resolution, dtype=torch.float32) - 1)
        step = float(cells.mean()) * self.step_ratio
        diag = float(size.norm())
        return max(step, diag / self.max_samples)

    def set_resolution(self, resolution: list[int]) -> None:
        if self.field.grid is not None:
            self.field.grid.upsample(resolution)
        self.resolution = list(resolution)

    def render(self, origins, dirs, progress=None, jitter=False, generator=None, near=0.0,
               far=math.inf, background_rgb=None, distortion=False) -> RenderOutput:
        """Render rays (R, 3); near, far: one value or (R,), world units; background_rgb: (R, 3)
        colours behind the rays instead of the background model's (training on masked data);
        distortion: also each ray's distortion loss (`rtrf.render.render_rays`)."""
        return render_rays(self.field, self.background, origins, dirs, self.step, self.occupancy,
                           progress, jitter, generator, max_samples=self.max_samples, near=near, far=far,
                           background_rgb=background_rgb, distortion=distortion)

    @torch.no_grad()
    def render_camera(self, cameras: Cameras, i: int, chunk: int = 16384) -> dict[str, np.ndarray]:
        """Render camera i: rgb (H, W, 3), depth (H, W) (expected distance x opacity, world units
        along the ray), median_depth (H, W) (where the opacity reaches 1/2; 0 where it does not), acc (H, W)."""
        device = self.aabb.device
        o, d = cameras.rays(i, device)
        out = render_chunked(self.field, self.background, o, d, self.step, self.occupancy, chunk,
                             near=float(cameras.near[i]), far=float(cameras.far[i]), max_samples=self.max_samples)
        h, w = int(cameras.height[i]), int(cameras.width[i])
        return {"rgb": out.rgb.reshape(h, w, 3).clamp(0, 1).cpu().numpy(),
                "depth": out.depth.reshape(h, w).cpu().numpy(),
                "median_depth": out.median.reshape(h, w).cpu().numpy(),
                "acc": out.acc.reshape(h, w).cpu().numpy()}

    def constructor_args(self) -> dict:
        return {"field_config": self.field.config.to_dict(), "aabb": self.aabb.cpu().tolist(),
                "resolution": self.resolution, "background": self.background_kind,
                "occupancy_resolution": list(self.occupancy.occupied.shape),
                "step_ratio": self.step_ratio, "max_samples": self.max_samples}

    @staticmethod
    def from_args(args: dict) -> "SceneModel":
        a = dict(args)
        a["field_config"] = FieldConfig(**a["field_config"])
        a["aabb"] = torch.tensor(a["aabb"])
        return SceneModel(**a)


def save_model(path: Path, model: SceneModel, extra: dict | None = None) -> None:
    """Constructor arguments + state_dict (+ JSON-able extras); loads with weights_only=True."""
    torch.save({"format": CHECKPOINT_FORMAT, "args": model.constructor_args(),
                "state_dict": model.state_dict(), "extra": extra or {}}, path)


def load_model(path: Path, device: torch.device | str = "cpu") -> tuple[SceneModel, dict]:
    """Rebuild a SceneModel from `save_model`'s file; returns (model, extra)."""
    data = torch.load(path, map_location="cpu", weights_only=True)
    if data.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not an rtrf model file (format {data.get('format')!r})")
    model = SceneModel.from_args(data["args"])
    model.load_state_dict(data["state_dict"])
    return model.to(device), data["extra"]
