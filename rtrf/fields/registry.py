"""The one registry of field kinds: `FieldConfig.kind` -> field class. Config validation reads it.

Kinds: "rtrf" (`RTRFField`; with use_planes false it is the coord-mlp baseline), "tensorf-vm"
(`TensoRFField`), and their space-time versions "rtrf-dynamic" (`RTRFDynamicField`) and "hexplane"
(`HexPlaneField`), which need times. A new kind is a module in `rtrf/fields/` with a `Field` subclass taking
(config, aabb, resolution), plus one line here.
"""

from __future__ import annotations

import torch

from .base import Field
from .config import FieldConfig
from .hexplane import HexPlaneField
from .rtrf import RTRFField
from .rtrf_dynamic import RTRFDynamicField
from .tensorf_vm import TensoRFField

FIELD_KINDS: dict[str, type[Field]] = {
    "rtrf": RTRFField,
    "tensorf-vm": TensoRFField,
    "rtrf-dynamic": RTRFDynamicField,
    "hexplane": HexPlaneField,
}


def field_kinds() -> tuple[str, ...]:
    """The valid values of `FieldConfig.kind`, in registration order."""
    return tuple(FIELD_KINDS)


def make_field(config: FieldConfig, aabb: torch.Tensor, resolution: list[int]) -> Field:
    """The field class that `config.kind` names, built over `aabb` (2, 3) world units at
    `resolution` grid vertices per spatial axis (3 ints; a dynamic kind adds its time axis) or per
    grid axis (`Field.grid_resolution`'s, as a checkpoint stores them). A ValueError names a bad key."""
    if config.kind not in FIELD_KINDS:
        raise ValueError(f"unknown field kind {config.kind!r}: use one of {', '.join(FIELD_KINDS)}")
    return FIELD_KINDS[config.kind](config, aabb, resolution)
