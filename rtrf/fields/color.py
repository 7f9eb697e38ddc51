"""The colour head the fields share: an MLP on [SH(d), features, d, PE(d)] (method.md, "Colour").

Every column of that input but the features depends on the ray alone (with feature_frequencies 0,
the default), so `color_head` forms the first layer's share of them once per ray and adds it to
each sample's share of its features: the same layer, without the view encoding and its columns of
the product at every sample (BENCHMARKS.md, twenty-fifth session).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..sh import positional_encoding, sh_basis
from .config import FieldConfig
from .layers import linear_over_blocks, row_slices


def color_input_dim(c: FieldConfig, timed: bool = False) -> int:
    """Width of the colour head's input for a config; timed: it also takes t. Its columns, in
    order: SH(d), features, d, PE(d), PE([SH(d), features]) (with feature_frequencies > 0, the
    reference's colour input) and t raw (timed: the dynamic field's colour input)."""
    n_sh = (c.sh_degree + 1) ** 2
    return (
        n_sh
        + c.feature_dim
        + 3
        + 6 * c.view_frequencies
        + 2 * c.feature_frequencies * (n_sh + c.feature_dim)
        + int(timed)
    )


def _ray_share(c1: nn.Linear, c: FieldConfig, dirs: torch.Tensor, times: torch.Tensor | None) -> torch.Tensor:
    """c1's bias plus its product with the columns of the input that depend on the ray alone
    (SH(d), d, PE(d) and t): (R, c1.out_features) from unit directions dirs (R, 3) and times (R,)
    or None."""
    n_sh = (c.sh_degree + 1) ** 2
    blocks = [
        (sh_basis(dirs, c.sh_degree), n_sh),
        (None, c.feature_dim),
        (dirs, 3),
        (positional_encoding(dirs, c.view_frequencies), 6 * c.view_frequencies),
        (None, 2 * c.feature_frequencies * (n_sh + c.feature_dim)),
    ]
    if times is not None:
        blocks.append((times.to(dirs.dtype)[:, None], 1))
    return linear_over_blocks(c1, blocks)


def color_head(
    c1: nn.Linear,
    c2: nn.Linear,
    c: FieldConfig,
    features: torch.Tensor,
    dirs: torch.Tensor,
    times: torch.Tensor | None = None,
    ray: torch.Tensor | None = None,
) -> torch.Tensor:
    """RGB (M, 3) in [0, 1]: sigmoid(c2(ReLU(c1(colour input)))) at M samples.

    features: (M, feature_dim); dirs: (R, 3) unit view directions and times: (R,) in [-1, 1] or
    None, one per ray; ray: (M,) long, the ray (row of dirs) of each sample, or None when each
    sample has a ray of its own (R = M). c1 takes `color_input_dim(c, times is not None)` inputs,
    c2 gives 3. On the CPU the samples are taken in blocks of `row_slices`.
    """
    n_sh = (c.sh_degree + 1) ** 2
    pe_start = n_sh + c.feature_dim + 3 + 6 * c.view_frequencies
    n_pe = 2 * c.feature_frequencies * (n_sh + c.feature_dim)
    w_feat, w_pe = c1.weight[:, n_sh : n_sh + c.feature_dim], c1.weight[:, pe_start : pe_start + n_pe]
    shares = None  # (R, c1.out_features) with the samples' rays given
    if ray is not None:
        parts = [
            _ray_share(c1, c, dirs[s], None if times is None else times[s]) for s in row_slices(len(dirs), dirs.device)
        ]
        shares = torch.cat(parts)
    out = []
    for s in row_slices(features.shape[0], features.device):
        rows = s if ray is None else ray[s]  # the rows of dirs and times of these samples
        h = _ray_share(c1, c, dirs[s], None if times is None else times[s]) if ray is None else shares[rows]
        feats = features[s].to(h.dtype)
        h = torch.addmm(h, feats, w_feat.t().to(h.dtype))
        if c.feature_frequencies:
            sh_feats = torch.cat([sh_basis(dirs[rows], c.sh_degree).to(h.dtype), feats], -1)
            h = h.addmm_(positional_encoding(sh_feats, c.feature_frequencies), w_pe.t().to(h.dtype))
        out.append(torch.sigmoid(c2(F.relu_(h))))
    return out[0] if len(out) == 1 else torch.cat(out)
