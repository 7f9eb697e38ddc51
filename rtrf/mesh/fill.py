"""Interior fill: the voxels a solid encloses, set solid before marching cubes.

A radiance field only needs an opaque shell where the views see a surface: inside an object the
density it learns is low, and marching cubes then meshes the shell's inner wall too (the inside of
every solid object, a second surface a few cells behind the first). `interior` finds the voxels
enclosed by the solid, after closing the small gaps through which such a hollow leaks to the
outside, and `fill_interior_` fills them, so that the mesh is the outer surface only.

Memory: a few boolean grids and one int32 label grid (R^3 bytes each, 4 R^3 for the labels).
"""

from __future__ import annotations

import numpy as np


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
    reached[0] = False  # label 0: not space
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
    pad = radius + 1  # space beyond the grid is open: the closing cannot seal against its border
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
no view sees is empty instead, and stays open: a level low enough to take in its faint fog
would swell the object's base into that space."""


def fill_interior_(
    alpha: np.ndarray,
    level: float,
    origin,
    spacing,
    fill_radius: float,
    free_points: np.ndarray | None = None,
    seen: np.ndarray | None = None,
) -> int:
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
        ijk = np.rint(
            (np.asarray(free_points, np.float64).reshape(-1, 3) - np.asarray(origin, np.float64))
            / np.asarray(spacing, np.float64)
        ).astype(np.int64)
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
