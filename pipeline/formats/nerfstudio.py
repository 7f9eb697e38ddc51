"""nerfstudio / instant-ngp single transforms.json.

Intrinsics are read per frame, a frame's own key overriding the file's: fl_x, fl_y, cx, cy, w, h,
or instead of the focal lengths camera_angle_x (and camera_angle_y; without it fl_y = fl_x, as
instant-ngp does). Missing cx / cy default to w / 2, h / 2. Where w / h are given and the stored
image is a uniform rescale of them, the intrinsics are scaled to the stored file (noted).

Distortion k1, k2, k3, k4, p1, p2 (and "camera_model", default OPENCV) is recorded in
`distortion` when non-zero; the loader does not undistort (a note says so). "transform_matrix" is
camera-to-world in OpenGL axes and is converted with @ diag(1, -1, -1, 1). instant-ngp's
colmap2nerf and nerfstudio's process-data recentre / rescale / re-orient the world: the matrices are
taken as given (nerfstudio's "applied_transform" is not undone).

"file_path" is relative to the json's folder (absolute paths are allowed), with or without an
extension. Entries whose image file is absent are skipped: one line each in `skipped`, and a
summary in `notes` ("17 of 67 entries have no image file"). Split: nerfstudio's optional
"train_filenames" / "val_filenames" / "test_filenames" lists, else "" for every frame. Frames keep
the file's order. Frames that all carry "time" in [0, 1] give `times` = 2 t - 1. Background "white"
when the images have an alpha channel (instant-ngp composites those), else "none".
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from pipeline.errors import PipelineError
from rtrf.cameras import OPENGL_TO_OPENCV

from .base import (
    FrameList,
    PosedDataset,
    check_rigid,
    field_of_view,
    fit_intrinsics,
    image_info,
    number,
    read_json,
    require,
    resolve_image,
)

NAME = "nerfstudio"
DIST_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")


def json_path(path: Path) -> Path | None:
    path = Path(path)
    if path.is_file() and path.suffix.lower() == ".json":
        return path
    if path.is_dir() and (path / "transforms.json").is_file():
        return path / "transforms.json"
    return None


def detect(path: Path) -> bool:
    j = json_path(path)
    if j is None:
        return False
    try:
        data = read_json(j)
    except PipelineError:
        return False
    return isinstance(data.get("frames"), list)


def _norm(p: str) -> str:
    return os.path.normpath(p).replace("\\", "/")


def _intrinsics(get, w_img: int, h_img: int, where: Path, ctx: str) -> tuple[float, ...]:
    """(fx, fy, cx, cy, w, h) of one frame as the file gives them (`get(key, default)`: the frame's
    own key, else the file's), for the reference size w x h (the stored image's when not given);
    every value a finite number, focal lengths and sizes positive, else a PipelineError naming the key."""

    def num(key, default=None):
        value = get(key, default)
        return None if value is None else number(value, key, where, ctx)

    ref_w, ref_h = num("w"), num("h")
    w = ref_w if ref_w is not None else float(w_img)
    h = ref_h if ref_h is not None else float(h_img)
    if get("fl_x") is not None:
        fx = num("fl_x")
        fy = num("fl_y", fx)
    elif get("camera_angle_x") is not None:
        fx = 0.5 * w / math.tan(0.5 * field_of_view(get("camera_angle_x"), "camera_angle_x", where, ctx))
        fy = (
            0.5 * h / math.tan(0.5 * field_of_view(get("camera_angle_y"), "camera_angle_y", where, ctx))
            if get("camera_angle_y") is not None
            else fx
        )
        if get("fl_y") is not None:
            fy = num("fl_y")
    else:
        raise PipelineError(
            f"{where}: missing key 'fl_x' (or 'camera_angle_x') in {ctx} and at the top level",
            "give the focal length in pixels as fl_x / fl_y, or the field of view as camera_angle_x",
        )
    for key, value in (("fl_x", fx), ("fl_y", fy), ("w", w), ("h", h)):
        if value <= 0:
            raise PipelineError(
                f"{where}: '{key}' in {ctx} is {value:g}, it must be positive", f"give '{key}' in pixels (above 0)"
            )
    return fx, fy, num("cx", w / 2.0), num("cy", h / 2.0), w, h


def _frames(path: Path) -> tuple[Path, dict, list]:
    """(the transforms.json, its contents, its non-empty list of frames)."""
    j = json_path(path)
    if j is None:
        raise PipelineError(f"{path}: no transforms.json", "point at a transforms.json file or the folder holding it")
    j = j.resolve()
    data = read_json(j)
    frames = require(data, "frames", j)
    if not isinstance(frames, list) or not frames:
        raise PipelineError(
            f"{j}: 'frames' is empty or not a list", "list the frames with file_path and transform_matrix"
        )
    return j, data, frames


def _split_of(data: dict) -> dict[str, str]:
    """Normalised file path -> "train" | "val" | "test", from the *_filenames lists."""
    split_of = {}
    for s, key in (("train", "train_filenames"), ("val", "val_filenames"), ("test", "test_filenames")):
        for fp in data.get(key, []) or []:
            split_of[_norm(str(fp))] = s
    return split_of


def _note_skipped(skipped: list[str], n_all: int, j: Path, notes: list[str]) -> None:
    """No image at all: PipelineError; some missing: a note first in `notes`."""
    if len(skipped) == n_all:
        raise PipelineError(
            f"{j}: none of the {n_all} entries has an image file (first: {skipped[0]})",
            "file_path is relative to the json's folder; check the images are there",
        )
    if skipped:
        notes.insert(
            0,
            f"{len(skipped)} of {n_all} entries have no image file: "
            + ", ".join(s.split(":")[0] for s in skipped[:5])
            + (" ..." if len(skipped) > 5 else ""),
        )


def _distortion(dists: list[dict], camera_model: str, notes: list[str]) -> dict | None:
    """The frames' lens distortion (one set shared, or per frame), noted; None where all are zero."""
    if not any(any(v != 0.0 for v in d.values()) for d in dists):
        return None
    if all(d == dists[0] for d in dists):
        distortion = {
            "model": camera_model,
            **{key: v for key, v in dists[0].items() if v != 0.0 or key in ("k1", "k2", "p1", "p2")},
        }
    else:
        distortion = {"model": camera_model, "per_frame": dists}
    notes.append(
        f"lens distortion recorded ({camera_model}); the images are NOT undistorted, so a pinhole renderer "
        "will be slightly off near the borders"
    )
    return distortion


