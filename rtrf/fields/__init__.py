"""Radiance fields behind one protocol (`base.Field`), one module per kind, one registry of kinds."""

from .base import Field
from .config import FieldConfig
from .registry import FIELD_KINDS, field_kinds, make_field

__all__ = ["FIELD_KINDS", "Field", "FieldConfig", "field_kinds", "make_field"]
