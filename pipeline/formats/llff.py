"""LLFF layout: poses_bounds.npy beside images/ (as in nerf_llff_data).

poses_bounds.npy is float (N, 17): per image, 15 numbers forming a 3x5 matrix [R | t | hwf] (row
major) and then the near and far depth bounds. The three rotation columns are the camera's axes in
world coordinates in LLFF's order (down, right, back); t is the camera centre; hwf = (height, width,
focal in pixels) of the images COLMAP saw. Conversion to OpenCV (x right, y down, z forward):
R_cv = [right, down, -back] = [c1, c0, -c2] (a proper rotation: [down, right, back] is
right-handed), centre unchanged. cx = W / 2, cy = H / 2 (LLFF assumes a centred principal point).

Images: the image files in images/ (or the `images=` folder, e.g. "images_4"), sorted by name, one
per row; the stored size may be a uniform downscale of hwf's (the focal is scaled, as LLFF's
loader does for images_N). near_far = (min near, max far). No split (""), background "none", no box.
NeRF's LLFF loader also recentres and rescales the poses (bd_factor); this loader does not.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.errors import PipelineError

from .base import (
    FrameList,
    PosedDataset,
    check_rigid,
    fit_intrinsics,
    image_info,
    list_images,
)

NAME = "llff"
FILE = "poses_bounds.npy"


def detect(path: Path) -> bool:
    path = Path(path)
    return path.is_dir() and (path / FILE).is_file()


def llff_to_opencv(pose_3x5: np.ndarray) -> np.ndarray:
    """4x4 OpenCV c2w from one LLFF 3x5 [down right back | centre | hwf] matrix."""
    c = np.asarray(pose_3x5, np.float64)
    m = np.eye(4)
    m[:3, 0] = c[:, 1]
    m[:3, 1] = c[:, 0]
    m[:3, 2] = -c[:, 2]
    m[:3, 3] = c[:, 3]
    return m


def load(path: Path, images: Path | str | None = None) -> PosedDataset:
    path = Path(path).resolve()
    npy = path / FILE
    try:
        arr = np.load(npy, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise PipelineError(
            f"{npy}: cannot be read as a numpy array ({e})",
            "write it with numpy.save as a float array of shape (N, 17)",
        ) from None
    if arr.ndim != 2 or arr.shape[1] != 17 or arr.shape[0] == 0:
        raise PipelineError(
            f"{npy}: array has shape {arr.shape}, expected (N, 17): per image a 3x5 pose [R | t | hwf] "
            "flattened (15 values) then near and far bounds",
            "regenerate it with LLFF's imgs2poses.py (an (N, 15) array lacks the two bounds columns)",
        )
    arr = arr.astype(np.float64)
    img_dir = Path(images) if images is not None else path / "images"
    if not img_dir.is_absolute():
        img_dir = path / img_dir
    if not img_dir.is_dir():
        raise PipelineError(
            f"{img_dir}: images folder missing (needed beside {FILE})",
            "put the photos in images/ (sorted names match the rows of poses_bounds.npy)",
        )
    files = list_images(img_dir)
    if len(files) != len(arr):
        raise PipelineError(
            f"{npy}: {len(arr)} poses but {len(files)} images in {img_dir}",
            "the sorted image files must match the rows one to one; remove extra files",
        )
    notes: list[str] = []
    kept = FrameList()
    for i, (row, f) in enumerate(zip(arr, files)):
        p = row[:15].reshape(3, 5)
        c2w = check_rigid(llff_to_opencv(p), str(npy), f"{i} ({f.name})")
        h_ref, w_ref, focal = p[:, 4]
        w, h, _, o = image_info(f)
        fx, fy, cx, cy = fit_intrinsics(focal, focal, w_ref / 2.0, h_ref / 2.0, w_ref, h_ref, w, h, str(f), notes)
        kept.add(f.resolve(), c2w, (fx, fy, cx, cy), (w, h), o)
    bounds = arr[:, 15:17]
    if np.any(bounds <= 0) or np.any(bounds[:, 1] <= bounds[:, 0]):
        raise PipelineError(
            f"{npy}: depth bounds must satisfy 0 < near < far for every row", "regenerate poses_bounds.npy"
        )
    return kept.dataset(
        NAME, img_dir, notes, near_far=(float(bounds[:, 0].min()), float(bounds[:, 1].max())), source=path
    )
