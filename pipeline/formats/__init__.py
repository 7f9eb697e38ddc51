"""Posed-dataset formats: detect a folder's layout and load it as a `PosedDataset`.

Every loader converts to the project's one convention (OpenCV c2w, pixels; see base.py and
rtrf/cameras.py); conventions are changed inside the loaders and nowhere else.

    detect_format(path) -> "dnerf" | "blender" | "nerfstudio" | "nsvf" | "llff" | "colmap" | None
    load_posed(path, format=None, **options) -> PosedDataset

`FORMATS` is the ordered registry (first match wins): dnerf before blender (same layout plus
"time"); nerfstudio (a transforms.json) and nsvf before llff and colmap, and llff before colmap
because LLFF scenes also ship sparse/0. A folder of plain photos matches none (None).
Options go to the loader: colmap.load(path, images=None, allow_distortion=False),
llff.load(path, images=None).
"""

from __future__ import annotations

from pathlib import Path

from pipeline.errors import PipelineError

from . import blender, colmap, dnerf, llff, nerfstudio, nsvf
from .base import PosedDataset, check_cameras
from .export import export_colmap, export_nerfstudio

FORMATS = {"dnerf": dnerf, "blender": blender, "nerfstudio": nerfstudio, "nsvf": nsvf, "llff": llff, "colmap": colmap}

__all__ = [
    "FORMATS",
    "PosedDataset",
    "detect_format",
    "load_posed",
    "export_colmap",
    "export_nerfstudio",
]


def detect_format(path) -> str | None:
    """Name of the first format in FORMATS whose detector accepts `path`, else None."""
    path = Path(path)
    if not path.exists():
        return None
    for name, module in FORMATS.items():
        if module.detect(path):
            return name
    return None


def load_posed(path, format: str | None = None, **options) -> PosedDataset:
    """Load `path` as `format` (detected when None). Raises PipelineError when nothing matches."""
    path = Path(path)
    if not path.exists():
        raise PipelineError(f"{path}: does not exist", "check the dataset path")
    if format is None:
        format = detect_format(path)
        if format is None:
            raise PipelineError(
                f"{path}: not a posed dataset in any known layout ({', '.join(FORMATS)})",
                "expected transforms_*.json (Blender/D-NeRF), transforms.json (nerfstudio/instant-ngp), "
                "intrinsics.txt + pose/ + rgb/ (NSVF), poses_bounds.npy + images/ (LLFF) or sparse/ "
                "(COLMAP); for plain photos run the structure-from-motion stage",
            )
    if format not in FORMATS:
        raise PipelineError(f"unknown dataset format '{format}'", f"use one of: {', '.join(FORMATS)}")
    dataset = FORMATS[format].load(path, **options)
    check_cameras(dataset)
    return dataset
