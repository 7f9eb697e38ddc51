"""The colour head the fields share: an MLP on [SH(d), features, d, PE(d)] (method.md, "Colour")."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..sh import positional_encoding, sh_basis
from .config import FieldConfig
from .layers import linear_over_blocks


def color_input_dim(c: FieldConfig, timed: bool = False) -> int:
    """Width of the colour head's input (`color_blocks`) for a config; timed: it also takes t."""
    n_sh = (c.sh_degree + 1) ** 2
    return (
        n_sh
        + c.feature_dim
        + 3
        + 6 * c.view_frequencies
        + 2 * c.feature_frequencies * (n_sh + c.feature_dim)
        + int(timed)
    )


def color_blocks(
    c: FieldConfig, features: torch.Tensor, dirs: torch.Tensor, times: torch.Tensor | None = None
) -> list[tuple[torch.Tensor, int]]:
    """The colour head's input, as (block (N, k), k) in order: [SH(d), features, d, PE(d)] and, with
    feature_frequencies > 0, PE of [SH(d), features] (the reference's colour input); with times
    (N,) in [-1, 1], t raw as the last column (the dynamic field's colour input)."""
    sh = sh_basis(dirs, c.sh_degree)
    feats = features.to(dirs.dtype)
    blocks = [sh, feats, dirs, positional_encoding(dirs, c.view_frequencies)]
    if c.feature_frequencies:
        blocks.append(positional_encoding(torch.cat([sh, feats], -1), c.feature_frequencies))
    if times is not None:
        blocks.append(times.to(dirs.dtype)[:, None])
    return [(b, b.shape[-1]) for b in blocks]


def color_head(
    c1: nn.Linear,
    c2: nn.Linear,
    c: FieldConfig,
    features: torch.Tensor,
    dirs: torch.Tensor,
    times: torch.Tensor | None = None,
) -> torch.Tensor:
    """RGB (N, 3) in [0, 1]: sigmoid(c2(ReLU(c1(colour input)))) from features (N, feature_dim),
    unit view directions (N, 3) and times (N,) or None; c1 takes `color_input_dim(c, times is not
    None)` inputs, c2 gives 3."""
    return torch.sigmoid(c2(F.relu_(linear_over_blocks(c1, color_blocks(c, features, dirs, times)))))
