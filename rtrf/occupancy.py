"""A binary occupancy grid over the scene box that lets the sampler skip empty space."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .contraction import CONTRACTED_EXTENT, box_coords, contract, uncontract

REFINE_POINTS = 2
"""Points per axis at which `OccupancyGrid.refined` tests each of its cells (2: a lattice of four
points per cell side of the grid it refines)."""


class OccupancyGrid(nn.Module):
    """Cells of the field's domain marked occupied where the field's opacity can be seen.

    Args:
        aabb: (2, 3) box, world units.
        resolution: cells per axis (3 ints).
        outer_samples: 0 for a grid over the box; else the cells cover the contracted cube of
            `rtrf.contraction` (all of space, the box in its middle half), for a sampler that takes
            this many samples of a ray behind the box (`rtrf.sampling.Sampler.outer_samples`).
    All cells start occupied; `update` re-marks them from the field's density.
    """

    def __init__(self, aabb: torch.Tensor, resolution: list[int], outer_samples: int = 0) -> None:
        super().__init__()
        self.register_buffer("aabb", torch.as_tensor(aabb, dtype=torch.float32).reshape(2, 3).clone())
        self.register_buffer("occupied", torch.ones(*resolution, dtype=torch.bool))
        self.outer_samples = outer_samples
        self._dilation: tuple | None = None  # (occupied, its _version, radius, the dilated grid)

    @property
    def contracted(self) -> bool:
        return self.outer_samples > 0

    def unit(self, xyz: torch.Tensor) -> torch.Tensor:
        """World points (N, 3) -> the grid's coordinates (N, 3), [0, 1]^3 over its domain."""
        xn = box_coords(xyz, self.aabb)
        if self.contracted:
            xn = contract(xn) / CONTRACTED_EXTENT
        return (xn + 1) / 2

    def world(self, unit: torch.Tensor) -> torch.Tensor:
        """The inverse of `unit`: grid coordinates (N, 3) in [0, 1)^3 -> world points (N, 3)."""
        xn = 2 * unit - 1
        if self.contracted:
            xn = uncontract(xn * CONTRACTED_EXTENT)
        return self.aabb[0] + (xn + 1) / 2 * (self.aabb[1] - self.aabb[0])

    @property
    def resolution(self) -> torch.Tensor:
        """(3,) float32, the cells per axis."""
        return torch.tensor(self.occupied.shape, dtype=torch.float32, device=self.aabb.device)

    def spacing(self, xyz: torch.Tensor, step: float) -> torch.Tensor:
        """(N,) the length of a sample's segment at world points (N, 3), world units: `step` in the box;
        outside it (a contracted grid) the outer samples' spacing, even in the contracted norm
        u = 2 - 1/s over `outer_samples` bins, so du = 1 / outer_samples and the world spacing
        ds / du = s^2 box half-sizes (s = |x|_inf in box coordinates), never below `step`."""
        if not self.contracted:
            return torch.full((xyz.shape[0],), step, device=xyz.device)
        s = box_coords(xyz, self.aabb).abs().amax(-1)
        outer = s**2 * float((self.aabb[1] - self.aabb[0]).mean() / 2) / self.outer_samples
        return torch.where(s > 1, outer.clamp(min=step), step)

    def box_fraction(self) -> float:
        """The occupied fraction of the cells whose centres lie in the box."""
        return float(self.occupied[self._box_cells()].float().mean())

    def _box_cells(self) -> torch.Tensor:
        """(X, Y, Z) bool: the cells whose centres lie in the box (all of a grid over the box)."""
        if not self.contracted:
            return torch.ones_like(self.occupied)
        axes = [(torch.arange(n, device=self.aabb.device) + 0.5) / n for n in self.occupied.shape]
        u = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1)  # cell centres, [0, 1]^3 of the cube
        return ((u - 0.5).abs() * 2 * CONTRACTED_EXTENT <= 1).all(-1)  # contracted |c|_inf <= 1

    def occupied_box(self) -> torch.Tensor | None:
        """(2, 3) the world box around the occupied cells of a grid over the box (None for a
        contracted grid, whose cells are not a box of world space, and for a grid without any)."""
        if self.contracted:
            return None
        occ = self.occupied
        spans = []
        for axis in range(3):
            other = tuple(a for a in range(3) if a != axis)
            idx = occ.any(dim=other).nonzero()[:, 0]
            if idx.numel() == 0:
                return None
            spans.append((int(idx[0]), int(idx[-1]) + 1))
        cells = torch.tensor(spans, dtype=torch.float32, device=self.aabb.device).T  # (2, 3) cell bounds
        size = self.aabb[1] - self.aabb[0]
        return self.aabb[0] + cells / torch.tensor(occ.shape, device=self.aabb.device) * size

    def cell_size(self) -> torch.Tensor:
        """(3,) the side of a cell along each axis, world units (a grid over the box only)."""
        return (self.aabb[1] - self.aabb[0]) / self.resolution

    def dilated(self, radius: int) -> OccupancyGrid:
        """A grid over the same domain whose cells are occupied where a cell within `radius` cells
        (per axis) of them is occupied here: a point in one of its empty cells has no occupied cell
        here within `radius` cell sides, per axis. Remembered for the grid's current cells (every
        rendered frame asks for the same one), recomputed once they change."""
        memo = self._dilation
        if memo is not None and memo[0] is self.occupied and memo[1:3] == (self.occupied._version, radius):
            return memo[3]
        grid = self.occupied[None, None].float()
        for axis in range(3):  # the max over a (2 radius + 1)^3 cube, one axis at a time
            kernel = [1, 1, 1]
            kernel[axis] = 2 * radius + 1
            grid = F.max_pool3d(grid, kernel, stride=1, padding=[k // 2 for k in kernel])
        out = OccupancyGrid(self.aabb, list(self.occupied.shape), self.outer_samples)
        out.occupied = grid[0, 0] > 0
        self._dilation = (self.occupied, self.occupied._version, radius, out)
        return out

    def cell_index(self, xyz: torch.Tensor) -> torch.Tensor:
        """World points (N, 3) -> integer cell indices (N, 3) long, clamped into the grid."""
        return self._clamped(self._cell_coords(xyz)).long()

    def lookup(self, xyz: torch.Tensor) -> torch.Tensor:
        """(N,) bool: whether the cell nearest each world point (N, 3) is occupied (`query` without
        its test of the domain: a point outside is judged by the cell it is clamped to)."""
        return self._at(self._clamped(self._cell_coords(xyz)))

    def query(self, xyz: torch.Tensor) -> torch.Tensor:
        """Occupancy (N,) bool at world points (N, 3); points outside the domain are empty."""
        c = self._cell_coords(xyz)
        inside = (c.amin(-1) >= 0) & ((c - self.resolution).amax(-1) <= 0)
        return self._at(self._clamped(c)) & inside

    def _cell_coords(self, xyz: torch.Tensor) -> torch.Tensor:
        """World points (N, 3) -> (N, 3) float, the grid's coordinates in cells: [0, res] per axis
        over its domain (for a grid over the box one multiply-add: the render's most frequent call)."""
        if self.contracted:
            return self.unit(xyz) * self.resolution
        scale = self.resolution / (self.aabb[1] - self.aabb[0])
        return torch.addcmul(-self.aabb[0] * scale, xyz, scale)

    def _clamped(self, c: torch.Tensor) -> torch.Tensor:
        """Cell coordinates (N, 3) -> the indices (N, 3) int32 of the cells they fall in, clamped
        into the grid (int32: the flat index of any grid here fits, and it gathers faster); a NaN
        coordinate (a ray that is not a ray) falls in cell 0: how clamp and the conversion treat a
        NaN differs between CPUs, an index outside the grid must not."""
        return torch.minimum(torch.nan_to_num(c, nan=0.0).clamp(min=0), self.resolution - 1).to(torch.int32)

    def _at(self, ijk: torch.Tensor) -> torch.Tensor:
        """(N,) bool: the occupancy of cells (N, 3) in the grid."""
        _, ny, nz = self.occupied.shape
        return self.occupied.reshape(-1)[(ijk[:, 0] * ny + ijk[:, 1]) * nz + ijk[:, 2]]

    @torch.no_grad()
    def update(
        self,
        density_fn,
        step: float,
        threshold: float,
        radius: int = 1,
        chunk: int = 65536,
        generator: torch.Generator | None = None,
    ) -> float:
        """Re-mark cells: occupied where alpha = 1 - exp(-sigma * spacing) exceeds `threshold`, or the
        mean alpha of the box's cells where that is lower (instant-ngp's rule: a field whose density
        has faded almost everywhere keeps its denser cells, and the samples there that let it
        recover, instead of losing them and with them their gradients). A field with no cell of the
        box above `threshold` (untrained) is judged at `threshold` alone: noise marks nothing.

        step: the sample spacing in the box, world units (`spacing` gives it outside). sigma is
        taken at one jittered point per cell (density_fn: (M, 3) -> (M,)); the cells within
        `radius` cells (per axis) of a marked one are marked too, so thin surfaces survive (the
        reference's 3^3 max-pool of alpha: radius 1). Returns the occupied fraction of all cells.
        """
        res = self.occupied.shape
        device = self.aabb.device
        axes = [torch.arange(n, device=device, dtype=torch.float32) for n in res]
        ijk = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        cells = torch.tensor(res, device=device, dtype=torch.float32)
        alpha = torch.empty(ijk.shape[0], device=device)
        for s in range(0, ijk.shape[0], chunk):
            jitter = torch.rand(ijk[s : s + chunk].shape, generator=generator, device="cpu").to(device)
            pts = self.world((ijk[s : s + chunk] + jitter) / cells)
            alpha[s : s + chunk] = self._alpha(density_fn, pts, step)
        alpha = alpha.reshape(res)
        self.occupied = alpha > self._level(alpha, threshold)
        if radius > 0:
            self.occupied = self.dilated(radius).occupied
        return float(self.occupied.float().mean())

    def _alpha(self, density_fn, pts: torch.Tensor, step: float) -> torch.Tensor:
        """(M,) the opacity of one sample's segment (`spacing`) at world points pts (M, 3)."""
        return 1 - torch.exp(-density_fn(pts).float() * self.spacing(pts, step))

    def _level(self, alpha: torch.Tensor, threshold: float) -> float:
        """The alpha above which a cell is occupied (`update`'s rule), from alpha (X, Y, Z) of every cell."""
        box = alpha[self._box_cells()]
        return min(threshold, float(box.mean())) if bool((box > threshold).any()) else threshold

    @torch.no_grad()
    def refined(self, density_fn, step: float, threshold: float, chunk: int = 65536) -> OccupancyGrid:
        """A grid of twice the cells per axis over the same domain, for rendering (after training):
        a cell of it is occupied where its parent cell here is and the field can be seen there.

        Each child of an occupied cell takes the largest alpha at REFINE_POINTS^3 evenly spread points
        in it (a lattice twice as fine as its cells), judged by `update`'s rule; the children within
        one child cell of a marked one are marked too (what lies between the lattice's points, as
        `update` dilates). Children of empty cells stay empty and are not evaluated, so this grid
        keeps a subset of this one's space: a surface's margin becomes one fine cell instead of one
        coarse one, and a frame evaluates fewer samples where the field is empty.

        density_fn: (M, 3) world points -> sigma (M,); step: the sample spacing in the box, world
        units; threshold: `update`'s.
        """
        parent = self.occupied
        for axis in range(3):
            parent = parent.repeat_interleave(2, axis)
        cells = parent.nonzero().to(torch.float32)  # (M, 3) the children of occupied cells
        device = self.aabb.device
        res = torch.tensor(parent.shape, device=device, dtype=torch.float32)
        k = (torch.arange(REFINE_POINTS, device=device, dtype=torch.float32) + 0.5) / REFINE_POINTS
        offsets = torch.stack(torch.meshgrid(k, k, k, indexing="ij"), -1).reshape(-1, 3)
        alpha = torch.zeros(cells.shape[0], device=device)
        for s in range(0, cells.shape[0], chunk):
            for offset in offsets:
                pts = self.world((cells[s : s + chunk] + offset) / res)
                alpha[s : s + chunk] = torch.maximum(alpha[s : s + chunk], self._alpha(density_fn, pts, step))
        fine = OccupancyGrid(self.aabb, list(parent.shape), self.outer_samples).to(device)
        full = torch.zeros(parent.shape, device=device)
        full[parent] = alpha
        fine.occupied = full > fine._level(full, threshold)
        fine.occupied = fine.dilated(1).occupied & parent
        return fine
