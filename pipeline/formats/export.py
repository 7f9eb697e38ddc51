"""Write a PosedDataset as a nerfstudio transforms.json or a COLMAP text model.

Neither writer copies or links images: files are referenced by path relative to the output
folder (nerfstudio: file_path relative to transforms.json; COLMAP: image names relative to the
deepest folder holding all images, which images.txt names in a "# Image folder: <path relative to
the model folder>" comment that `colmap.load` reads; COLMAP itself ignores comments, so give it
that folder as image_path). Paths are absolute only where no relative path exists.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from pipeline.errors import PipelineError
from rtrf.cameras import OPENGL_TO_OPENCV

from .base import PosedDataset
from .colmap import IMAGE_DIR_COMMENT

DIST_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")


def _rel(target: Path, start: Path) -> str:
    try:
        return Path(os.path.relpath(Path(target).resolve(), Path(start).resolve())).as_posix()
    except ValueError:  # another drive (Windows)
        return Path(target).resolve().as_posix()


def _opencv_coeffs(dist: dict | None) -> dict | None:
    """k1, k2, p1, p2 (and k3, k4) from a recorded distortion, or None when there is none."""
    if not dist:
        return None
    if "per_frame" in dist or "per_camera" in dist:
        raise PipelineError(
            "export: the dataset has per-frame lens distortion, which these writers cannot express",
            "undistort the images first",
        )
    coeffs = {}
    for key, v in dist.items():
        if key == "model":
            continue
        key = "k1" if key == "k" else key
        if key not in DIST_KEYS:
            raise PipelineError(
                f"export: distortion parameter '{key}' of model {dist.get('model')} has no OPENCV equivalent",
                "undistort the images first",
            )
        coeffs[key] = float(v)
    return coeffs


def export_nerfstudio(dataset: PosedDataset, out_dir: Path) -> Path:
    """Write out_dir/transforms.json (OpenGL c2w, per-frame or shared intrinsics); return its path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cams = dataset.cameras
    c2w_gl = cams.c2w @ OPENGL_TO_OPENCV
    intr = np.stack([cams.fx, cams.fy, cams.cx, cams.cy, cams.width, cams.height], 1)
    shared = bool(np.all(intr == intr[0]))
    keys = ("fl_x", "fl_y", "cx", "cy", "w", "h")

    def intr_dict(row):
        return {k: (int(v) if k in ("w", "h") else float(v)) for k, v in zip(keys, row)}

    data: dict = {"camera_model": "OPENCV"}
    coeffs = _opencv_coeffs(dataset.distortion)
    if coeffs:
        data["camera_model"] = dataset.distortion.get("model", "OPENCV")
        data.update(coeffs)
    if shared:
        data.update(intr_dict(intr[0]))
    frames, paths = [], []
    for i in range(len(dataset)):
        fp = _rel(dataset.files[i], out_dir)
        paths.append(fp)
        fr = {"file_path": fp, "transform_matrix": c2w_gl[i].tolist()}
        if not shared:
            fr.update(intr_dict(intr[i]))
        if dataset.times is not None:
            fr["time"] = float((dataset.times[i] + 1.0) / 2.0)
        frames.append(fr)
    data["frames"] = frames
    for s in ("train", "val", "test"):
        chosen = [p for p, sp in zip(paths, dataset.split) if sp == s]
        if chosen:
            data[f"{s}_filenames"] = chosen
    path = out_dir / "transforms.json"
    path.write_text(json.dumps(data, indent=2))
    return path


def rotmat_to_qvec(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    r = np.asarray(r, np.float64)
    t = np.trace(r)
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def export_colmap(dataset: PosedDataset, out_dir: Path) -> Path:
    """Write a COLMAP text model (cameras.txt, images.txt, empty points3D.txt) into out_dir.

    Cameras: PINHOLE (fx fy cx cy), or OPENCV when the dataset records OPENCV-style distortion,
    one per distinct intrinsics. Images: cam_from_world = inverse(c2w) as qvec (w x y z) and tvec.
    Returns out_dir. Image names are relative to the common folder of the files (see the module doc).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cams = dataset.cameras
    files = [Path(f).resolve() for f in dataset.files]
    root = Path(os.path.commonpath([str(f.parent) for f in files]))
    coeffs = _opencv_coeffs(dataset.distortion)
    model = "OPENCV" if coeffs else "PINHOLE"
    extra = [coeffs.get(k, 0.0) for k in ("k1", "k2", "p1", "p2")] if coeffs else []
    if coeffs and (coeffs.get("k3", 0.0) or coeffs.get("k4", 0.0)):
        raise PipelineError(
            "export_colmap: k3/k4 distortion is not part of COLMAP's OPENCV model", "undistort the images first"
        )

    cam_ids: dict[tuple, int] = {}
    cam_lines = []
    per_frame_cam = []
    for i in range(len(dataset)):
        key = (
            int(cams.width[i]),
            int(cams.height[i]),
            float(cams.fx[i]),
            float(cams.fy[i]),
            float(cams.cx[i]),
            float(cams.cy[i]),
        )
        if key not in cam_ids:
            cam_ids[key] = len(cam_ids) + 1
            params = " ".join(repr(v) for v in list(key[2:]) + extra)
            cam_lines.append(f"{cam_ids[key]} {model} {key[0]} {key[1]} {params}")
        per_frame_cam.append(cam_ids[key])
    (out_dir / "cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        f"# Number of cameras: {len(cam_lines)}\n" + "\n".join(cam_lines) + "\n"
    )

    lines = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
        f"# Number of images: {len(dataset)}, mean observations per image: 0",
        f"{IMAGE_DIR_COMMENT} {_rel(root, out_dir)}",
    ]
    for i in range(len(dataset)):
        w2c = np.linalg.inv(cams.c2w[i])
        q = rotmat_to_qvec(w2c[:3, :3])
        t = w2c[:3, 3]
        name = files[i].relative_to(root).as_posix()
        if any(c.isspace() for c in name):
            raise PipelineError(
                f"export_colmap: image name {name!r} contains whitespace, which COLMAP's text format cannot hold",
                "rename the image files",
            )
        lines.append(f"{i + 1} " + " ".join(repr(float(v)) for v in (*q, *t)) + f" {per_frame_cam[i]} {name}")
        lines.append("")
    (out_dir / "images.txt").write_text("\n".join(lines) + "\n")
    (out_dir / "points3D.txt").write_text(
        "# 3D point list with one line of data per point:\n"
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
        "# Number of points: 0, mean track length: 0\n"
    )
    return out_dir
