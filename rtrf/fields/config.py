"""The architecture of a field: one dataclass for every kind, what a checkpoint needs to rebuild it."""

from __future__ import annotations

from dataclasses import asdict, dataclass

DENSITY_PLANES = ("shared", "separate", "none")
"""`FieldConfig.density_planes`: which planes' summed features join the RTRF density."""


@dataclass
class FieldConfig:
    """Architecture of the field (what a checkpoint needs to rebuild it).

    `kind` names the field class in `rtrf.fields.registry.FIELD_KINDS`; the other keys are read by
    the kinds that use them (the comments say which).
    """

    channels: int = 16  # C, channels per plane and per line
    use_planes: bool = True  # False: pure coordinate MLP (the `coord-mlp` baseline)
    use_coords: bool = True  # False: the MLP sees plane features only
    mlp_width: int = 64  # mixing MLP width (reference: 256)
    color_width: int = 64  # colour head width (reference: 256)
    feature_dim: int = 27  # mixing-MLP outputs passed to the colour head
    density_shift: float = -10.0  # sigma = softplus(o0 + shift)
    distance_scale: float = 25.0  # multiplies sigma: reference ray distances are scaled by 25
    sh_degree: int = 3
    view_frequencies: int = 2  # positional-encoding frequencies of the view direction
    feature_frequencies: int = 0  # PE frequencies of [SH(d), features] also fed to the colour head (reference: 2)
    kind: str = "rtrf"  # a key of FIELD_KINDS: "rtrf" (mixing MLP) | "tensorf-vm" (TensoRF's
    # summed density planes, no MLP) | "rtrf-dynamic" | "hexplane" (their
    # space-time versions, which need times)
    density_planes: str = "shared"  # rtrf: planes whose summed features join the density: "shared" (the
    # mixing planes' weighted features), "separate" (TensoRF's: VM factors of density_channels of their
    # own, outside the curriculum) or "none" (the reference: the MLP's o0 alone); no planes without
    # use_planes
    mlp_density: bool = True  # rtrf: the mixing MLP's o0 is part of the density (reference: on); off, the
    # density is the planes' sum alone (TensoRF's), needs density_planes, and the MLP gives colour only
    density_channels: int = 16  # channels of the density: tensorf-vm's and "separate"'s density factors; with
    # density_planes "shared", the first density_channels of each plane x line product's channels join the density
    # (all of them where density_channels >= channels), the others are the MLP's alone
    init_std: float = 0.1  # planes and lines ~ N(0, init_std^2)
    curriculum_start: float = 0.1  # training progress where channels start fading in
    curriculum_end: float = 0.5  # ... and where all are on; equal values switch the curriculum off
    time_cells_init: int = 16  # dynamic kinds: vertices of the time axis at the start (the reference's
    time_cells_final: int = 24  # time_grid 16 -> 24), linear over the upsample steps; keep them well
    # below the number of training frames, or the time planes fit each frame alone
    time_smoothness_weight: float = 2.5  # dynamic kinds: weight of the smoothness term along time (HexPlane)

    def validate(self) -> None:
        """Raise a ValueError naming the first key whose value no field can use."""
        if self.time_cells_init < 2:
            raise ValueError(
                f"time_cells_init must be at least 2 (vertices of the time axis), got {self.time_cells_init}"
            )
        if self.time_cells_final < self.time_cells_init:
            raise ValueError(
                f"time_cells_final ({self.time_cells_final}) must be at least time_cells_init "
                f"({self.time_cells_init}): upsampling never coarsens the time axis"
            )
        if self.density_planes not in DENSITY_PLANES:
            raise ValueError(f"density_planes must be one of {', '.join(DENSITY_PLANES)}, got {self.density_planes!r}")
        if not (self.mlp_density or (self.density_planes != "none" and self.use_planes)):
            raise ValueError(
                "mlp_density: false leaves the field no density: it needs density_planes: shared or separate, "
                "and use_planes: true"
            )
        if not self.time_smoothness_weight >= 0:
            raise ValueError(f"time_smoothness_weight must be >= 0, got {self.time_smoothness_weight}")

    def to_dict(self) -> dict:
        return asdict(self)
