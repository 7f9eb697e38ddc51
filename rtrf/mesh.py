"""Coloured triangle meshes from a density field: dense grid, marching cubes, floaters, colours.

The field is given as two callables that take and return torch tensors on `device`:

- `density_fn(points (M, 3) float32, world units) -> sigma (M,)`, volume density per world unit
  (the sigma of the volume rendering equation, after its activation, >= 0);
- `color_fn(points (M, 3) float32, dirs (M, 3) float32 unit) -> rgb (M, 3)` in 0..1 (tensor or
  numpy array). `extract_mesh` calls it with the mesh vertices and `dirs = -normal`, the inward
  direction, i.e. the direction of a view ray that looks at the vertex from straight outside.

Ways to colour vertices (capture-notes, "Mesh from a density field"):

- the simple one: query the field's colour at the vertex with the view direction `dirs`,
  `color_fn = lambda p, d: field.color(p, d)`; fast, but the surface sits at a low alpha level
  where colour may be washed out;
- a short inward ray (nerfstudio's texturing idea): render a ray that starts just outside the
  surface and points inward, `color_fn = lambda p, d: inward_ray_colors(render_fn, p, -d, offset,
  length)`, which composites what a camera looking at the surface would see; the
  ray's direction can be the normal's or, better for a field trained on few views, one a
  training camera had (`facing_camera`);
- or, outside the field, from the photos themselves (`photo_colors`, projective texturing): at
  their full resolution, for the points a photo sees; the pipeline's mesh stage does this and
  keeps the field's colour for the points no photo sees.

The photos also correct the geometry: `refine_vertices` moves each vertex that two or more photos
see along its normal to where they agree best (`photo_disagreement`, the variance of their colours
along the normal, and `best_offsets`, its clear minimum), and `photo_agreement` measures a
finished mesh against photos that did not make it, held-out views, with no ground truth.

The level is set on alpha = 1 - exp(-sigma * step) rather than on sigma, so that the same level
means the same opacity whatever the scene scale; `step` defaults to the length of one grid cell's
diagonal (world units), and can be set to the renderer's step size instead. A fixed level suits
a clean field; sparse views leave thin fog that a low level meshes, so `choose_level` picks the
level against points known to lie on the surface.

A radiance field only needs an opaque shell where the views see a surface: inside an object the
density it learns is low, and marching cubes then meshes the shell's inner wall too (the inside of
every solid object, a second surface a few cells behind the first). `interior` finds the voxels
enclosed by the solid, after closing the small gaps through which such a hollow leaks to the
outside, and `extract_mesh` fills them, so that the mesh is the outer surface only.

Memory: the grid-sized arrays are one float32 (R, R, R) grid (512 MB at 512^3), converted to
alpha in place, and, for the interior fill, a few boolean grids and one int32 label grid
(R^3 bytes each, 4 R^3 for the labels); points are generated and evaluated in chunks of `chunk`
points.
"""
from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import trimesh

DensityFn = Callable[[torch.Tensor], torch.Tensor]
ColorFn = Callable[[torch.Tensor, torch.Tensor], "torch.Tensor | np.ndarray"]
RenderFn = Callable[[torch.Tensor, torch.Tensor, float, float], "torch.Tensor | np.ndarray"]

DEFAULT_GREY = (200, 200, 200, 255)
"""RGBA vertex colour used when no colour function is given."""


class EmptyFieldError(ValueError):
    """The grid holds no surface: every alpha is below the level (nothing is opaque enough)."""


class FullFieldError(ValueError):
    """The grid holds no surface: every alpha is above the level (the whole box is occupied)."""


class DecimationUnavailableError(RuntimeError):
    """`max_faces` was requested but no mesh decimation backend is installed."""


@dataclass
class MeshResult:
    """A mesh extracted from a field.

    mesh: trimesh.Trimesh, world units, built with process=False, faces wound outward,
        vertex colours (V, 4) RGBA uint8 in `mesh.visual.vertex_colors`.
    stats: {"vertices", "faces", "components_kept", "components_dropped", "faces_dropped",
        "volume" (world units^3), "watertight", "bounds" ([[min xyz], [max xyz]]), "level" (alpha),
        "level_calibration" (`choose_level`'s result when the level was chosen, else None),
        "step" (world units), "alpha_min", "alpha_max", "resolution" ([Rx, Ry, Rz]), "decimated",
        "decimation", "seconds"}; "decimated" says whether faces were removed to meet `max_faces`,
        "decimation" is None when no budget was given, else {"max_faces", "faces_before" (after
        floater removal), "faces_after", "smoothed" (the Taubin fallback ran, see
        `decimate_mesh`), "within_budget"}.
    """

    mesh: trimesh.Trimesh
    stats: dict = field(default_factory=dict)


# -- grid ------------------------------------------------------------------------------------

def _resolution3(resolution: int | tuple) -> tuple[int, int, int]:
    if isinstance(resolution, (int, np.integer)):
        res = (int(resolution),) * 3
    else:
        res = tuple(int(r) for r in resolution)
    if len(res) != 3 or min(res) < 2:
        raise ValueError(f"resolution must be an int or 3 ints, each >= 2, got {resolution!r}")
    return res  # type: ignore[return-value]


def _aabb_numpy(aabb) -> np.ndarray:
    if hasattr(aabb, "detach"):
        aabb = aabb.detach().cpu().numpy()
    box = np.asarray(aabb, np.float64).reshape(2, 3)
    if not np.all(box[1] > box[0]):
        raise ValueError(f"aabb must be [[min xyz], [max xyz]] with max > min, got {box.tolist()}")
    return box


def _to_numpy(x) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().float().cpu().numpy()
    return np.asarray(x)


def grid_spacing(aabb, resolution: int | tuple) -> np.ndarray:
    """(3,) distance between neighbouring grid vertices, world units: (max - min) / (R - 1)."""
    box = _aabb_numpy(aabb)
    return (box[1] - box[0]) / (np.array(_resolution3(resolution), np.float64) - 1)


