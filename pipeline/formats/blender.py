"""NeRF-synthetic ("Blender") layout: transforms_{train,val,test}.json beside the image folders.

Per file: "camera_angle_x" (horizontal field of view, radians) and "frames", each with "file_path"
(relative to the dataset folder, usually without extension: ".png" is appended as NeRF and TensoRF
do) and "transform_matrix" (4x4 camera-to-world, OpenGL camera axes: x right, y up, z back).

Conversion: c2w_opencv = transform_matrix @ diag(1, -1, -1, 1); fx = fy = 0.5 * W / tan(0.5 *
camera_angle_x) with W the stored image width (so 400-pixel copies get 555.56, not 1111.1);
cx = W / 2, cy = H / 2. The dataset defines background "white" (RGBA renders composited over
white), the box [-1.5, 1.5]^3 (TensoRF's scene_bbox) and near/far (2, 6) (NeRF's).

Frame order: train, val, test, each in file order. Names are "train/r_0" etc. because the stems
repeat across splits (see base.frame_names); the split label is the json file's split.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pipeline.errors import PipelineError
from rtrf.cameras import OPENGL_TO_OPENCV

from .base import (
    FrameList,
    PosedDataset,
    check_rigid,
    field_of_view,
    image_info,
    number,
    read_json,
    require,
    resolve_image,
)

SPLIT_FILES = {"train": "transforms_train.json", "val": "transforms_val.json", "test": "transforms_test.json"}
NAME = "blender"


def split_files(path: Path) -> dict[str, Path]:
    path = Path(path)
    if not path.is_dir():
        return {}
    return {s: path / f for s, f in SPLIT_FILES.items() if (path / f).is_file()}


def _has_time(path: Path) -> bool:
    for f in split_files(path).values():
        try:
            data = read_json(f)
        except PipelineError:
            return False
        frames = data.get("frames") or []
        return bool(frames) and isinstance(frames[0], dict) and "time" in frames[0]
    return False


def detect(path: Path) -> bool:
    return bool(split_files(path)) and not _has_time(path)


def load(path: Path) -> PosedDataset:
    return load_layout(path, NAME)


def load_layout(path: Path, fmt: str) -> PosedDataset:
    """Shared by blender and dnerf (which adds per-frame "time")."""
    path = Path(path).resolve()
    files_by_split = split_files(path)
    if not files_by_split:
        raise PipelineError(
            f"{path}: no transforms_train.json, transforms_val.json or transforms_test.json",
            "point at the folder that holds the Blender-layout json files",
        )
    kept, times, skipped = FrameList(), [], []
    any_alpha = False
    for split, jpath in files_by_split.items():
        data = read_json(jpath)
        angle = field_of_view(require(data, "camera_angle_x", jpath), "camera_angle_x", jpath)
        frames = require(data, "frames", jpath)
        if not isinstance(frames, list):
            raise PipelineError(f"{jpath}: 'frames' must be a list", "fix the file")
        for k, fr in enumerate(frames):
            ctx = f"frame {k}"
            fp = require(fr, "file_path", jpath, ctx)
            c2w = check_rigid(require(fr, "transform_matrix", jpath, ctx), str(jpath), f"{k} ({fp})")
            img = resolve_image(jpath.parent, fp, default_ext=".png")
            if img is None:
                skipped.append(f"{split}: {fp}: file missing")
                continue
            if fmt == "dnerf":
                t = number(require(fr, "time", jpath, ctx), "time", jpath, ctx)
                if not (-1e-6 <= t <= 1 + 1e-6):
                    raise PipelineError(
                        f"{jpath}: frame {k} ({fp}) has time {t}, expected a value in [0, 1]",
                        "D-NeRF times are normalised to [0, 1]",
                    )
                times.append(2.0 * min(max(t, 0.0), 1.0) - 1.0)
            w, h, alpha, o = image_info(img)
            any_alpha |= alpha
            focal = 0.5 * w / math.tan(0.5 * angle)
            kept.add(img, c2w @ OPENGL_TO_OPENCV, (focal, focal, w / 2.0, h / 2.0), (w, h), o, split)
    if not kept:
        raise PipelineError(
            f"{path}: none of the frames has an image file ({len(skipped)} listed)",
            "check the image folders next to the json files",
        )
    notes = [f"loaded splits: {', '.join(f'{s} {kept.split.count(s)}' for s in files_by_split)}"]
    if not any_alpha:
        notes.append("images have no alpha channel; background 'white' assumes they were rendered over white")
    return kept.dataset(
        fmt,
        path,
        notes,
        times=np.array(times) if fmt == "dnerf" else None,
        background="white",
        aabb=np.array([[-1.5, -1.5, -1.5], [1.5, 1.5, 1.5]]),
        near_far=(2.0, 6.0),
        skipped=skipped,
        source=path,
    )
