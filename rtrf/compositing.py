"""The arithmetic of volume rendering along rays: transmittance and compositing weights, in float32
and with densities made safe first, for the renderers and the sampler's early termination alike."""

from __future__ import annotations

import torch

SIGMA_MAX = 1e10
"""Densities are clamped to this (per world unit) before compositing; +inf becomes it."""


def transmittance(sigma: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """Transmittance in front of each sample and behind the last: (R, S+1) float32.

    sigma, delta: (R, S), sigma per world unit (>= 0; NaN counts as 0, +inf as SIGMA_MAX), delta
    world units (>= 0). T_i = exp(-sum_{j<i} sigma_j delta_j): T_0 = 1, non-increasing along a ray.
    """
    sigma = torch.nan_to_num(sigma.float(), nan=0.0, posinf=SIGMA_MAX).clamp(0.0, SIGMA_MAX)
    cum = torch.cumsum(sigma * delta.float().clamp(min=0.0), dim=-1)
    return torch.exp(-torch.cat([torch.zeros_like(cum[:, :1]), cum], -1))


def composite_weights(sigma: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """Volume-rendering weights from densities and segment lengths along rays.

    sigma, delta: (R, S), sigma per world unit (>= 0, +inf allowed), delta world units (>= 0).
    Returns weights (R, S), float32: w_i = T_i - T_{i+1} with T_i = exp(-sum_{j<i} sigma_j delta_j).
    The weights are non-negative and sum to 1 - T_S <= 1; gradients stay finite.
    """
    trans = transmittance(sigma, delta)
    return (trans[:, :-1] - trans[:, 1:]).clamp(min=0.0)