def _field_times(times: list[float], n_files: int, j: Path) -> np.ndarray | None:
    """Frame times in [0, 1] -> field times in [-1, 1], when every kept frame has one."""
    if not times or len(times) != n_files:
        return None
    t = np.array(times)
    if t.min() < -1e-6 or t.max() > 1 + 1e-6:
        raise PipelineError(
            f"{j}: frame 'time' values span [{t.min()}, {t.max()}], expected [0, 1]",
            "normalise the times to [0, 1]",
        )
    return 2.0 * np.clip(t, 0.0, 1.0) - 1.0


def load(path: Path) -> PosedDataset:
    j, data, frames = _frames(path)
    base = j.parent
    split_of = _split_of(data)
    kept = FrameList()
    skipped, dists, times, notes = [], [], [], []
    any_alpha = False
    for k, fr in enumerate(frames):
        ctx = f"frame {k}"
        fp = str(require(fr, "file_path", j, ctx))

        def get(key, default=None, fr=fr):
            return fr.get(key, data.get(key, default))

        c2w = check_rigid(require(fr, "transform_matrix", j, ctx), str(j), f"{k} ({fp})")
        img = resolve_image(base, fp)
        if img is None:
            skipped.append(f"{fp}: file missing")
            continue
        w_img, h_img, alpha, o = image_info(img)
        any_alpha |= alpha
        fx, fy, cx, cy, w, h = _intrinsics(get, w_img, h_img, j, ctx)
        fx, fy, cx, cy = fit_intrinsics(fx, fy, cx, cy, w, h, w_img, h_img, str(img), notes)
        coeffs = {key: number(get(key, 0.0), key, j, ctx) for key in DIST_KEYS}
        dists.append(coeffs)
        if "time" in fr:
            times.append(number(fr["time"], "time", j, ctx))
        kept.add(img, c2w @ OPENGL_TO_OPENCV, (fx, fy, cx, cy), (w_img, h_img), o, split_of.get(_norm(fp), ""))
    _note_skipped(skipped, len(frames), j, notes)
    distortion = _distortion(dists, str(data.get("camera_model", "OPENCV")), notes)
    return kept.dataset(
        NAME,
        base,
        notes,
        times=_field_times(times, len(kept), j),
        background="white" if any_alpha else "none",
        distortion=distortion,
        skipped=skipped,
        source=j,
    )
