"""NSVF layout (Synthetic-NSVF, BlendedMVS and Tanks and Temples as TensoRF reads them).

    intrinsics.txt   a 4x4 (or 3x3) matrix K: fx = K[0,0], fy = K[1,1], cx = K[0,2], cy = K[1,2];
                     or NSVF's other form, first line "f cx cy 0." (fx = fy = f), as NSVF's
                     fairnr/data/data_utils.load_intrinsics falls back to. Intrinsics are for the
                     images as stored in rgb/ (TensoRF's tankstemple.py assumes 1920x1080 ones).
    pose/<stem>.txt  4x4 camera-to-world, OpenCV camera axes: TensoRF uses it unchanged with
                     OpenCV ray directions ((u - cx) / fx, (v - cy) / fy, 1) - its blender2opencv
                     flip is commented out for this format - and NSVF builds its own poses with
                     cv=True. No conversion is applied.
    rgb/<stem>.png   prefix 0_ / 1_ / 2_ = train / val / test (other prefixes: split ""). TensoRF
                     evaluates Tanks and Temples on 1_ when there is no 2_; here the labels are
                     kept as the prefixes say.
    bbox.txt         "xmin ymin zmin xmax ymax zmax voxel_size": aabb = the first six numbers.
                     (TensoRF enlarges the Tanks and Temples box by 1.2 in its loader; that is a
                     training choice, not applied here. The voxel size goes into the notes.)
    test_traj.txt    optional render path: 4x4 c2w matrices, either 4 rows of 4 numbers each or
                     one row of 16 per pose (a 17th column, a frame id, is dropped), as NSVF's
                     renderer reads it: reshape(-1, 4, 4). Returned as `trajectory` with the
                     intrinsics and size of the first frame.

Background "white" (TensoRF's white_bg for NSVF data: RGBA composited over white, the Tanks and
Temples images are masked to white). near_far None (TensoRF hard-codes (0.01, 6) for Tanks and
Temples and (0.5, 5) for Synthetic-NSVF; the dataset itself does not define them). Frames sorted
by image file name; images without a pose file are listed in `skipped`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.errors import PipelineError
from rtrf.cameras import Cameras

from .base import FrameList, PosedDataset, check_rigid, image_info, list_images, read_numbers

NAME = "nsvf"
PREFIX_SPLIT = {"0_": "train", "1_": "val", "2_": "test"}


def detect(path: Path) -> bool:
    path = Path(path)
    return (
        path.is_dir() and (path / "intrinsics.txt").is_file() and (path / "pose").is_dir() and (path / "rgb").is_dir()
    )


def read_intrinsics(path: Path) -> tuple[float, float, float, float]:
    rows = read_numbers(path)
    if not rows:
        raise PipelineError(f"{path}: empty", "give a 4x4 intrinsic matrix or a first line 'f cx cy 0.'")
    lengths = {len(r) for r in rows}
    if len(lengths) == 1 and (len(rows), len(rows[0])) in ((3, 3), (4, 4), (3, 4)):
        k = np.array(rows)
        fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    elif len(rows[0]) >= 3:
        fx = fy = rows[0][0]
        cx, cy = rows[0][1], rows[0][2]
    else:
        raise PipelineError(
            f"{path}: neither a 3x3/4x4 matrix nor a first line 'f cx cy 0.'",
            "write K as 4 rows of 4 numbers (fx 0 cx 0 / 0 fy cy 0 / 0 0 1 0 / 0 0 0 1)",
        )
    if not (fx > 0 and fy > 0):
        raise PipelineError(
            f"{path}: focal lengths must be positive (got fx={fx}, fy={fy})",
            "check the matrix layout: fx at row 1 column 1, fy at row 2 column 2",
        )
    return float(fx), float(fy), float(cx), float(cy)


def read_poses_file(path: Path) -> np.ndarray:
    """(M, 4, 4) from a text file of 4x4 matrices (rows of 4, or 16 / 17 numbers per pose)."""
    rows = read_numbers(path)
    if rows and all(len(r) == 17 for r in rows):
        rows = [r[:16] for r in rows]
    flat = np.array([v for r in rows for v in r], np.float64)
    if flat.size == 0 or flat.size % 16:
        raise PipelineError(
            f"{path}: {flat.size} numbers, not a whole number of 4x4 matrices",
            "write each pose as a 4x4 camera-to-world matrix",
        )
    return flat.reshape(-1, 4, 4)


def load(path: Path) -> PosedDataset:
    path = Path(path).resolve()
    fx, fy, cx, cy = read_intrinsics(path / "intrinsics.txt")
    images = list_images(path / "rgb")
    if not images:
        raise PipelineError(f"{path / 'rgb'}: no images", "put the views in rgb/ as 0_xxxx.png / 1_ / 2_")
    kept, skipped = FrameList(), []
    for img in images:
        pose_file = path / "pose" / (img.stem + ".txt")
        if not pose_file.is_file():
            skipped.append(f"rgb/{img.name}: no pose/{img.stem}.txt")
            continue
        mats = read_poses_file(pose_file)
        if len(mats) != 1:
            raise PipelineError(
                f"{pose_file}: holds {len(mats)} matrices, expected one 4x4", "one camera-to-world matrix per pose file"
            )
        c2w = check_rigid(mats[0], str(pose_file), img.stem)
        w, h, _, o = image_info(img)
        if not (0 < cx < w and 0 < cy < h):
            raise PipelineError(
                f"{path / 'intrinsics.txt'}: principal point ({cx}, {cy}) lies outside the {w}x{h} image rgb/{img.name}",
                "the intrinsics must be for the images as stored; scale them if the images were resized",
            )
        split = next((s for p, s in PREFIX_SPLIT.items() if img.name.startswith(p)), "")
        kept.add(img.resolve(), c2w, (fx, fy, cx, cy), (w, h), o, split)
    if not kept:
        raise PipelineError(
            f"{path}: no image in rgb/ has a pose file in pose/", "pose/<name>.txt must share the image's stem"
        )
    notes: list[str] = []
    aabb = None
    bbox = path / "bbox.txt"
    if bbox.is_file():
        vals = [v for r in read_numbers(bbox) for v in r]
        if len(vals) < 6:
            raise PipelineError(f"{bbox}: expected 'xmin ymin zmin xmax ymax zmax [voxel_size]'", "fix the file")
        aabb = np.array(vals[:6]).reshape(2, 3)
        if np.any(aabb[1] <= aabb[0]):
            raise PipelineError(
                f"{bbox}: max corner {aabb[1].tolist()} is not above min corner {aabb[0].tolist()}",
                "order the numbers xmin ymin zmin xmax ymax zmax",
            )
        if len(vals) > 6:
            notes.append(f"bbox.txt voxel size {vals[6]:g}")
    trajectory = None
    traj = path / "test_traj.txt"
    if traj.is_file():
        mats = read_poses_file(traj)
        mats = np.array([check_rigid(m, str(traj), str(i)) for i, m in enumerate(mats)])
        trajectory = Cameras(mats, fx, fy, cx, cy, *kept.sizes[0])
        notes.append(f"test_traj.txt: {len(mats)} render poses")
    return kept.dataset(
        NAME, path / "rgb", notes, background="white", aabb=aabb, skipped=skipped, trajectory=trajectory, source=path
    )
