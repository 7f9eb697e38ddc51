"""COLMAP sparse model (text or binary), read with pycolmap.Reconstruction.

Accepted paths:
- a project folder with `sparse/` holding one or more models `sparse/N/` (or the model files
  directly in `sparse/`): the model with the most registered images is used, never just `sparse/0`
  (a note lists the others);
- a model folder itself (cameras, images and points3D as .txt or .bin).

Images folder, first that exists: the `images=` argument; the folder named in a
"# Image folder: ..." comment of images.txt (written by `export_colmap`); `images/` inside the
model folder, beside it, or beside `sparse/` (project/images for project/sparse/0). Image names
are relative to it (they may contain sub-folders). Registered images whose file is missing and
image files that the model did not register are listed in `skipped`.

Conversion: c2w = inverse([cam_from_world; 0 0 0 1]), already OpenCV axes. COLMAP's pixel
convention (centre of the top-left pixel at (0.5, 0.5)) is the project's, so cx, cy are kept.
Camera models: SIMPLE_PINHOLE / PINHOLE are used directly; any other model whose extra (distortion)
parameters are all zero is used as its pinhole part. A model with non-zero distortion raises a
PipelineError (run `colmap image_undistorter` / `pycolmap.undistort_images`, or pass the photos to
the SfM stage instead) unless `allow_distortion=True`, which keeps the pinhole part and records the
coefficients in `distortion` (for pose-only uses such as comparing against ground truth).
Frames are in image-id order (COLMAP assigns ids in feature-extraction order; `export_colmap` in
dataset order, so an export loads back in the same order); split "" for all; background "none"; no box or near/far.
The model's sparse points come with the dataset (`points`, in point-id order) and so do their
observations in the frames kept (`observations`): the frame stage bounds the scene with them and the
train stage's depth loss uses them, as for photos through structure from motion.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from pipeline.errors import PipelineError

from .base import (
    IMAGE_EXTENSIONS,
    FrameList,
    PosedDataset,
    check_rigid,
    fit_intrinsics,
    image_info,
)

NAME = "colmap"
PINHOLE_MODELS = ("SIMPLE_PINHOLE", "PINHOLE")
# models that are a pinhole when their distortion parameters are zero (fisheye models never are)
ZERO_OK_MODELS = ("SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV", "SIMPLE_DIVISION", "DIVISION")
IMAGE_DIR_COMMENT = "# Image folder:"


def _is_model(folder: Path) -> bool:
    if not folder.is_dir():
        return False
    return all(
        (folder / f"{n}.txt").is_file() or (folder / f"{n}.bin").is_file() for n in ("cameras", "images", "points3D")
    )


def _candidate_models(path: Path) -> list[Path]:
    path = Path(path)
    if _is_model(path):
        return [path]
    sparse = path / "sparse"
    if not sparse.is_dir():
        return []
    found = [sparse] if _is_model(sparse) else []
    found += sorted((d for d in sparse.iterdir() if _is_model(d)), key=lambda d: d.name)
    return found


def detect(path: Path) -> bool:
    return bool(_candidate_models(path))


def _read(model: Path):
    import pycolmap

    try:
        return pycolmap.Reconstruction(str(model))
    except Exception as e:  # noqa: BLE001 - pycolmap raises plain RuntimeError/ValueError on bad files
        raise PipelineError(
            f"{model}: COLMAP model cannot be read ({e})",
            "check cameras/images/points3D are a complete COLMAP model (all .txt or all .bin)",
        ) from None


def choose_model(path: Path, notes: list[str] | None = None):
    """(model folder, pycolmap.Reconstruction) with the most registered images under `path`."""
    models = _candidate_models(path)
    if not models:
        raise PipelineError(
            f"{path}: no COLMAP model (cameras, images, points3D .txt/.bin) here or in sparse/*",
            "point at the folder holding sparse/ or at a model folder",
        )
    best = None
    counts = []
    for m in models:
        rec = _read(m)
        n = rec.num_reg_images()
        counts.append((m, n))
        if best is None or n > best[2]:
            best = (m, rec, n)
    if notes is not None and len(models) > 1:
        notes.append(
            f"{len(models)} COLMAP models: "
            + ", ".join(f"{m.name} ({n} registered)" for m, n in counts)
            + f"; using {best[0].name}"
        )
    if best[2] == 0:
        raise PipelineError(
            f"{best[0]}: the COLMAP model has no registered images",
            "structure from motion failed for this set; rerun it with more overlap or other settings",
        )
    return best[0], best[1]


def _image_dir_from_comment(model: Path) -> Path | None:
    txt = model / "images.txt"
    if not txt.is_file():
        return None
    with open(txt) as f:
        for line in f:
            if not line.startswith("#"):
                break
            if line.startswith(IMAGE_DIR_COMMENT):
                p = Path(line[len(IMAGE_DIR_COMMENT) :].strip())
                return p if p.is_absolute() else (model / p)
    return None


def find_image_dir(model: Path, images: Path | str | None = None) -> Path:
    if images is not None:
        d = Path(images)
        if not d.is_dir():
            raise PipelineError(f"{d}: images folder does not exist", "pass the folder the COLMAP image names refer to")
        return d.resolve()
    candidates = [
        _image_dir_from_comment(model),
        model / "images",
        model.parent / "images",
        model.parent.parent / "images",
    ]
    for c in candidates:
        if c is not None and c.is_dir():
            return c.resolve()
    raise PipelineError(
        f"{model}: no images folder found (looked for images/ in, beside and above the model)",
        "put the photos in images/ beside sparse/, or pass images=<folder>",
    )


def _pinhole(cam, allow_distortion: bool, where: str):
    """(fx, fy, cx, cy, distortion dict or None) of a pycolmap camera."""
    model = cam.model.name
    if model in PINHOLE_MODELS:
        return cam.focal_length_x, cam.focal_length_y, cam.principal_point_x, cam.principal_point_y, None
    extra = list(cam.extra_params_idxs())
    params = np.asarray(cam.params, np.float64)
    names = [s.strip() for s in cam.params_info.split(",")]
    coeffs = {names[i] if i < len(names) else f"param{i}": float(params[i]) for i in extra}
    if model in ZERO_OK_MODELS and not any(v != 0.0 for v in coeffs.values()):
        return cam.focal_length_x, cam.focal_length_y, cam.principal_point_x, cam.principal_point_y, None
    if not allow_distortion:
        raise PipelineError(
            f"{where}: camera {cam.camera_id} is {model} with lens distortion {coeffs}; "
            "the radiance field needs undistorted pinhole images",
            "undistort first (colmap image_undistorter, or pycolmap.undistort_images(output, model, images)) "
            "and load the undistorted folder, or pass the photos folder to the structure-from-motion stage",
        )
    dist = {"model": model, **coeffs}
    return cam.focal_length_x, cam.focal_length_y, cam.principal_point_x, cam.principal_point_y, dist


def load(path: Path, images: Path | str | None = None, allow_distortion: bool = False) -> PosedDataset:
    path = Path(path).resolve()
    notes: list[str] = []
    model, rec = choose_model(path, notes)
    image_dir = find_image_dir(model, images)
    where = str(model)

    cam_params, distortion = {}, {}
    for cid, cam in rec.cameras.items():
        fx, fy, cx, cy, dist = _pinhole(cam, allow_distortion, where)
        cam_params[cid] = (fx, fy, cx, cy, int(cam.width), int(cam.height))
        if dist is not None:
            distortion[cid] = dist

    regs = sorted((rec.images[i] for i in rec.reg_image_ids()), key=lambda im: im.image_id)
    kept, kept_images, skipped = FrameList(), [], []
    for im in regs:
        f = image_dir / im.name
        if not f.is_file():
            skipped.append(f"{im.name}: file missing in {image_dir}")
            continue
        kept_images.append(im)
        m = np.eye(4)
        m[:3, :] = im.cam_from_world().matrix()
        m = check_rigid(m, where, f"{im.image_id} ({im.name})")
        fx, fy, cx, cy, cw, ch = cam_params[im.camera_id]
        w, h, _, o = image_info(f)
        fx, fy, cx, cy = fit_intrinsics(fx, fy, cx, cy, cw, ch, w, h, str(f), notes)
        kept.add(Path(os.path.abspath(f)), np.linalg.inv(m), (fx, fy, cx, cy), (w, h), o)
    if not kept:
        raise PipelineError(
            f"{model}: none of the {len(regs)} registered images is in {image_dir}",
            "pass images=<the folder the COLMAP image names refer to>",
        )
    registered = {im.name for im in regs}
    for p in sorted(image_dir.rglob("*")):
        if p.is_file() and p.suffix in IMAGE_EXTENSIONS:
            rel = p.relative_to(image_dir).as_posix()
            if rel not in registered:
                skipped.append(f"{rel}: not registered in {model.name}")

    dist_out = None
    if distortion:
        dist_out = next(iter(distortion.values())) if len(distortion) == 1 else {"per_camera": distortion}
        notes.append(
            "lens distortion recorded but NOT removed (allow_distortion=True): fine for poses, "
            "not for training a pinhole radiance field"
        )
    notes.insert(0, f"model {model}, images {image_dir}")
    points, observations = _sparse(rec, kept_images)
    return kept.dataset(
        NAME,
        image_dir,
        notes,
        distortion=dist_out,
        skipped=skipped,
        source=path,
        points=points,
        observations=observations,
    )


def _sparse(rec, images: list) -> tuple[np.ndarray, np.ndarray]:
    """The model's sparse points, (P, 3) float64 world positions in point-id order, and their
    observations in `images` (the frames kept, pycolmap images in frame order): (K, 2) int64 rows
    (frame index, row of the point)."""
    ids = sorted(rec.points3D.keys())
    row = {pid: k for k, pid in enumerate(ids)}
    points = np.asarray([rec.points3D[i].xyz for i in ids], np.float64).reshape(-1, 3)
    observations = np.asarray(
        [(k, row[p.point3D_id]) for k, im in enumerate(images) for p in im.points2D if p.has_point3D()], np.int64
    ).reshape(-1, 2)
    return points, observations