@torch.no_grad()
def density_grid(density_fn: DensityFn, aabb, resolution: int | tuple, chunk: int = 2 ** 18,
                 device: torch.device | str = "cpu") -> np.ndarray:
    """Density sampled at the vertices of a regular grid spanning `aabb`.

    density_fn: (M, 3) float32 tensor of world points on `device` -> (M,) sigma per world unit.
    aabb: (2, 3) [[min xyz], [max xyz]], world units (tensor or array).
    resolution: R or (Rx, Ry, Rz) vertices per axis; vertex i on axis a sits at
        linspace(min[a], max[a], R[a])[i], so the spacing is (max - min) / (R - 1).
    chunk: points per density_fn call (bounds the memory of the field evaluation).
    Returns (Rx, Ry, Rz) float32 numpy array indexed [ix, iy, iz].
    """
    box = _aabb_numpy(aabb)
    res = _resolution3(resolution)
    axes = [torch.linspace(float(box[0, a]), float(box[1, a]), res[a], dtype=torch.float64,
                           device=device).to(torch.float32) for a in range(3)]
    total = res[0] * res[1] * res[2]
    out = np.empty(total, np.float32)
    plane = res[1] * res[2]
    chunk = max(1, int(chunk))
    for start in range(0, total, chunk):
        idx = torch.arange(start, min(start + chunk, total), device=device, dtype=torch.int64)
        ix = torch.div(idx, plane, rounding_mode="floor")
        rem = idx - ix * plane
        iy = torch.div(rem, res[2], rounding_mode="floor")
        iz = rem - iy * res[2]
        pts = torch.stack([axes[0][ix], axes[1][iy], axes[2][iz]], dim=-1)
        sigma = density_fn(pts)
        sigma = sigma.reshape(-1)
        if sigma.shape[0] != pts.shape[0]:
            raise ValueError(f"density_fn returned {sigma.shape[0]} values for {pts.shape[0]} points")
        out[start:start + len(idx)] = sigma.detach().to(torch.float32).cpu().numpy()
    return out.reshape(res)


def density_to_alpha_(grid: np.ndarray, step: float) -> np.ndarray:
    """In place: sigma grid -> alpha = 1 - exp(-max(sigma, 0) * step); NaN becomes 0.

    grid: float32 array of sigma per world unit; step: world units. Returns `grid`.
    """
    np.nan_to_num(grid, copy=False, nan=0.0, posinf=np.finfo(np.float32).max, neginf=0.0)
    np.maximum(grid, 0.0, out=grid)
    np.multiply(grid, np.float32(-step), out=grid)
    np.exp(grid, out=grid)
    np.subtract(np.float32(1.0), grid, out=grid)
    return grid


# -- extraction ------------------------------------------------------------------------------

def decimation_available() -> bool:
    """Whether `max_faces` can be honoured (trimesh's quadric decimation needs fast_simplification)."""
    try:
        import fast_simplification  # noqa: F401
    except ImportError:
        return False
    return True


def _check_decimation(max_faces: int | None) -> None:
    if max_faces is None:
        return
    if int(max_faces) < 4:
        raise ValueError(f"max_faces must be at least 4, got {max_faces}")
    if not decimation_available():
        raise DecimationUnavailableError(
            "max_faces needs mesh decimation, which trimesh does through the optional package "
            "'fast-simplification' (not installed): install it (pip install fast-simplification) "
            "or leave max_faces unset")


TAUBIN_ITERATIONS = 3
"""Taubin smoothing passes of `decimate_mesh`'s fallback (each moves a vertex a fraction of a voxel)."""


def _quadric(mesh: trimesh.Trimesh, max_faces: int) -> trimesh.Trimesh:
    # What trimesh's Trimesh.simplify_quadric_decimation(face_count=...) calls, called directly so
    # that its signature (which changed within trimesh 4) does not matter.
    from fast_simplification import simplify

    vertices, faces = simplify(np.ascontiguousarray(mesh.vertices, np.float64),
                               np.ascontiguousarray(mesh.faces, np.int64), target_count=int(max_faces))
    return trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)


def decimate_mesh(mesh: trimesh.Trimesh, max_faces: int) -> tuple[trimesh.Trimesh, bool]:
    """Quadric edge-collapse decimation (fast-simplification, trimesh's backend) to at most `max_faces`.

    Returns (a new mesh without colours, built with process=False, smoothed): a mesh with at most
    `max_faces` faces is returned as it is. The collapse refuses edges whose removal would turn a
    neighbouring face by more than about 80 degrees, so on a voxel staircase (marching cubes on a
    near-binary density, where neighbouring faces meet at right angles) it stalls well above the
    budget; then a copy is smoothed with `TAUBIN_ITERATIONS` Taubin passes (volume-preserving,
    a fraction of a voxel) and decimated again (smoothed = True). The result can still exceed
    `max_faces` on a mesh neither route can reduce; the caller checks.
    """
    if len(mesh.faces) <= int(max_faces):
        return mesh, False
    simple = _quadric(mesh, max_faces)
    if len(simple.faces) <= int(max_faces):
        return simple, False
    smooth = trimesh.Trimesh(np.asarray(mesh.vertices, np.float64).copy(), np.asarray(mesh.faces), process=False)
    trimesh.smoothing.filter_taubin(smooth, iterations=TAUBIN_ITERATIONS)
    retry = _quadric(smooth, max_faces)
    return (retry, True) if len(retry.faces) < len(simple.faces) else (simple, False)


def _drop_floaters(mesh: trimesh.Trimesh, min_component_fraction: float) -> tuple[trimesh.Trimesh, int, int, int]:
    """(mesh of kept components, kept, dropped, faces dropped).

    Components are the connected components of the vertex graph (faces that share a vertex are
    connected; marching cubes shares every vertex between its faces), found with scipy's
    `connected_components` on int32 arrays: memory linear in the face count, where trimesh's
    `split` builds face adjacency and one submesh per component.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces = np.asarray(mesh.faces)
    n_vertices = len(mesh.vertices)
    if len(faces) == 0:
        return mesh, 1, 0, 0
    rows = np.concatenate([faces[:, 0], faces[:, 1]]).astype(np.int32)
    cols = np.concatenate([faces[:, 1], faces[:, 2]]).astype(np.int32)
    graph = coo_matrix((np.ones(len(rows), bool), (rows, cols)), shape=(n_vertices, n_vertices))
    _, labels = connected_components(graph, directed=False)
    face_label = labels[faces[:, 0]]
    del graph, rows, cols, labels
    ids, face_label, counts = np.unique(face_label, return_inverse=True, return_counts=True)
    if len(ids) <= 1:
        return mesh, 1, 0, 0
    keep = counts >= float(min_component_fraction) * counts.sum()
    keep[int(np.argmax(counts))] = True
    kept_faces = faces[keep[face_label]]
    used = np.zeros(n_vertices, bool)
    used[kept_faces.ravel()] = True
    remap = np.cumsum(used) - 1
    out = trimesh.Trimesh(np.asarray(mesh.vertices)[used], remap[kept_faces], process=False)
    return out, int(keep.sum()), int((~keep).sum()), int(counts[~keep].sum())


@torch.no_grad()
def vertex_colors(color_fn: ColorFn | None, vertices: np.ndarray, normals: np.ndarray,
                  chunk: int = 2 ** 18, device: torch.device | str = "cpu") -> np.ndarray:
    """(V, 4) RGBA uint8 colours of vertices (V, 3) with outward normals (V, 3): color_fn called
    with at most `chunk` of them at a time and dirs = -normals (see the module doc), or
    `DEFAULT_GREY` everywhere when color_fn is None."""
    n = len(vertices)
    rgba = np.empty((n, 4), np.uint8)
    if color_fn is None:
        rgba[:] = DEFAULT_GREY
        return rgba
    rgba[:, 3] = 255
    for start in range(0, n, chunk):
        sl = slice(start, min(start + chunk, n))
        pts = torch.from_numpy(np.ascontiguousarray(vertices[sl], np.float32)).to(device)
        dirs = torch.from_numpy(np.ascontiguousarray(-normals[sl], np.float32)).to(device)
        rgb = _to_numpy(color_fn(pts, dirs)).reshape(-1, 3).astype(np.float32)
        if len(rgb) != sl.stop - sl.start:
            raise ValueError(f"color_fn returned {len(rgb)} colours for {sl.stop - sl.start} points")
        rgba[sl, :3] = np.round(np.clip(np.nan_to_num(rgb), 0.0, 1.0) * 255.0).astype(np.uint8)
    return rgba


LEVEL_CANDIDATES = (0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.35, 0.5, 0.7)
"""Alpha levels (opacity of one grid step) that `choose_level` tries, TensoRF's 0.005 among them."""

