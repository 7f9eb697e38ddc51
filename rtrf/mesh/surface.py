"""From an alpha grid to a clean triangle surface: marching cubes and floater removal."""

from __future__ import annotations

import numpy as np
import trimesh

from .fill import fill_interior_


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


def level_surface(
    alpha: np.ndarray,
    level: float,
    origin,
    spacing,
    min_component_fraction: float = 0.02,
    fill_radius: float | None = None,
    free_points: np.ndarray | None = None,
    seen: np.ndarray | None = None,
) -> trimesh.Trimesh:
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
    verts, faces, _, _ = marching_cubes(
        alpha, level=float(level), spacing=tuple(float(x) for x in spacing), gradient_direction="ascent"
    )
    mesh = trimesh.Trimesh(verts.astype(np.float64) + np.asarray(origin, np.float64), faces, process=False)
    return _drop_floaters(mesh, min_component_fraction)[0]
