"""What a ray sees behind the box: a constant colour (masked data) or a learned colour per direction."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .fields.layers import relu_linear
from .sh import sh_basis

BACKGROUND_COLORS = {"white": (1.0, 1.0, 1.0), "black": (0.0, 0.0, 0.0)}
CONTRACTED = "contracted"
"""The background kind of unbounded captures: the field itself covers the space outside the box
(contracted, `rtrf.contraction`), and a learned colour per direction what lies beyond its reach."""


class DirectionalBackground(nn.Module):
    """Learned background colour for unmasked captures: a small MLP on the view direction.

    Lets the field leave distant scenery to the background instead of filling the box with fog.
    """

    def __init__(self, width: int = 32, sh_degree: int = 3) -> None:
        super().__init__()
        self.sh_degree = sh_degree
        self.l1 = relu_linear((sh_degree + 1) ** 2, width)
        self.l2 = relu_linear(width, 3)

    def forward(self, dirs: torch.Tensor) -> torch.Tensor:
        """Unit directions (N, 3) -> RGB (N, 3) in [0, 1]."""
        return torch.sigmoid(self.l2(F.relu(self.l1(sh_basis(dirs, self.sh_degree)))))


class ConstantBackground(nn.Module):
    """A fixed background colour (masked data composited over white, black, ...)."""

    def __init__(self, rgb: tuple[float, float, float]) -> None:
        super().__init__()
        self.register_buffer("rgb", torch.tensor(rgb, dtype=torch.float32))

    def forward(self, dirs: torch.Tensor) -> torch.Tensor:
        """Directions (N, 3) -> the colour (N, 3)."""
        return self.rgb.to(dirs.device).expand(dirs.shape[0], 3)


def make_background(kind: str) -> nn.Module:
    """ "white"/"black": constant (masked data); "learned": a direction MLP (unmasked captures of a
    bounded scene); "contracted": the same MLP behind a field over all of space (`CONTRACTED`)."""
    if kind in BACKGROUND_COLORS:
        return ConstantBackground(BACKGROUND_COLORS[kind])
    if kind in ("learned", CONTRACTED):
        return DirectionalBackground()
    raise ValueError(f"unknown background {kind!r}: use white, black, learned or {CONTRACTED}")