FALLBACK_LEVEL = 0.005
"""The level `extract_mesh` takes when it is asked to choose one but has no surface points (TensoRF's)."""

CALIBRATION_RESOLUTION = 128
"""`choose_level` meshes every k-th grid vertex, k = max(1, R // 128), so a try costs a 128^3 grid at most."""


def _reached(space: np.ndarray, free: np.ndarray | None, offset: int) -> np.ndarray:
    """bool, `space`'s shape: the voxels of `space` (bool) connected through it (6-connected) to
    the array's border or to a `free` voxel ((K, 3) int indices, shifted by `offset` into it)."""
    from scipy import ndimage

    labels, n = ndimage.label(space)
    reached = np.zeros(n + 1, bool)
    for face in (labels[0], labels[-1], labels[:, 0], labels[:, -1], labels[:, :, 0], labels[:, :, -1]):
        reached[face.ravel()] = True
    if free is not None and len(free):
        f = np.asarray(free, np.int64) + offset
        reached[labels[f[:, 0], f[:, 1], f[:, 2]]] = True
    reached[0] = False   # label 0: not space
    return reached[labels]


def interior(solid: np.ndarray, radius: int, free: np.ndarray | None = None) -> np.ndarray:
    """The voxels that `solid` encloses: bool (Rx, Ry, Rz), true where a voxel is not solid and
    cannot be reached through free space from the grid's border or from a `free` voxel.

    solid: bool (Rx, Ry, Rz). radius: voxels; before the search every gap in the solid up to
    2 x radius voxels wide is closed (the solid dilated by a 6-connected ball of `radius`), and the
    space reached is then grown back by `radius` through free space only, so a hollow that leaks
    through a small hole counts as enclosed while open space keeps its shape up to the solid.
    free: (K, 3) int voxel indices known to be empty space (the cameras' positions): space
    connected to them is never enclosed, so a capture taken inside a room keeps its room.
    Space beyond the grid counts as open, so a solid that fills the grid's border still has an
    outside.
    """
    from scipy import ndimage

    ball = ndimage.generate_binary_structure(3, 1)
    pad = radius + 1                   # space beyond the grid is open: the closing cannot seal against its border
    solid = np.pad(solid, pad)
    closed = ndimage.binary_dilation(solid, ball, iterations=radius) if radius > 0 else solid
    outside = _reached(~closed, free, pad)
    del closed
    if radius > 0:
        outside = ndimage.binary_dilation(outside, ball, iterations=radius, mask=~solid)
    crop = slice(pad, -pad)
    return (~solid & ~outside)[crop, crop, crop]


def enclosed_unseen(solid: np.ndarray, seen: np.ndarray, free: np.ndarray | None = None) -> np.ndarray:
    """bool (Rx, Ry, Rz): the voxels neither `solid` nor `seen` (bool, same shape: a view sees the
    voxel, in front of or on the surface it shows) that cannot be reached from the grid's border
    or from a `free` voxel ((K, 3) int indices) through such voxels: space that the solid and the
    space the views see wall in, whatever the size of the holes in the solid. The space under a
    scene that no view sees reaches the border and is not enclosed."""
    space = ~solid & ~seen
    return space & ~_reached(space, free, 0)


FILL_LEVEL = 0.2
"""`fill_interior_` fills enclosed space no view sees only where its alpha exceeds this, or where
such alpha encloses it. A field trained on a few views often leaves an object hollow: a shell of
density, holed where the level cuts it, around a fainter inside. The space under an object that
no view sees is empty instead, and stays open (lego: 0.05 swells its base into that space, 0.2
does not)."""


def fill_interior_(alpha: np.ndarray, level: float, origin, spacing, fill_radius: float,
                   free_points: np.ndarray | None = None, seen: np.ndarray | None = None) -> int:
    """Fill the inside of the surface alpha = `level` in place: alpha (Rx, Ry, Rz), vertex [0, 0, 0]
    at world point `origin` (3,), `spacing` (3,) world units between vertices, set to 1 where
    `interior` holds for alpha > level, with gaps closed up to 2 x `fill_radius` (world units; at
    least one voxel) and the world points `free_points` (K, 3) kept open. Given `seen` (bool,
    alpha's shape: a view sees the vertex, in front of or on the surface it shows), it also
    fills where `enclosed_unseen` holds and the alpha is above `FILL_LEVEL` or enclosed by such
    alpha, and then whatever that and the solid enclose: the inside of an object whose shell has
    holes too wide to close. Returns the voxels filled."""
    radius = max(1, int(round(fill_radius / float(np.max(spacing))))) if fill_radius > 0 else 0
    free = None
    if free_points is not None:
        ijk = np.rint((np.asarray(free_points, np.float64).reshape(-1, 3) - np.asarray(origin, np.float64))
                      / np.asarray(spacing, np.float64)).astype(np.int64)
        free = ijk[np.all((ijk >= 0) & (ijk < np.asarray(alpha.shape)), axis=1)]
    solid = alpha > level
    if seen is None:
        inner = interior(solid, radius, free)
    else:
        faint = alpha > FILL_LEVEL
        unseen = enclosed_unseen(solid, seen, free) & (faint | interior(faint, radius, free))
        inner = interior(solid | unseen, radius, free) | unseen
    alpha[inner] = 1.0
    return int(inner.sum())


