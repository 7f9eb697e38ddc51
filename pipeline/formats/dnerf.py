"""D-NeRF layout: the Blender layout (see blender.py) whose frames also carry "time" in [0, 1].

Everything is read as for blender (OpenGL -> OpenCV, focal from camera_angle_x, white background,
box [-1.5, 1.5]^3, near/far (2, 6)); `times` = 2 * time - 1, in [-1, 1] as HexPlane/TensoRF-style
time grids use. Detected before blender: a Blender-layout folder whose first frame has "time".
"""

from __future__ import annotations

from pathlib import Path

from . import blender
from .base import PosedDataset

NAME = "dnerf"


def detect(path: Path) -> bool:
    return bool(blender.split_files(path)) and blender._has_time(path)


def load(path: Path) -> PosedDataset:
    return blender.load_layout(path, NAME)
