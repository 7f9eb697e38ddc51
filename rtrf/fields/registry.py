"""The one registry of field kinds: `FieldConfig.kind` -> field class. Config validation reads it.

Kinds: "rtrf" (`RTRFField`; with use_planes false it is the coord-mlp baseline) and "tensorf-vm"
(`TensoRFField`). A new kind is a module in `rtrf/fields/` with a `Field` subclass taking
(config, aabb, resolution), plus one line here.
"""
from __future__ import annotations

import torch

from .base import Field
from .config import FieldConfig
from .rtrf import RTRFField
from .tensorf_vm import TensoRFField

FIELD_KINDS: dict[str, type[Field]] = {"rtrf": RTRFField, "tensorf-vm": TensoRFField}


def field_kinds() -> tuple[str, ...]:
    """The valid values of `FieldConfig.kind`, in registration order."""
    return tuple(FIELD_KINDS)


def make_field(config: FieldConfig, aabb: torch.Tensor, resolution: list[int]) -> Field:
    """The field class that `config.kind` names, built over `aabb` (2, 3) world units at
    `resolution` grid vertices per axis (3 ints)."""
    if config.kind not in FIELD_KINDS:
        raise ValueError(f"unknown field kind {config.kind!r}: use one of {', '.join(FIELD_KINDS)}")
    return FIELD_KINDS[config.kind](config, aabb, resolution)
