"""The RTRF radiance field: a coordinate MLP on raw xyz joined to multi-plane features.

Static field of method.md: VM features (3 plane x line products, concatenated), weighted by the
channel-wise curriculum, concatenated with the normalised coordinate and fed to a mixing MLP with
a concatenation skip; density softplus(o0 + shift) (times the distance scale, so it is per world
unit), colour from an SH + positional-encoding head on the remaining outputs. With `plane_density`
(this project's default, not the reference's) the sum of the weighted plane features is added to o0,
TensoRF's VM density beside the MLP's: the planes shape density directly from their first step.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import wraps

import torch
import torch.nn.functional as F
from torch import nn

from .curriculum import ChannelCurriculum
from .encoding import VM_COMPONENTS, FactorisedGrid
from .sh import positional_encoding, sh_basis


@dataclass
class FieldConfig:
    """Architecture of the field (what a checkpoint needs to rebuild it)."""

    channels: int = 16            # C, channels per plane and per line
    use_planes: bool = True       # False: pure coordinate MLP (the `coord-mlp` baseline)
    use_coords: bool = True       # False: the MLP sees plane features only
    mlp_width: int = 64           # mixing MLP width (reference: 256)
    color_width: int = 64         # colour head width (reference: 256)
    feature_dim: int = 27         # mixing-MLP outputs passed to the colour head
    density_shift: float = -10.0  # sigma = softplus(o0 + shift)
    distance_scale: float = 25.0  # multiplies sigma: reference ray distances are scaled by 25
    sh_degree: int = 3
    view_frequencies: int = 2     # positional-encoding frequencies of the view direction
    feature_frequencies: int = 0  # PE frequencies of [SH(d), features] also fed to the colour head (reference: 2)
    kind: str = "rtrf"            # "rtrf" (mixing MLP) | "tensorf-vm" (TensoRF's summed density planes, no MLP)
    plane_density: bool = True    # rtrf: also add the sum of the (weighted) plane features to o0 (reference: off)
    density_channels: int = 16    # tensorf-vm only: channels of the separate density factors
    init_std: float = 0.1         # planes and lines ~ N(0, init_std^2)
    curriculum_start: float = 0.1 # training progress where channels start fading in
    curriculum_end: float = 0.5   # ... and where all are on; equal values switch the curriculum off

    def to_dict(self) -> dict:
        return asdict(self)


CPU_ROW_BLOCK = 8192
"""Points per block when a field is evaluated on the CPU: a block's (N, 64) activations (2 MB) stay
in the cache. On 2 cores, 262,144 points in one call run 3x slower than in such blocks, and whole
frames render 2.1-2.5x faster with them (BENCHMARKS.md, "Evaluation in row blocks")."""


def in_row_blocks(method):
    """Decorator for a field's `method(self, x, *rest)` on points x (N, ...): on the CPU it runs over
    blocks of CPU_ROW_BLOCK rows of x and of every tensor in rest (the same N rows) and concatenates
    the results (a tensor or a tuple of tensors, N rows each); on other devices, one call."""
    @wraps(method)
    def blockwise(self, x: torch.Tensor, *rest):
        if x.device.type != "cpu" or x.shape[0] <= CPU_ROW_BLOCK:
            return method(self, x, *rest)
        parts = [method(self, x[s:s + CPU_ROW_BLOCK],
                        *(r[s:s + CPU_ROW_BLOCK] if torch.is_tensor(r) else r for r in rest))
                 for s in range(0, x.shape[0], CPU_ROW_BLOCK)]
        if isinstance(parts[0], tuple):
            return tuple(torch.cat(p) for p in zip(*parts))
        return torch.cat(parts)
    return blockwise


def _linear(n_in: int, n_out: int) -> nn.Linear:
    layer = nn.Linear(n_in, n_out)
    nn.init.xavier_uniform_(layer.weight, gain=nn.init.calculate_gain("relu"))
    nn.init.zeros_(layer.bias)
    return layer


class RTRFField(nn.Module):
    """Radiance field over an axis-aligned box.

    Args:
        config: architecture.
        aabb: (2, 3) box in world units; points are normalised to [-1, 1]^3 inside it.
        resolution: initial grid vertices per axis (3 ints).
    """

    def __init__(self, config: FieldConfig, aabb: torch.Tensor, resolution: list[int]) -> None:
        super().__init__()
        if not (config.use_planes or config.use_coords):
            raise ValueError("the field needs planes, coordinates or both")
        self.config = config
        self.register_buffer("aabb", torch.as_tensor(aabb, dtype=torch.float32).reshape(2, 3).clone())
        c = config
        self.grid = FactorisedGrid(VM_COMPONENTS, c.channels, resolution, c.init_std) if c.use_planes else None
        n_grid = self.grid.out_dim if self.grid is not None else 0
        n_in = n_grid + (3 if c.use_coords else 0)
        self.curriculum = ChannelCurriculum(c.curriculum_start, c.curriculum_end, c.channels,
                                            len(VM_COMPONENTS))
        self.l1 = _linear(n_in, c.mlp_width)
        self.l2 = _linear(c.mlp_width, c.mlp_width)
        self.l3 = _linear(n_in + c.mlp_width, c.mlp_width)
        self.l4 = _linear(c.mlp_width, 1 + c.feature_dim)
        self.c1 = _linear(color_input_dim(c), c.color_width)
        self.c2 = _linear(c.color_width, 3)

    def normalize(self, xyz: torch.Tensor) -> torch.Tensor:
        """World points (N, 3) -> box coordinates in [-1, 1]^3 (outside points land outside)."""
        return 2 * (xyz - self.aabb[0]) / (self.aabb[1] - self.aabb[0]) - 1

    @in_row_blocks
    def query(self, xyz: torch.Tensor, progress: float | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Density and colour features at world points.

        sigma = softplus(o0 + shift [+ sum of the weighted plane features, with plane_density]) x scale.
        xyz: (N, 3) world units. progress: training progress in [0, 1) for the curriculum, None
        when evaluating. Returns sigma (N,) per world unit (>= 0) and features (N, feature_dim).
        """
        xn = self.normalize(xyz)
        f = None    # the curriculum-weighted plane features (N, 3C); None where they are all zero
        if self.grid is not None:
            w = self.curriculum.weights(progress)
            if w is None or bool(w.any()):  # before the curriculum starts the planes are skipped
                f = self.grid(xn)
                f = f if w is None else f * w.to(f.device, f.dtype)
            elif not self.config.use_coords:  # planes-only MLP before the curriculum: a zero input
                f = xn.new_zeros(xn.shape[0], self.grid.out_dim)
        blocks = [(f, self.grid.out_dim)] if self.grid is not None else []   # the MLP input u = [f, xn]
        if self.config.use_coords:
            blocks.append((xn, 3))
        h = F.relu(self.l2(F.relu(linear_over_blocks(self.l1, blocks))))
        o = self.l4(F.relu(linear_over_blocks(self.l3, blocks + [(h, self.config.mlp_width)])))
        pre = o[:, 0].float() + self.config.density_shift
        if self.config.plane_density and f is not None:
            pre = pre + f.sum(-1).float()
        pre = pre.clamp(max=1e4)
        sigma = F.softplus(pre) * self.config.distance_scale
        return sigma, o[:, 1:]

    def density(self, xyz: torch.Tensor) -> torch.Tensor:
        """sigma (N,) per world unit at world points (N, 3), as at evaluation."""
        return self.query(xyz, None)[0]

    @in_row_blocks
    def color(self, features: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
        """RGB (N, 3) in [0, 1] from features (N, feature_dim) and unit view directions (N, 3)."""
        return torch.sigmoid(self.c2(F.relu(linear_over_blocks(self.c1, color_blocks(self.config, features, dirs)))))


class TensoRFField(nn.Module):
    """The `tensorf-vm` baseline: TensoRF's own VM field in this project's modules.

    Density: a separate VM grid of `density_channels`, summed over components and channels, through
    the same softplus(x + shift) x distance scale (no MLP: TensoRF's cheap density). Appearance: a
    VM grid of `channels` (concatenated), a linear basis (no bias) to `feature_dim` features, and the
    same colour head as RTRF (`color_blocks`). No coordinate input, no curriculum. Same interface as
    RTRFField: `grid` (both grids, for the optimiser's grid learning rate, upsampling and the
    regularisers), `query`, `density`, `color`.
    """

    def __init__(self, config: FieldConfig, aabb: torch.Tensor, resolution: list[int]) -> None:
        super().__init__()
        if config.curriculum_start != config.curriculum_end:
            raise ValueError("tensorf-vm has no curriculum: set curriculum_start == curriculum_end")
        self.config = config
        self.register_buffer("aabb", torch.as_tensor(aabb, dtype=torch.float32).reshape(2, 3).clone())
        c = config
        self.grid = GridSet({
            "density": FactorisedGrid(VM_COMPONENTS, c.density_channels, resolution, c.init_std, combine="sum"),
            "appearance": FactorisedGrid(VM_COMPONENTS, c.channels, resolution, c.init_std)})
        self.curriculum = ChannelCurriculum(0.0, 0.0, c.channels, len(VM_COMPONENTS))
        self.basis = nn.Linear(self.grid["appearance"].out_dim, c.feature_dim, bias=False)
        self.c1 = _linear(color_input_dim(c), c.color_width)
        self.c2 = _linear(c.color_width, 3)

    normalize = RTRFField.normalize
    density = RTRFField.density
    color = RTRFField.color

    @in_row_blocks
    def query(self, xyz: torch.Tensor, progress: float | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """sigma (N,) per world unit and features (N, feature_dim) at world points (N, 3)."""
        xn = self.normalize(xyz)
        pre = (self.grid["density"](xn).sum(-1).float() + self.config.density_shift).clamp(max=1e4)
        sigma = F.softplus(pre) * self.config.distance_scale
        return sigma, self.basis(self.grid["appearance"](xn))


class GridSet(nn.ModuleDict):
    """Several factorised grids upsampled and regularised together (TensoRF's density + appearance)."""

    def upsample(self, resolution: list[int]) -> None:
        for g in self.values():
            g.upsample(resolution)

    def smoothness(self) -> torch.Tensor:
        return sum(g.smoothness() for g in self.values())

    def l1(self) -> torch.Tensor:
        return sum(g.l1() for g in self.values()) / len(self)


def color_input_dim(c: FieldConfig) -> int:
    """Width of the colour head's input (`color_blocks`) for a config."""
    n_sh = (c.sh_degree + 1) ** 2
    return n_sh + c.feature_dim + 3 + 6 * c.view_frequencies + 2 * c.feature_frequencies * (n_sh + c.feature_dim)


def color_blocks(c: FieldConfig, features: torch.Tensor, dirs: torch.Tensor) -> list[tuple[torch.Tensor, int]]:
    """The colour head's input, as (block (N, k), k) in order: [SH(d), features, d, PE(d)] and, with
    feature_frequencies > 0, PE of [SH(d), features] (the reference's colour input)."""
    sh = sh_basis(dirs, c.sh_degree)
    feats = features.to(dirs.dtype)
    blocks = [sh, feats, dirs, positional_encoding(dirs, c.view_frequencies)]
    if c.feature_frequencies:
        blocks.append(positional_encoding(torch.cat([sh, feats], -1), c.feature_frequencies))
    return [(b, b.shape[-1]) for b in blocks]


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
            w = layer.weight[:, start:start + k]
            # in-place ops escape autocast: the later blocks join the first's dtype (bfloat16 under it)
            out = F.linear(x, w, layer.bias) if out is None else out.addmm_(x.to(out.dtype), w.t().to(out.dtype))
        start += k
    if start != layer.in_features:
        raise ValueError(f"blocks cover {start} input columns, the layer has {layer.in_features}")
    if out is None:
        raise ValueError("linear_over_blocks needs at least one non-zero block")
    return out


FIELD_KINDS = {"rtrf": RTRFField, "tensorf-vm": TensoRFField}


def make_field(config: FieldConfig, aabb: torch.Tensor, resolution: list[int]) -> nn.Module:
    """The field class that `config.kind` names, built over `aabb` at `resolution`."""
    if config.kind not in FIELD_KINDS:
        raise ValueError(f"unknown field kind {config.kind!r}: use one of {', '.join(FIELD_KINDS)}")
    return FIELD_KINDS[config.kind](config, aabb, resolution)


class DirectionalBackground(nn.Module):
    """Learned background colour for unmasked captures: a small MLP on the view direction.

    Lets the field leave distant scenery to the background instead of filling the box with fog.
    """

    def __init__(self, width: int = 32, sh_degree: int = 3) -> None:
        super().__init__()
        self.sh_degree = sh_degree
        self.l1 = _linear((sh_degree + 1) ** 2, width)
        self.l2 = _linear(width, 3)

    def forward(self, dirs: torch.Tensor) -> torch.Tensor:
        """Unit directions (N, 3) -> RGB (N, 3) in [0, 1]."""
        return torch.sigmoid(self.l2(F.relu(self.l1(sh_basis(dirs, self.sh_degree)))))


class ConstantBackground(nn.Module):
    """A fixed background colour (masked data composited over white, black, ...)."""

    def __init__(self, rgb: tuple[float, float, float]) -> None:
        super().__init__()
        self.register_buffer("rgb", torch.tensor(rgb, dtype=torch.float32))

    def forward(self, dirs: torch.Tensor) -> torch.Tensor:
        return self.rgb.to(dirs.device).expand(dirs.shape[0], 3)
