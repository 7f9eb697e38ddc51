"""The scene contraction of unbounded captures: all of space folded into a cube twice the box.

Mip-NeRF 360's contraction with the max norm (as MERF and nerfstudio's scene contraction with
`order=inf`), in box coordinates (the box is [-1, 1]^3):

    contract(x) = x                              where |x|_inf <= 1,
                  (2 - 1 / |x|_inf) x / |x|_inf  elsewhere,

so the box keeps its coordinates and everything outside lands in the shell 1 < |c|_inf < 2, the
point at infinity on its outer face. The map is continuous (both branches give x on |x|_inf = 1)
and one-to-one; distances outside shrink like 1 / |x|_inf^2, which is why samples outside the box
are spaced in inverse distance (`rtrf.sampling`).
"""

from __future__ import annotations

import torch

CONTRACTED_EXTENT = 2.0
"""Half the side of the contracted cube: every contracted point has |c|_inf < this."""


def box_coords(x: torch.Tensor, aabb: torch.Tensor) -> torch.Tensor:
    """World points (N, 3) -> box coordinates (N, 3): the box aabb (2, 3) is [-1, 1]^3."""
    return 2 * (x - aabb[0]) / (aabb[1] - aabb[0]) - 1


def contract(x: torch.Tensor) -> torch.Tensor:
    """Box coordinates (N, 3) (the box is [-1, 1]^3, any finite value) -> contracted (N, 3), |c|_inf < 2."""
    s = x.abs().amax(-1, keepdim=True)
    outside = s > 1
    s = torch.where(outside, s, torch.ones_like(s))  # no division by a norm near 0 inside
    return torch.where(outside, (CONTRACTED_EXTENT - 1 / s) * x / s, x)


def uncontract(c: torch.Tensor) -> torch.Tensor:
    """The inverse of `contract`: contracted (N, 3) with |c|_inf < 2 -> box coordinates (N, 3)."""
    u = c.abs().amax(-1, keepdim=True)
    outside = u > 1
    u = torch.where(outside, u, torch.ones_like(u))
    s = 1 / (CONTRACTED_EXTENT - u)  # |x|_inf of the preimage
    return torch.where(outside, c * (s / u), c)
