"""The kept model undistorted to PINHOLE cameras, its images written under their original names,
and converted to the project's cameras, points and observations."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from pipeline.pose_eval import cameras_from_reconstruction
from rtrf.cameras import Cameras

UNDISTORTED_JPEG_QUALITY = 100


def undistort(
    pycolmap, rec, image_dir: Path, names: list[str], work_dir: Path, undistorted_dir: Path
) -> tuple[list[str], Cameras, np.ndarray, np.ndarray, np.ndarray]:
    model_dir = work_dir / "kept_model"
    out = work_dir / "undistorted"
    for d in (model_dir, out):
        if d.exists():
            shutil.rmtree(d)
    model_dir.mkdir(parents=True)
    rec.write(str(model_dir))
    reg_names = {rec.image(i).name for i in rec.reg_image_ids()}
    kept = [n for n in names if n in reg_names]
    pycolmap.undistort_images(
        str(out),
        str(model_dir),
        str(image_dir),
        image_names=kept,
        output_type="COLMAP",
        jpeg_quality=UNDISTORTED_JPEG_QUALITY,
    )
    und = pycolmap.Reconstruction(str(out / "sparse"))
    _, cams = cameras_from_reconstruction(und, kept)
    if not all(und.camera(und.image(i).camera_id).model_name == "PINHOLE" for i in und.reg_image_ids()):
        raise RuntimeError("undistortion did not produce PINHOLE cameras")
    from PIL import Image

    undistorted_dir.mkdir(parents=True, exist_ok=True)
    for k, name in enumerate(kept):
        src, dst = out / "images" / name, undistorted_dir / name
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(src), str(dst))
        with Image.open(dst) as im:
            w, h = im.size
        if (w, h) != (cams.width[k], cams.height[k]):
            raise RuntimeError(f"undistorted {name} is {w}x{h}, its camera says {cams.width[k]}x{cams.height[k]}")
    ids = list(und.point3D_ids())
    points = np.array([und.point3D(i).xyz for i in ids], np.float64).reshape(-1, 3)
    colors = np.array([und.point3D(i).color for i in ids], np.uint8).reshape(-1, 3)
    row = {pid: k for k, pid in enumerate(ids)}
    by_name = {und.image(i).name: und.image(i) for i in und.reg_image_ids()}
    observations = np.array(
        [(k, row[p.point3D_id]) for k, name in enumerate(kept) for p in by_name[name].points2D if p.has_point3D()],
        np.int64,
    ).reshape(-1, 2)
    return kept, cams, points, colors, observations
