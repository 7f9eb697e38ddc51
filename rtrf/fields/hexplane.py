"""The `hexplane` baseline: HexPlane's field in this project's modules, as `tensorf-vm` is TensoRF's.

The `tensorf-vm` field on HexPlane's six planes (XY.ZT, XZ.YT, YZ.XT over (x, y, z, t)): a density
grid summed over components and channels through softplus(x + shift) x distance scale, an
appearance grid (concatenated) through a linear basis into the small shading MLP. No coordinate
input, no curriculum, no time input to the MLP (the planes carry it).
"""

from __future__ import annotations

from .rtrf_dynamic import SpaceTime
from .tensorf_vm import TensoRFField


class HexPlaneField(SpaceTime, TensoRFField):
    """HexPlane's field over an axis-aligned box: times t (N,) in [-1, 1] required; `grid` holds the
    density and appearance grids.

    Args:
        config: architecture (curriculum_start == curriculum_end: it has no curriculum).
        aabb: (2, 3) box in world units.
        resolution: initial vertices per spatial axis (3 ints; time_cells_init are added) or the
            4 of a checkpoint.
    """
