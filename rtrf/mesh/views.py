"""The training views rendered small: where each sees the surface, for the level choice, the fill,
and the photos' visibility; and the density a trained model offers the grid."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from ..cameras import Cameras, views_at
from .grid import DensityFn

if TYPE_CHECKING:
    from ..model import SceneModel

CALIBRATION_MAX_SIDE = 100
"""Longest side (pixels) at which the training views are rendered for the surface points."""

SURFACE_MIN_OPACITY = 0.5
"""A pixel gives a surface point only where its ray's opacity exceeds this (not the background)."""

PHOTO_DEPTH_TOLERANCE = 2.0
"""A photo sees a vertex up to this many grid cells behind the surface its rendered depth shows."""


@dataclass
class RenderedViews:
    """Training views rendered small, and where each sees the surface.

    cameras: the K views at the render size; depth: K (h, w) median depths (world units along each
    pixel's ray, where its opacity reaches 1/2), inf where the pixel's opacity stays below
    `SURFACE_MIN_OPACITY` (it sees no surface, the background).
    """

    cameras: Cameras
    depth: list[np.ndarray]

    def points(self) -> np.ndarray:
        """(M, 3): origin + direction * median depth of every pixel that sees a surface, model frame.
        (The expected depth would lie behind that wherever the density rises over several samples.)"""
        pts = []
        for k, depth in enumerate(self.depth):
            o, d = (t.numpy() for t in self.cameras.rays(k))
            keep = np.isfinite(depth.reshape(-1))
            pts.append(o[keep] + d[keep] * depth.reshape(-1)[keep][:, None])
        return np.concatenate(pts) if pts else np.zeros((0, 3))

    def sees(self, k: int, p: np.ndarray, tolerance: float) -> np.ndarray:
        """(N,) bool: view k has points p (N, 3) in its image, in front of it, and not behind its
        rendered surface (distance at most the pixel's median depth + `tolerance`, world units;
        pixels without a surface see through)."""
        u, v, z = self.cameras.project(k, p)
        depth = self.depth[k]
        u, v = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
        inside = (z > 0) & (u >= 0) & (u < depth.shape[1]) & (v >= 0) & (v < depth.shape[0])
        limit = np.full(len(p), -np.inf)
        limit[inside] = depth[v[inside], u[inside]] + tolerance
        return inside & (np.linalg.norm(p - self.cameras.centers[k], axis=1) <= limit)

    def checkable(self, p: np.ndarray, tolerance: float) -> np.ndarray:
        """(N,) bool: one view sees p (`sees`). A surface no view can see (under the scene, inside an
        object) is neither right nor wrong to them (`rtrf.mesh.choose_level`'s `checkable`)."""
        ok = np.zeros(len(p), bool)
        for k in range(len(self.depth)):
            ok |= self.sees(k, p, tolerance)
        return ok


def render_depth(
    model: SceneModel,
    cams: Cameras,
    index: list[int],
    max_side: int = CALIBRATION_MAX_SIDE,
    min_opacity: float = SURFACE_MIN_OPACITY,
    time: float | None = None,
) -> RenderedViews:
    """Views `index` of `cams` rendered at longest side `max_side` and field time `time` (None:
    static): their median depth where the opacity exceeds `min_opacity`."""
    sub = views_at(cams, index, max_side)
    depth = []
    for k in range(len(index)):
        r = model.render_camera(sub, k) if time is None else model.render_camera(sub, k, time=time)
        keep = (r["acc"] > min_opacity) & (r["median_depth"] > 0)
        depth.append(np.where(keep, r["median_depth"], np.inf))
    return RenderedViews(sub, depth)


def occupied_density(model: SceneModel, time: float | None = None) -> DensityFn:
    """The `density_fn` of `rtrf.mesh.extract_mesh` for a trained model: its field's sigma (at field
    time `time` for a dynamic model, None for a static one), and 0 in the cells the training marked
    empty (a dilated grid, so surfaces keep their neighbours), which hold no density worth
    evaluating the network for."""

    @torch.no_grad()
    def density(p: torch.Tensor) -> torch.Tensor:
        sigma = torch.zeros(p.shape[0], device=p.device)
        occupied = model.occupancy.query(p)
        if bool(occupied.any()):
            q = p[occupied]
            t = None if time is None else q.new_full((q.shape[0],), float(time))
            sigma[occupied] = model.field.density(q, t)
        return sigma

    return density
