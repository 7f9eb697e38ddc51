"""Building blocks of the fields' networks: initialised linear layers, a linear layer over blocks
of its input, and CPU evaluation in row blocks."""

from __future__ import annotations

from functools import wraps

import torch
import torch.nn.functional as F
from torch import nn

CPU_ROW_BLOCK = 8192
"""Points per block when a field is evaluated on the CPU: a block's (N, 64) activations (2 MB) stay
in the cache, which makes whole frames render faster than one call over all points (BENCHMARKS.md,
"Evaluation in row blocks")."""


def row_slices(n: int, device: torch.device) -> list[slice]:
    """The row ranges a CPU evaluation of n rows takes at a time: blocks of CPU_ROW_BLOCK rows on
    the CPU, all n rows at once on other devices (and for n <= CPU_ROW_BLOCK)."""
    if torch.device(device).type != "cpu" or n <= CPU_ROW_BLOCK:
        return [slice(0, n)]
    return [slice(s, s + CPU_ROW_BLOCK) for s in range(0, n, CPU_ROW_BLOCK)]


def in_row_blocks(method):
    """Decorator for a field's `method(self, x, *rest, **kw)` on points x (N, ...): on the CPU it runs
    over blocks of CPU_ROW_BLOCK rows of x and of every tensor argument in rest and kw (the same N
    rows; a non-tensor or None argument is passed whole to each block) and concatenates the results
    (a tensor or a tuple of tensors, N rows each); on other devices, one call."""

    @wraps(method)
    def blockwise(self, x: torch.Tensor, *rest, **kw):
        slices = row_slices(x.shape[0], x.device)
        if len(slices) == 1:
            return method(self, x, *rest, **kw)

        def rows(a, s):
            return a[s] if torch.is_tensor(a) else a

        parts = [
            method(self, x[s], *(rows(r, s) for r in rest), **{k: rows(v, s) for k, v in kw.items()}) for s in slices
        ]
        if isinstance(parts[0], tuple):
            return tuple(torch.cat(p) for p in zip(*parts))
        return torch.cat(parts)

    return blockwise


def relu_linear(n_in: int, n_out: int) -> nn.Linear:
    """nn.Linear(n_in, n_out) with Xavier-uniform weights (ReLU gain) and zero biases (the reference's init)."""
    layer = nn.Linear(n_in, n_out)
    nn.init.xavier_uniform_(layer.weight, gain=nn.init.calculate_gain("relu"))
    nn.init.zeros_(layer.bias)
    return layer


def linear_over_blocks(layer: nn.Linear, blocks: list[tuple[torch.Tensor | None, int]]) -> torch.Tensor:
    """`layer` applied to the concatenation of `blocks` without forming it.

    blocks: (x (N, k) or None for a block of zeros, k), in the order of the layer's input columns.
    Each block meets its own columns of the weight, accumulated in place into one (N, out) result,
    so no (N, sum k) copy is made and zero blocks cost nothing; the result equals
    layer(torch.cat(blocks, -1)) up to rounding.
    """
    out, start = None, 0
    for x, k in blocks:
        if x is not None:
            w = layer.weight[:, start : start + k]
            # in-place ops escape autocast: the later blocks join the first's dtype (bfloat16 under it)
            out = F.linear(x, w, layer.bias) if out is None else out.addmm_(x.to(out.dtype), w.t().to(out.dtype))
        start += k
    if start != layer.in_features:
        raise ValueError(f"blocks cover {start} input columns, the layer has {layer.in_features}")
    if out is None:
        raise ValueError("linear_over_blocks needs at least one non-zero block")
    return out
