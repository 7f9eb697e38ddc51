"""The iso-level chosen per scene, against points known to lie on the surface.

The level is set on alpha = 1 - exp(-sigma * step) rather than on sigma, so that the same level
means the same opacity whatever the scene scale. A fixed level suits a clean field; sparse views
leave thin fog that a low level meshes, so `choose_level` picks the level against points known to
lie on the surface (e.g. where the training views' rendered depth puts it).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh

from .score import point_fscore
from .surface import level_surface

LEVEL_CANDIDATES = (0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.35, 0.5, 0.7)
"""Alpha levels (opacity of one grid step) that `choose_level` tries, TensoRF's 0.005 among them."""

FALLBACK_LEVEL = 0.005
"""The level `extract_mesh` takes when it is asked to choose one but has no surface points (TensoRF's)."""

CALIBRATION_RESOLUTION = 128
"""`choose_level` meshes every k-th grid vertex, k = max(1, R // 128), so a try costs a 128^3 grid at most."""


def choose_level(
    alpha: np.ndarray,
    origin,
    spacing,
    surface_points: np.ndarray,
    min_component_fraction: float = 0.02,
    candidates=LEVEL_CANDIDATES,
    n_samples: int = 50000,
    seed: int = 0,
    fill_radius: float | None = None,
    free_points: np.ndarray | None = None,
    checkable: Callable | None = None,
    seen: np.ndarray | None = None,
) -> dict:
    """The alpha level whose surface best agrees with points known to lie on the surface.

    alpha: (Rx, Ry, Rz) grid of alpha (the opacity of one grid step); origin (3,): the world
        position of vertex [0, 0, 0]; spacing (3,): world units between vertices.
    surface_points: (M, 3) world points on the surface, e.g. where the training views' rendered
        depth puts it (`rtrf.mesh.RenderedViews.points`).
    checkable: (points (N, 3), tolerance) -> (N,) bool, the surface points that the views behind
        `surface_points` can check (in view, not behind what they see); precision counts only those,
        so a surface no view sees (under the scene, inside an object) is not taken for fog. None:
        every point counts.
    Every candidate strictly between the grid's smallest and largest alpha is meshed on every k-th
    vertex (`CALIBRATION_RESOLUTION`), its interior filled (`fill_radius`, `free_points`, and
    `seen`, a bool grid of alpha's shape, on the same vertices) and its floaters dropped as
    `extract_mesh` fills and drops them, and scored by the F-score between `n_samples` points on it
    and `surface_points` at a tolerance of two coarse cell diagonals (precision: its points near a
    surface point; recall: surface points near it). A level too low keeps the fog that sparse views
    leave in free space (precision falls), a level too high opens holes (recall falls).
    Returns {"level": the best candidate, or None when no candidate lies inside the grid's range,
    "fscore", "tolerance" (world units), "stride" (k), "points" (M), "tried": [{"level",
    "precision", "recall", "fscore", "faces"}]}.
    """
    from scipy.spatial import cKDTree

    points = np.asarray(surface_points, np.float64).reshape(-1, 3)
    k = max(1, max(alpha.shape) // CALIBRATION_RESOLUTION)
    coarse = alpha[::k, ::k, ::k]
    coarse_spacing = np.asarray(spacing, np.float64) * k
    tolerance = 2.0 * float(np.linalg.norm(coarse_spacing))
    lo, hi = float(coarse.min()), float(coarse.max())
    tree = cKDTree(points)
    tried = []
    for level in candidates:
        if not lo < level < hi:
            continue
        mesh = level_surface(
            coarse,
            level,
            origin,
            coarse_spacing,
            min_component_fraction,
            fill_radius,
            free_points,
            None if seen is None else seen[::k, ::k, ::k],
        )
        if len(mesh.faces) == 0:  # filled solid: no surface at this level
            continue
        samples, _ = trimesh.sample.sample_surface(mesh, int(n_samples), seed=seed)
        checked = None if checkable is None else checkable(samples, tolerance)
        tried.append(
            {
                "level": float(level),
                **point_fscore(samples, points, tolerance, tree, checked),
                "faces": int(len(mesh.faces)),
            }
        )
    best = max(tried, key=lambda t: t["fscore"]) if tried else None
    return {
        "level": best["level"] if best else None,
        "fscore": best["fscore"] if best else None,
        "tolerance": tolerance,
        "stride": k,
        "points": int(len(points)),
        "tried": tried,
    }
