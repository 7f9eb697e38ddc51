"""The mesh of a density field: grid, level, interior fill, marching cubes, floaters, budget, colours.

Marching cubes runs on the alpha grid (`rtrf.mesh.grid`) with gradient_direction="ascent", so
faces wind outward (positive volume). A surface that reaches the box's faces is left open there
(not watertight).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
import trimesh

from .color import ColorFn, vertex_colors
from .export import _check_decimation, decimate_mesh
from .fill import fill_interior_
from .grid import DensityFn, _aabb_numpy, _resolution3, density_grid, density_to_alpha_, grid_predicate, grid_spacing
from .level import CALIBRATION_RESOLUTION, FALLBACK_LEVEL, choose_level
from .surface import _drop_floaters


class EmptyFieldError(ValueError):
    """The grid holds no surface: every alpha is below the level (nothing is opaque enough)."""


class FullFieldError(ValueError):
    """The grid holds no surface: every alpha is above the level (the whole box is occupied)."""


@dataclass(frozen=True)
class MeshOptions:
    """How `extract_mesh` samples, levels, fills, cleans and budgets the surface.

    resolution: R or (Rx, Ry, Rz) grid vertices across the box.
    level_alpha: iso level on alpha = 1 - exp(-sigma * step), strictly inside (0, 1) (TensoRF uses
        0.005); None: chosen by `choose_level` against `ViewEvidence.surface_points`, or
        `FALLBACK_LEVEL` when there are none.
    step: world units; None means the length of one grid cell's diagonal, ||(max - min) / (R - 1)||.
        Pass the renderer's step size to match its opacities.
    min_component_fraction: connected components with fewer than this fraction of all faces are
        dropped as floaters (the largest component is always kept); 0 keeps everything.
    max_faces: decimate to at most this many faces (`decimate_mesh`, after floater removal and
        before colouring, so the colours are those of the decimated vertices; needs
        fast-simplification, `DecimationUnavailableError` up front when it is missing); None or 0
        keeps every face.
    fill_radius: world units; the inside of the surface is filled (`fill_interior_`, gaps up to
        2 x fill_radius closed first) so that only the outer surface is meshed; None: no fill.
    chunk: points per density_fn / color_fn call (bounds the memory of the field evaluation).
    """

    resolution: int | tuple[int, int, int] = 256
    level_alpha: float | None = 0.005
    step: float | None = None
    min_component_fraction: float = 0.02
    max_faces: int | None = None
    fill_radius: float | None = None
    chunk: int = 2**18


@dataclass
class ViewEvidence:
    """What the views tell `extract_mesh` about the scene; every part optional.

    surface_points: (M, 3) world points on the surface, for the level choice (`choose_level`).
    checkable: (points (N, 3), tolerance world units) -> (N,) bool, the points the views behind
        `surface_points` can check (see `choose_level`).
    free_points: (K, 3) world points in empty space (the cameras) that the fill keeps open.
    seen: (N, 3) world points -> (N,) bool, true where a view sees the point (in its image, in
        front of or on the surface it shows); with it the fill also closes the inside of objects
        whose shell has holes too wide to close (`fill_interior_`). Evaluated on every k-th grid
        vertex (k as in `choose_level`), each vertex taking its nearest.
    """

    surface_points: np.ndarray | None = None
    checkable: Callable | None = None
    free_points: np.ndarray | None = None
    seen: Callable | None = None


@dataclass
class MeshResult:
    """A mesh extracted from a field.

    mesh: trimesh.Trimesh, world units, built with process=False, faces wound outward,
        vertex colours (V, 4) RGBA uint8 in `mesh.visual.vertex_colors`.
    stats: {"vertices", "faces", "components_kept", "components_dropped", "faces_dropped",
        "volume" (world units^3), "watertight", "bounds" ([[min xyz], [max xyz]]), "level" (alpha),
        "level_calibration" (`choose_level`'s result when the level was chosen, else None),
        "interior_filled_voxels" (None without a fill), "step" (world units), "alpha_min",
        "alpha_max", "resolution" ([Rx, Ry, Rz]), "decimated", "decimation", "seconds"};
        "decimated" says whether faces were removed to meet `max_faces`, "decimation" is None when
        no budget was given, else {"max_faces", "faces_before" (after floater removal),
        "faces_after", "smoothed" (the Taubin fallback ran, see `decimate_mesh`), "within_budget"}.
    """

    mesh: trimesh.Trimesh
    stats: dict = field(default_factory=dict)


@dataclass
class _Grid:
    """The alpha grid of one extraction and where it lies."""

    alpha: np.ndarray  # (Rx, Ry, Rz) float32
    box: np.ndarray  # (2, 3) world units
    res: tuple[int, int, int]
    spacing: np.ndarray  # (3,) world units
    step: float  # world units
    a_min: float
    a_max: float

    def where(self) -> str:
        return f"in the box {self.box.tolist()} at resolution {list(self.res)} (step {self.step:.4g})"


def _alpha_grid(density_fn: DensityFn, aabb, options: MeshOptions, device) -> _Grid:
    """The options checked, then the field sampled on the grid and turned into alpha."""
    box = _aabb_numpy(aabb)
    res = _resolution3(options.resolution)
    spacing = grid_spacing(box, res)
    step = float(np.linalg.norm(spacing)) if options.step is None else options.step
    if not step > 0:
        raise ValueError(f"step must be positive, got {step}")
    level = options.level_alpha
    if level is not None and not 0.0 < level < 1.0:
        raise ValueError(f"level_alpha must lie strictly between 0 and 1, got {level}")
    alpha = density_to_alpha_(density_grid(density_fn, box, res, chunk=options.chunk, device=device), step)
    return _Grid(alpha, box, res, spacing, step, float(alpha.min()), float(alpha.max()))


def _level(
    g: _Grid, options: MeshOptions, views: ViewEvidence, seen_grid: np.ndarray | None
) -> tuple[float, dict | None]:
    """(the level, `choose_level`'s result or None), and a level the grid does not cross refused."""
    level, calibration = options.level_alpha, None
    if level is None:
        if views.surface_points is not None and len(views.surface_points):
            calibration = choose_level(
                g.alpha,
                g.box[0],
                g.spacing,
                views.surface_points,
                options.min_component_fraction,
                fill_radius=options.fill_radius,
                free_points=views.free_points,
                checkable=views.checkable,
                seen=seen_grid,
            )
        level = calibration["level"] if calibration and calibration["level"] is not None else FALLBACK_LEVEL
    if g.a_max <= level:
        raise EmptyFieldError(
            f"no surface: the largest alpha {g.where()} is {g.a_max:.4g}, not above the level "
            f"{level:.4g}; the field is empty there (check the box, or lower level_alpha)"
        )
    if g.a_min >= level:
        raise FullFieldError(
            f"no surface: the smallest alpha {g.where()} is {g.a_min:.4g}, not below the level "
            f"{level:.4g}; the whole box is occupied (enlarge the box, or raise level_alpha)"
        )
    return level, calibration


def _fill(
    g: _Grid, level: float, options: MeshOptions, views: ViewEvidence, seen_grid: np.ndarray | None
) -> int | None:
    """`fill_interior_` on the grid in place (None without `fill_radius`): the voxels filled."""
    if options.fill_radius is None:
        return None
    filled = fill_interior_(g.alpha, level, g.box[0], g.spacing, options.fill_radius, views.free_points, seen_grid)
    if not g.alpha.min() < level:
        raise FullFieldError(
            f"no surface: at the level {level:.4g} every grid vertex {g.where()} is solid or enclosed by "
            f"solid once the interior is filled; the whole box is occupied (enlarge the box, raise "
            f"level_alpha, or fill less)"
        )
    return filled


def _marching_cubes(g: _Grid, level: float) -> trimesh.Trimesh:
    from skimage.measure import marching_cubes

    verts, faces, _, _ = marching_cubes(
        g.alpha,
        level=float(level),
        spacing=tuple(float(s) for s in g.spacing),
        gradient_direction="ascent",
        allow_degenerate=False,
    )
    if len(faces) == 0:
        raise EmptyFieldError(f"no surface: marching cubes found no faces {g.where()} at level {level:.4g}")
    return trimesh.Trimesh(verts.astype(np.float64) + g.box[0], faces.astype(np.int64), process=False)


def _budget(mesh: trimesh.Trimesh, max_faces: int | None) -> tuple[trimesh.Trimesh, dict | None]:
    """`decimate_mesh` to `max_faces` (None: the mesh as it is) and what it did."""
    if max_faces is None:
        return mesh, None
    before = len(mesh.faces)
    mesh, smoothed = decimate_mesh(mesh, int(max_faces))
    return mesh, {
        "max_faces": int(max_faces),
        "faces_before": int(before),
        "faces_after": int(len(mesh.faces)),
        "smoothed": smoothed,
        "within_budget": bool(len(mesh.faces) <= int(max_faces)),
    }


def extract_mesh(
    density_fn: DensityFn,
    color_fn: ColorFn | None,
    aabb,
    options: MeshOptions = MeshOptions(),
    views: ViewEvidence | None = None,
    device: torch.device | str = "cpu",
) -> MeshResult:
    """Mesh the surface alpha = `options.level_alpha` of a density field inside `aabb`.

    density_fn: (M, 3) float32 world points -> (M,) sigma per world unit (`DensityFn`).
    color_fn: (points (M, 3), dirs (M, 3) = -outward normal) -> rgb (M, 3) in 0..1 (`ColorFn`), or
        None for a uniform grey (`DEFAULT_GREY`).
    aabb: (2, 3) [[min xyz], [max xyz]] world units; options: `MeshOptions`; views: `ViewEvidence`
        for the level choice and the fill (None: none); device: where the points are made.
    Raises `EmptyFieldError` when max alpha <= level and `FullFieldError` when min alpha >= level
    (no level crossing, so no surface), also once the interior is filled.
    """
    t0 = time.perf_counter()
    max_faces = None if options.max_faces is not None and int(options.max_faces) == 0 else options.max_faces
    _check_decimation(max_faces)
    views = views or ViewEvidence()
    g = _alpha_grid(density_fn, aabb, options, device)
    seen_grid = (
        None
        if views.seen is None or options.fill_radius is None
        else grid_predicate(views.seen, g.box[0], g.spacing, g.res, stride=max(1, max(g.res) // CALIBRATION_RESOLUTION))
    )
    level, calibration = _level(g, options, views, seen_grid)
    filled = _fill(g, level, options, views, seen_grid)
    mesh = _marching_cubes(g, level)
    del g.alpha  # the grid's memory back before the mesh work
    mesh, kept, dropped, faces_dropped = _drop_floaters(mesh, options.min_component_fraction)
    mesh, decimation = _budget(mesh, max_faces)

    normals = np.asarray(mesh.vertex_normals, np.float64)
    colors = vertex_colors(color_fn, np.asarray(mesh.vertices), normals, options.chunk, device)
    mesh = trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), vertex_colors=colors, process=False)
    stats = {
        "vertices": int(len(mesh.vertices)),
        "faces": int(len(mesh.faces)),
        "components_kept": kept,
        "components_dropped": dropped,
        "faces_dropped": faces_dropped,
        "volume": float(mesh.volume),
        "watertight": bool(mesh.is_watertight),
        "bounds": np.asarray(mesh.bounds).tolist(),
        "level": float(level),
        "level_calibration": calibration,
        "interior_filled_voxels": filled,
        "step": float(g.step),
        "alpha_min": g.a_min,
        "alpha_max": g.a_max,
        "resolution": list(g.res),
        "decimated": bool(decimation is not None and decimation["faces_after"] < decimation["faces_before"]),
        "decimation": decimation,
        "seconds": time.perf_counter() - t0,
    }
    return MeshResult(mesh, stats)