def grid_predicate(fn: Callable, origin, spacing, shape: tuple[int, int, int], stride: int = 1,
                   chunk: int = 2 ** 20) -> np.ndarray:
    """bool `shape`: `fn` (world points (N, 3) -> (N,) bool) on the grid whose vertex
    [i, j, k] lies at origin + [i, j, k] * spacing, evaluated on every `stride`-th vertex (`chunk`
    points a call), every other vertex taking the value of its nearest evaluated one."""
    origin, spacing = np.asarray(origin, np.float64), np.asarray(spacing, np.float64)
    coarse = tuple(-(-n // stride) for n in shape)
    out = np.zeros(int(np.prod(coarse)), bool)
    for start in range(0, len(out), chunk):
        ijk = np.stack(np.unravel_index(np.arange(start, min(start + chunk, len(out))), coarse), axis=1)
        out[start:start + len(ijk)] = fn(origin + ijk * stride * spacing)
    nearest = [np.minimum(np.rint(np.arange(n) / stride).astype(np.int64), m - 1) for n, m in zip(shape, coarse)]
    return out.reshape(coarse)[np.ix_(*nearest)]


def level_surface(alpha: np.ndarray, level: float, origin, spacing, min_component_fraction: float = 0.02,
                  fill_radius: float | None = None, free_points: np.ndarray | None = None,
                  seen: np.ndarray | None = None) -> trimesh.Trimesh:
    """The floater-free surface alpha = `level` of a grid, uncoloured, as `extract_mesh` makes it:
    the interior filled (`fill_interior_` with `fill_radius` world units, `free_points` and
    `seen`; None: no fill) on a copy, marching cubes (outward winding) on alpha (Rx, Ry, Rz),
    vertex [0, 0, 0] at world point `origin` (3,), `spacing` (3,) world units between vertices, then
    `_drop_floaters`. An empty mesh when the filled grid no longer crosses the level (every vertex
    solid or enclosed)."""
    from skimage.measure import marching_cubes

    if fill_radius is not None:
        alpha = alpha.copy()
        fill_interior_(alpha, level, origin, spacing, fill_radius, free_points, seen)
        if not alpha.min() < level:
            return trimesh.Trimesh()
    verts, faces, _, _ = marching_cubes(alpha, level=float(level), spacing=tuple(float(x) for x in spacing),
                                        gradient_direction="ascent")
    mesh = trimesh.Trimesh(verts.astype(np.float64) + np.asarray(origin, np.float64), faces, process=False)
    return _drop_floaters(mesh, min_component_fraction)[0]


def choose_level(alpha: np.ndarray, origin, spacing, surface_points: np.ndarray,
                 min_component_fraction: float = 0.02, candidates=LEVEL_CANDIDATES,
                 n_samples: int = 50000, seed: int = 0, fill_radius: float | None = None,
                 free_points: np.ndarray | None = None, checkable: Callable | None = None,
                 seen: np.ndarray | None = None) -> dict:
    """The alpha level whose surface best agrees with points known to lie on the surface.

    alpha: (Rx, Ry, Rz) grid of alpha (the opacity of one grid step); origin (3,): the world
        position of vertex [0, 0, 0]; spacing (3,): world units between vertices.
    surface_points: (M, 3) world points on the surface, e.g. where the training views' rendered
        depth puts it (`pipeline.stages.mesh.rendered_surface`).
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
        mesh = level_surface(coarse, level, origin, coarse_spacing, min_component_fraction, fill_radius, free_points,
                             None if seen is None else seen[::k, ::k, ::k])
        if len(mesh.faces) == 0:    # filled solid: no surface at this level
            continue
        samples, _ = trimesh.sample.sample_surface(mesh, int(n_samples), seed=seed)
        checked = None if checkable is None else checkable(samples, tolerance)
        tried.append({"level": float(level), **point_fscore(samples, points, tolerance, tree, checked),
                      "faces": int(len(mesh.faces))})
    best = max(tried, key=lambda t: t["fscore"]) if tried else None
    return {"level": best["level"] if best else None, "fscore": best["fscore"] if best else None,
            "tolerance": tolerance, "stride": k, "points": int(len(points)), "tried": tried}


def extract_mesh(density_fn: DensityFn, color_fn: ColorFn | None, aabb, resolution: int | tuple = 256,
                 level_alpha: float | None = 0.005, step: float | None = None,
                 min_component_fraction: float = 0.02, max_faces: int | None = None,
                 chunk: int = 2 ** 18, device: torch.device | str = "cpu",
                 surface_points: np.ndarray | None = None, fill_radius: float | None = None,
                 free_points: np.ndarray | None = None, checkable: Callable | None = None,
                 seen: Callable | None = None) -> MeshResult:
    """Mesh the surface alpha = `level_alpha` of a density field inside `aabb`.

    density_fn: (M, 3) float32 world points -> (M,) sigma per world unit (see module doc).
    color_fn: (points (M, 3), dirs (M, 3) = -outward normal) -> rgb (M, 3) in 0..1, or None for
        a uniform grey (`DEFAULT_GREY`).
    aabb: (2, 3) [[min xyz], [max xyz]] world units; resolution: R or (Rx, Ry, Rz) grid vertices.
    level_alpha: iso level on alpha = 1 - exp(-sigma * step) (TensoRF uses 0.005); None: chosen
        by `choose_level` against `surface_points` ((M, 3) world points on the surface, which
        `checkable` can check, see there), or
        `FALLBACK_LEVEL` when there are none.
    step: world units; None means the length of one grid cell's diagonal,
        ||(max - min) / (R - 1)||. Pass the renderer's step size to match its opacities.
    min_component_fraction: connected components with fewer than this fraction of all faces are
        dropped as floaters (the largest component is always kept); 0 keeps everything.
    max_faces: decimate to at most this many faces (`decimate_mesh`, after floater removal and
        before colouring, so the colours are those of the decimated vertices; needs
        fast-simplification, raises `DecimationUnavailableError` up front when it is missing);
        None or 0 keeps every face.
    chunk: points per density_fn / color_fn call; device: where the points are made.
    fill_radius: world units; the inside of the surface is filled (`fill_interior_`, gaps up to
        2 x fill_radius closed first) so that only the outer surface is meshed; None: no fill.
    free_points: (K, 3) world points in empty space (the cameras) that the fill keeps open.
    seen: (N, 3) world points -> (N,) bool, true where a view sees the point (in its image, in
        front of or on the surface it shows); with it the fill also closes the inside of objects
        whose shell has holes too wide to close (`fill_interior_`). Evaluated on every k-th grid
        vertex (k as in `choose_level`), each vertex taking its nearest.

    Marching cubes runs on the alpha grid with gradient_direction="ascent", so faces wind outward
    (positive volume). A surface that reaches the box's faces is left open there (not
    watertight). Raises `EmptyFieldError` when max alpha <= level and `FullFieldError` when
    min alpha >= level (no level crossing, so no surface).
    """
    from skimage.measure import marching_cubes

    t0 = time.perf_counter()
    if max_faces is not None and int(max_faces) == 0:
        max_faces = None
    _check_decimation(max_faces)
    box = _aabb_numpy(aabb)
    res = _resolution3(resolution)
    spacing = grid_spacing(box, res)
    if step is None:
        step = float(np.linalg.norm(spacing))
    if not step > 0:
        raise ValueError(f"step must be positive, got {step}")
    if level_alpha is not None and not 0.0 < level_alpha < 1.0:
        raise ValueError(f"level_alpha must lie strictly between 0 and 1, got {level_alpha}")

    grid = density_grid(density_fn, box, res, chunk=chunk, device=device)
    alpha = density_to_alpha_(grid, step)
    a_min, a_max = float(alpha.min()), float(alpha.max())
    seen_grid = None if seen is None or fill_radius is None else grid_predicate(
        seen, box[0], spacing, res, stride=max(1, max(res) // CALIBRATION_RESOLUTION))
    calibration = None
    if level_alpha is None:
        if surface_points is not None and len(surface_points):
            calibration = choose_level(alpha, box[0], spacing, surface_points, min_component_fraction,
                                       fill_radius=fill_radius, free_points=free_points, checkable=checkable,
                                       seen=seen_grid)
        level_alpha = calibration["level"] if calibration and calibration["level"] is not None else FALLBACK_LEVEL
    where = f"in the box {box.tolist()} at resolution {list(res)} (step {step:.4g})"
    if a_max <= level_alpha:
        raise EmptyFieldError(
            f"no surface: the largest alpha {where} is {a_max:.4g}, not above the level "
            f"{level_alpha:.4g}; the field is empty there (check the box, or lower level_alpha)")
    if a_min >= level_alpha:
        raise FullFieldError(
            f"no surface: the smallest alpha {where} is {a_min:.4g}, not below the level "
            f"{level_alpha:.4g}; the whole box is occupied (enlarge the box, or raise level_alpha)")
    filled = None if fill_radius is None else fill_interior_(alpha, level_alpha, box[0], spacing, fill_radius,
                                                             free_points, seen_grid)
    if filled is not None and not alpha.min() < level_alpha:
        raise FullFieldError(
            f"no surface: at the level {level_alpha:.4g} every grid vertex {where} is solid or enclosed by "
            f"solid once the interior is filled; the whole box is occupied (enlarge the box, raise "
            f"level_alpha, or fill less)")

    verts, faces, _, _ = marching_cubes(alpha, level=float(level_alpha),
                                        spacing=tuple(float(s) for s in spacing),
                                        gradient_direction="ascent", allow_degenerate=False)
    del alpha, grid
    if len(faces) == 0:
        raise EmptyFieldError(f"no surface: marching cubes found no faces {where} at level {level_alpha:.4g}")
    verts = verts.astype(np.float64) + box[0]
    mesh = trimesh.Trimesh(verts, faces.astype(np.int64), process=False)
    mesh, kept, dropped, faces_dropped = _drop_floaters(mesh, min_component_fraction)

    decimation = None
    if max_faces is not None:
        before = len(mesh.faces)
        mesh, smoothed = decimate_mesh(mesh, int(max_faces))
        decimation = {"max_faces": int(max_faces), "faces_before": int(before), "faces_after": int(len(mesh.faces)),
                      "smoothed": smoothed, "within_budget": bool(len(mesh.faces) <= int(max_faces))}

    normals = np.asarray(mesh.vertex_normals, np.float64)
    colors = vertex_colors(color_fn, np.asarray(mesh.vertices), normals, chunk, device)
    mesh = trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces),
                           vertex_colors=colors, process=False)
    stats = {
        "vertices": int(len(mesh.vertices)),
        "faces": int(len(mesh.faces)),
        "components_kept": kept,
        "components_dropped": dropped,
        "faces_dropped": faces_dropped,
        "volume": float(mesh.volume),
        "watertight": bool(mesh.is_watertight),
        "bounds": np.asarray(mesh.bounds).tolist(),
        "level": float(level_alpha),
        "level_calibration": calibration,
        "interior_filled_voxels": filled,
        "step": float(step),
        "alpha_min": a_min,
        "alpha_max": a_max,
        "resolution": list(res),
        "decimated": bool(decimation is not None and decimation["faces_after"] < decimation["faces_before"]),
        "decimation": decimation,
        "seconds": time.perf_counter() - t0,
    }
    return MeshResult(mesh, stats)


# -- colours from short inward rays ----------------------------------------------------------

@torch.no_grad()
def inward_ray_colors(render_fn: RenderFn, vertices, normals, offset: float, length: float,
                      chunk: int = 2 ** 13, device: torch.device | str = "cpu") -> np.ndarray:
    """Colour surface points by rendering a short ray that looks at each one from outside.

    vertices: (M, 3) world points; normals: (M, 3) directions out of the surface toward the
    viewer (the outward normals, or `facing_camera`'s directions; normalised here), tensors or
    arrays. Ray k starts at vertices[k] + offset * n_k and points along -n_k; it is rendered over
    t in [0, length] (world units; `length` is the whole ray, so it crosses the surface when
    length > offset; e.g. offset = 2 voxels, length = 4 voxels).
    render_fn(origins (m, 3) float32, dirs (m, 3) float32 unit, near: float, far: float)
        -> rgb (m, 3) in 0..1, called with at most `chunk` rays at a time on `device`. Each ray
        costs the field as many points as render_fn samples along it (32 for
        `rtrf.render.render_segment`), so the default 2^13 rays bound a call to about 2^18 points,
        the same as `extract_mesh`'s density chunk.
    Returns (M, 3) float32 numpy array.
    """
    v = torch.as_tensor(_to_numpy(vertices), dtype=torch.float32).reshape(-1, 3)
    n = torch.as_tensor(_to_numpy(normals), dtype=torch.float32).reshape(-1, 3)
    if v.shape != n.shape:
        raise ValueError(f"vertices {tuple(v.shape)} and normals {tuple(n.shape)} differ in shape")
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    out = np.empty((len(v), 3), np.float32)
    for start in range(0, len(v), chunk):
        sl = slice(start, min(start + chunk, len(v)))
        nn = n[sl].to(device)
        origins = v[sl].to(device) + float(offset) * nn
        rgb = _to_numpy(render_fn(origins, -nn, 0.0, float(length))).reshape(-1, 3)
        if len(rgb) != sl.stop - sl.start:
            raise ValueError(f"render_fn returned {len(rgb)} colours for {sl.stop - sl.start} rays")
        out[sl] = rgb
    return out


def facing_camera(points: torch.Tensor, normals: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """(M, 3) unit directions from each point toward the camera that sees it most frontally.

    points, normals: (M, 3) world points and their outward normals; centres: (K, 3) camera
    centres. For each point, the camera whose direction from the point makes the smallest angle
    with its normal (occlusion is not checked). Colouring along such a direction asks the field
    for a view it was trained on, where the normal itself (straight down onto a floor seen from
    a 25-degree orbit, say) may be a direction no photo had.
    """
    facing = normals @ centres.T - (normals * points).sum(-1, keepdim=True)     # (M, K): (c - p) . n
    distance = torch.cdist(points, centres).clamp_min(1e-12)                   # (M, K): |c - p|
    best = (facing / distance).argmax(dim=1)                                   # (M,)
    return torch.nn.functional.normalize(centres[best] - points, dim=-1)


# -- colours from the photos -----------------------------------------------------------------

def bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(H, W, C) image at pixel coordinates u, v (N,) each (pixel k spans [k, k + 1), its centre at
    k + 0.5; outside the image the nearest edge pixel) -> (N, C) float64."""
    h, w = image.shape[:2]
    x, y = np.clip(u - 0.5, 0, w - 1), np.clip(v - 0.5, 0, h - 1)
    x0, y0 = np.minimum(x.astype(np.int64), max(w - 2, 0)), np.minimum(y.astype(np.int64), max(h - 2, 0))
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    img = np.asarray(image)

    def at(yy: np.ndarray, xx: np.ndarray) -> np.ndarray:   # gather first, then widen to float64
        return img[yy, xx].astype(np.float64)

    return (at(y0, x0) * (1 - fx) * (1 - fy) + at(y0, x1) * fx * (1 - fy)
            + at(y1, x0) * (1 - fx) * fy + at(y1, x1) * fx * fy)


def _photo_weights(points: np.ndarray, normals: np.ndarray, cameras, k: int,
                   visible: Callable[[int, np.ndarray], np.ndarray]) -> np.ndarray:
    """(N,) weight of photo k (camera k at its image's size) for points (N, 3) with unit normals:
    (f_k cos / |c_k - p|)^2, the photo's pixels per unit of surface area there, where it sees the
    point from its front (cos = n . (c_k - p) / |c_k - p| > 0), inside the image and unblocked
    (`visible`); 0 elsewhere."""
    u, v, z = cameras.project(k, points)
    d = cameras.centers[k] - points
    dist = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
    cos = (normals * d).sum(1) / dist
    ok = (z > 0) & (cos > 0) & (u >= 0) & (u < cameras.width[k]) & (v >= 0) & (v < cameras.height[k])
    ok[ok] = visible(k, points[ok])
    return np.where(ok, (float(cameras.fx[k]) * cos / dist) ** 2, 0.0)


def _unit_rows(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, np.float64).reshape(-1, 3)
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)


def photo_colors(points: np.ndarray, normals: np.ndarray, cameras, images: Iterable[np.ndarray],
                 visible: Callable[[int, np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Colours of surface points read from the photos that see them (projective texturing).

    points, normals: (M, 3) world points and their outward normals; cameras: `rtrf.cameras.Cameras`,
    K views at their images' sizes; images: K images in camera order, each (H_k, W_k, 4) float32,
    colour premultiplied by alpha and alpha, in 0..1 (alpha 1 for an ordinary photo), read one at a
    time; visible(k, points) -> (M,) bool: photo k's view of the point is not blocked.
    Each photo that sees a point from its front (the point inside the image) gives its bilinear
    colour, weighted by `_photo_weights`, (f_k cos / |c_k - p|)^2, the number of its pixels per unit
    of surface area there, so the closest and most frontal views dominate, and by the pixel's
    alpha. The photos hold the colour at their full resolution, which a field trained on fewer
    pixels, or from few views, blurs.
    Returns rgb (M, 3) float32 in 0..1 (0 where no photo sees the point) and seen (M,) bool.
    """
    p, n = np.asarray(points, np.float64).reshape(-1, 3), _unit_rows(normals)
    color, weight = np.zeros((len(p), 3)), np.zeros(len(p))
    for k, image in enumerate(images):
        wk = _photo_weights(p, n, cameras, k, visible)
        ok = wk > 0
        if not ok.any():
            continue
        u, v, _ = cameras.project(k, p[ok])
        rgba = bilinear(image, u, v)
        color[ok] += wk[ok, None] * rgba[:, :3]
        weight[ok] += wk[ok] * rgba[:, 3]
    seen = weight > 0
    rgb = np.zeros((len(p), 3), np.float32)
    rgb[seen] = np.clip(color[seen] / weight[seen, None], 0.0, 1.0)
    return rgb, seen


def photo_agreement(points: np.ndarray, normals: np.ndarray, colors: np.ndarray, cameras,
                    images: Iterable[np.ndarray], visible: Callable[[int, np.ndarray], np.ndarray]) -> dict:
    """How well the colours of surface points match photos that did not make them (a check against
    held-out views, which needs no ground truth).

    points, normals: (M, 3); colors: (M, 3) in 0..1; cameras, images, visible: as in `photo_colors`.
    Over every (point, photo) pair where the photo sees the point from its front, inside the image
    and unblocked (`_photo_weights` > 0): the mean absolute difference between the point's colour
    and the photo's (bilinear) over rgb, each pair weighted by the pixel's alpha (a transparent
    pixel shows nothing to compare with).
    Returns {"mean_abs_error": 0..1, None without a pair; "pairs": pairs of nonzero weight;
    "photos": K}.
    """
    p, n = np.asarray(points, np.float64).reshape(-1, 3), _unit_rows(normals)
    c = np.asarray(colors, np.float64).reshape(-1, 3)
    total, weight, pairs = 0.0, 0.0, 0
    for k, image in enumerate(images):
        ok = _photo_weights(p, n, cameras, k, visible) > 0
        if not ok.any():
            continue
        u, v, _ = cameras.project(k, p[ok])
        rgba = bilinear(image, u, v)
        a = rgba[:, 3]
        total += float(np.abs(rgba[:, :3] - a[:, None] * c[ok]).mean(1).sum())   # premultiplied: alpha |photo - c|
        weight += float(a.sum())
        pairs += int((a > 0).sum())
    return {"mean_abs_error": total / weight if weight > 0 else None, "pairs": pairs, "photos": len(cameras)}


# -- vertices moved to where the photos agree ------------------------------------------------

REFINE_STEPS = 41
"""Offsets `photo_disagreement` tries along each normal, evenly spaced over [-max_offset, max_offset]."""

REFINE_MIN_DIP = 0.5
"""`best_offsets` moves a point only where the photos' disagreement at the best offset is below
this fraction of its mean over all the offsets tried: a clear minimum. On a surface without texture
the disagreement is flat and the point stays."""

REFINE_MIN_CONTRAST = (1.0 / 255.0) ** 2
"""...and only where that mean exceeds the variance of one 8-bit level (colour in 0..1, summed over
rgb): below it the photos cannot tell the offsets apart."""

REFINE_POOL_RINGS = 2
"""`refine_vertices` averages each vertex's disagreement with its neighbours' up to this many edges
away (`_pool_rings`): about 19 vertices, a patch a few pixels wide in the photos."""


def photo_disagreement(points: np.ndarray, normals: np.ndarray, cameras, images: Iterable[np.ndarray],
                       visible: Callable[[int, np.ndarray], np.ndarray], max_offset: float,
                       steps: int = REFINE_STEPS) -> tuple[np.ndarray, np.ndarray]:
    """How much the photos that see each surface point disagree along its normal line
    (multi-view photo-consistency, one line per point).

    points, normals: (M, 3) world points and their outward normals; cameras, images, visible: as in
    `photo_colors` (each image read once); max_offset: world units.
    The photos that see a point (`_photo_weights`, at the point itself) are read at `steps` points
    p + t n, t evenly over [-max_offset, max_offset]; at each t their disagreement is the weighted
    variance of their colours (weights `_photo_weights` times the pixel's alpha, summed over rgb).
    Where the surface truly lies the photos show the same texture point and agree; off it, each
    shows a different point.
    Returns t (S,) world units and cost (S, M) float32: NaN where fewer than two photos see the
    point, or every photo reads a transparent pixel there (beyond an alpha photo's silhouette).
    """
    p, n = np.asarray(points, np.float64).reshape(-1, 3), _unit_rows(normals)
    if not max_offset > 0 or steps < 3:
        raise ValueError(f"max_offset must be positive and steps at least 3, got {max_offset}, {steps}")
    t = np.linspace(-max_offset, max_offset, steps)
    cost = np.full((steps, len(p)), np.nan, np.float32)
    weights = np.array([_photo_weights(p, n, cameras, k, visible) for k in range(len(cameras))]).reshape(-1, len(p))
    cand = np.flatnonzero((weights > 0).sum(0) >= 2)
    if not len(cand):
        return t, cost
    # sums of w * colour, w * |colour|^2 and w; float32 (their rounding, ~1e-7 of a colour, lies far
    # below REFINE_MIN_CONTRAST) halves the memory: 41 x 20 bytes a point, 0.5 GB for 600,000
    s1 = np.zeros((steps, len(cand), 3), np.float32)
    s2 = np.zeros((steps, len(cand)), np.float32)
    sw = np.zeros((steps, len(cand)), np.float32)
    pc, nc = p[cand], n[cand]
    for k, image in enumerate(images):
        sel = np.flatnonzero(weights[k, cand] > 0)
        if not len(sel):
            continue
        wk = weights[k, cand[sel]]
        for i, ti in enumerate(t):
            u, v, _ = cameras.project(k, pc[sel] + ti * nc[sel])
            rgba = bilinear(image, u, v)
            a = np.maximum(rgba[:, 3], 1e-6)
            rgb = rgba[:, :3] / a[:, None]               # premultiplied -> colour
            w = wk * rgba[:, 3]
            s1[i, sel] += w[:, None] * rgb
            s2[i, sel] += w * (rgb * rgb).sum(1)
            sw[i, sel] += w
    with np.errstate(invalid="ignore", divide="ignore"):
        s1 /= sw[..., None]                                         # the mean colour, in place
        cost[:, cand] = np.where(sw > 0, s2 / sw - np.einsum("smc,smc->sm", s1, s1), np.nan)
    return t, cost


def best_offsets(t: np.ndarray, cost: np.ndarray, min_dip: float = REFINE_MIN_DIP) -> tuple[np.ndarray, np.ndarray]:
    """The offset along each line where `cost` (S, M), sampled at t (S,), is least; NaN: no sample.
    The best sample is refined by a parabola through it and its neighbours. A point gets an offset
    only where its best sample lies strictly inside the range and below `min_dip` times the mean
    cost over the range, a mean above `REFINE_MIN_CONTRAST`.
    Returns offsets (M,) float64, units of t (0 where the point stays), and moved (M,) bool."""
    c = np.where(np.isnan(cost), np.inf, cost).astype(np.float64)
    steps, m = c.shape
    best = np.argmin(c, 0)
    cols = np.arange(m)
    lowest = c[best, cols]
    finite = np.isfinite(c)
    average = np.where(finite, c, 0.0).sum(0) / np.maximum(finite.sum(0), 1)
    inside = (best > 0) & (best < steps - 1)
    ok = np.isfinite(lowest) & inside & (lowest < min_dip * average) & (average > REFINE_MIN_CONTRAST)
    b = np.clip(best, 1, steps - 2)
    c0, c1, c2 = c[b - 1, cols], c[b, cols], c[b + 1, cols]
    with np.errstate(invalid="ignore"):
        curvature = c0 - 2 * c1 + c2
        good = np.isfinite(curvature) & (curvature > 0)
        shift = np.where(good, 0.5 * (c0 - c2) / np.where(good, curvature, 1.0), 0.0)
    offsets = np.zeros(m)
    offsets[ok] = t[b[ok]] + np.clip(shift[ok], -0.5, 0.5) * (t[1] - t[0])
    return offsets, ok


def _pool_rings(mesh: trimesh.Trimesh, cost: np.ndarray, rings: int) -> np.ndarray:
    """cost (S, V) per vertex averaged with its neighbours up to `rings` edges away, sample by
    sample, over the samples that are not NaN (NaN where none is): a patch of surface, as a stereo
    matcher sums its cost over a window, so that one noisy pixel does not decide a vertex."""
    from scipy.sparse import coo_matrix, identity

    e = np.asarray(mesh.edges_unique)
    v = len(mesh.vertices)
    a = coo_matrix((np.ones(2 * len(e), np.float32), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                   shape=(v, v)).tocsr() + identity(v, np.float32, format="csr")
    reach = a
    for _ in range(rings - 1):
        reach = reach @ a
    reach.data[:] = 1.0
    have = ~np.isnan(cost)
    total = reach @ np.where(have, cost, 0.0).T.astype(np.float32)
    count = reach @ have.T.astype(np.float32)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.nan).T.astype(np.float32)


def _ring_median(mesh: trimesh.Trimesh, offsets: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """offsets (V,) along the vertex normals, replaced where `valid` by the median of the vertex's own
    and of what its valid one-ring neighbours (edges of the mesh) say: a neighbour moved to q puts
    the surface at (q - p) . n along this vertex's normal n. Elsewhere unchanged."""
    p, n = np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals)
    q = p + offsets[:, None] * n
    e = np.asarray(mesh.edges_unique)
    src, dst = np.concatenate([e[:, 0], e[:, 1]]), np.concatenate([e[:, 1], e[:, 0]])
    keep = valid[src] & valid[dst]
    order = np.argsort(src[keep], kind="stable")
    src, dst = src[keep][order], dst[keep][order]
    counts = np.bincount(src, minlength=len(offsets))
    table = np.full((len(offsets), int(counts.max(initial=0)) + 1), np.nan)
    table[:, 0] = offsets
    table[src, np.arange(len(src)) - (np.cumsum(counts) - counts)[src] + 1] = ((q[dst] - p[src]) * n[src]).sum(1)
    out = np.asarray(offsets, np.float64).copy()
    out[valid] = np.nanmedian(table[valid], axis=1)
    return out


REFINE_MAX_TURN_DEG = 60.0
"""No face may turn by more than this (degrees) when its vertices move: marching cubes leaves
slivers, which two nearby offsets a fraction of a cell apart would fold over."""

REFINE_UNFOLD_HALVINGS = 4
"""`_unfold` halves the offsets of a face that turns too far this many times, then sets them to 0."""


def _unfold(faces: np.ndarray, verts: np.ndarray, normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """offsets (V,) along the vertex normals (V, 3) of verts (V, 3), shrunk so that no face (F, 3)
    turns by more than `REFINE_MAX_TURN_DEG`: the vertices of a face that would turn further halve
    their offsets, up to `REFINE_UNFOLD_HALVINGS` times, then go back to 0 (a face whose vertices
    all stay does not turn, so this ends)."""
    def face_normals(v: np.ndarray) -> np.ndarray:   # unnormalised, (F, 3)
        return np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])

    n0 = face_normals(verts)
    n0_len = np.linalg.norm(n0, axis=1)
    limit = math.cos(math.radians(REFINE_MAX_TURN_DEG))
    out = np.asarray(offsets, np.float64).copy()
    tries = 0
    while True:
        n1 = face_normals(verts + out[:, None] * normals)
        bad = (n0 * n1).sum(1) <= limit * n0_len * np.linalg.norm(n1, axis=1)
        if not bad.any():
            return out
        ids = np.unique(faces[bad])
        out[ids] = out[ids] * 0.5 if tries < REFINE_UNFOLD_HALVINGS else 0.0
        tries += 1


def refine_vertices(mesh: trimesh.Trimesh, cameras, images: Iterable[np.ndarray],
                    visible: Callable[[int, np.ndarray], np.ndarray], max_offset: float) -> dict:
    """Move the mesh's vertices (in place) along their normals to where the photos agree best.

    A field trained on a few views puts its surface a few grid cells from the truth; the photos,
    at their full resolution, put it within a fraction of a cell where their texture allows.
    Each vertex's `photo_disagreement` along its normal (cameras, images, visible as there;
    max_offset world units), averaged over its neighbours up to `REFINE_POOL_RINGS` edges away
    (`_pool_rings`), gives its offset (`best_offsets`); a median with what each moved vertex's moved
    one-ring neighbours say (`_ring_median`) removes the odd wrong minimum, and offsets that would
    turn a face by more than `REFINE_MAX_TURN_DEG` shrink (`_unfold`). Vertices without a clear
    minimum (fewer than two photos see them and their neighbours, or no texture) stay; the faces do
    not change. The offsets still differ from vertex to vertex by a fraction of a cell, so the
    surface is rougher than marching cubes left it: a few Taubin passes afterwards (the mesh
    stage's `mesh.smooth`) take that out. Returns {"moved": vertices moved, "median_offset": the
    median |offset| of those, world units}.
    """
    verts, normals = np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals)
    t, cost = photo_disagreement(verts, normals, cameras, images, visible, max_offset)
    offsets, moved = best_offsets(t, _pool_rings(mesh, cost, REFINE_POOL_RINGS))
    if moved.any():
        offsets = _unfold(np.asarray(mesh.faces), verts, normals, _ring_median(mesh, offsets, moved))
        mesh.vertices = verts + offsets[:, None] * normals
    moved = offsets != 0
    median = float(np.median(np.abs(offsets[moved]))) if moved.any() else 0.0
    return {"moved": int(moved.sum()), "median_offset": median}


# -- output ----------------------------------------------------------------------------------

def _check_similarity(transform: np.ndarray) -> np.ndarray:
    t = np.asarray(transform, np.float64)
    if t.shape != (4, 4):
        raise ValueError(f"transform must be a 4x4 matrix, got shape {t.shape}")
    if not np.allclose(t[3], [0, 0, 0, 1]):
        raise ValueError(f"transform's last row must be [0, 0, 0, 1], got {t[3].tolist()}")
    a = t[:3, :3]
    s2 = np.mean(np.sum(a * a, axis=0))
    if s2 <= 0 or not np.allclose(a.T @ a, s2 * np.eye(3), rtol=1e-6, atol=1e-9 * max(1.0, s2)):
        raise ValueError("transform must be a similarity (rotation times uniform scale, plus translation)")
    return t


def _atomic_export(mesh: trimesh.Trimesh, path: Path, file_type: str, **kwargs) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        data = mesh.export(file_type=file_type, **kwargs)
        tmp.write_bytes(data if isinstance(data, bytes) else data.encode())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def save_mesh(mesh: trimesh.Trimesh, ply_path: str | Path, glb_path: str | Path | None = None,
              transform: np.ndarray | None = None) -> trimesh.Trimesh:
    """Write a binary PLY (with RGBA uint8 vertex colours) and optionally a GLB.

    transform: optional (4, 4) similarity (rotation times uniform scale, plus translation)
        applied to a copy of the mesh before writing, e.g. the inverse of the scene normalisation
        to go back to the capture's own frame; `mesh` itself is not changed.
    Each file is written to a temporary name in its folder and then renamed. Returns the mesh as
    written.
    """
    out = mesh.copy()
    if transform is not None:
        out.apply_transform(_check_similarity(transform))
    _atomic_export(out, Path(ply_path), "ply", encoding="binary")
    if glb_path is not None:
        _atomic_export(out, Path(glb_path), "glb")
    return out


# -- evaluation ------------------------------------------------------------------------------

def fscore(pred: trimesh.Trimesh, gt: trimesh.Trimesh, threshold: float, n_samples: int = 100000,
           seed: int = 0) -> dict[str, float]:
    """Surface precision, recall and F-score at a distance threshold.

    n_samples points are sampled uniformly (by area) on each surface; precision is the fraction of
    pred points within `threshold` (world units) of the nearest gt point, recall the fraction of
    gt points within `threshold` of the nearest pred point, fscore = 2PR / (P + R) (0 when both
    are 0). Both surfaces are sampled with the same `seed`, so a mesh against itself scores 1.
    Returns {"precision", "recall", "fscore", "threshold", "n_samples"}.
    """
    if len(pred.faces) == 0 or len(gt.faces) == 0:
        raise ValueError("fscore needs two meshes with faces")
    p, _ = trimesh.sample.sample_surface(pred, int(n_samples), seed=seed)
    g, _ = trimesh.sample.sample_surface(gt, int(n_samples), seed=seed)
    return dict(point_fscore(p, g, threshold), threshold=float(threshold), n_samples=int(n_samples))


def point_fscore(pred: np.ndarray, truth: np.ndarray, threshold: float,
                 truth_tree=None, checked: np.ndarray | None = None) -> dict[str, float]:
    """Precision (pred points within `threshold` of a truth point), recall (truth points within
    `threshold` of a pred point) and their harmonic mean, of two (N, 3) point sets in world units.
    truth_tree: a cKDTree of `truth` to reuse. checked: (N,) bool, the pred points precision is
    taken over (None: all; none checked: precision 1). Returns {"precision", "recall", "fscore"}."""
    from scipy.spatial import cKDTree

    tree = cKDTree(truth) if truth_tree is None else truth_tree
    judged = pred if checked is None else pred[checked]
    precision = float(np.mean(tree.query(judged)[0] <= threshold)) if len(judged) else 1.0
    recall = float(np.mean(cKDTree(pred).query(truth)[0] <= threshold))
    f = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    return {"precision": precision, "recall": recall, "fscore": float(f)}
