"""The density field sampled on a regular grid, in alpha, and predicates evaluated on that grid.

Grid convention: vertex [i, j, k] of an (Rx, Ry, Rz) grid spanning the box [[min xyz], [max xyz]]
(world units) lies at min + [i, j, k] * spacing, spacing = (max - min) / (R - 1) per axis.

Memory: one float32 (R, R, R) grid (512 MB at 512^3), converted to alpha in place; points are
generated and evaluated in chunks.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

DensityFn = Callable[[torch.Tensor], torch.Tensor]
"""points (M, 3) float32, world units -> sigma (M,), volume density per world unit (>= 0)."""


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


def grid_spacing(aabb, resolution: int | tuple) -> np.ndarray:
    """(3,) distance between neighbouring grid vertices, world units: (max - min) / (R - 1)."""
    box = _aabb_numpy(aabb)
    return (box[1] - box[0]) / (np.array(_resolution3(resolution), np.float64) - 1)


@torch.no_grad()
def density_grid(
    density_fn: DensityFn, aabb, resolution: int | tuple, chunk: int = 2**18, device: torch.device | str = "cpu"
) -> np.ndarray:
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
    axes = [
        torch.linspace(float(box[0, a]), float(box[1, a]), res[a], dtype=torch.float64, device=device).to(torch.float32)
        for a in range(3)
    ]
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
        out[start : start + len(idx)] = sigma.detach().to(torch.float32).cpu().numpy()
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


def grid_predicate(
    fn: Callable, origin, spacing, shape: tuple[int, int, int], stride: int = 1, chunk: int = 2**20
) -> np.ndarray:
    """bool `shape`: `fn` (world points (N, 3) -> (N,) bool) on the grid whose vertex
    [i, j, k] lies at origin + [i, j, k] * spacing, evaluated on every `stride`-th vertex (`chunk`
    points a call), every other vertex taking the value of its nearest evaluated one."""
    origin, spacing = np.asarray(origin, np.float64), np.asarray(spacing, np.float64)
    coarse = tuple(-(-n // stride) for n in shape)
    out = np.zeros(int(np.prod(coarse)), bool)
    for start in range(0, len(out), chunk):
        ijk = np.stack(np.unravel_index(np.arange(start, min(start + chunk, len(out))), coarse), axis=1)
        out[start : start + len(ijk)] = fn(origin + ijk * stride * spacing)
    nearest = [np.minimum(np.rint(np.arange(n) / stride).astype(np.int64), m - 1) for n, m in zip(shape, coarse)]
    return out.reshape(coarse)[np.ix_(*nearest)]
