"""Compare camera poses up to a similarity transform (structure from motion has no absolute frame).

`compare_poses` aligns one set of cameras onto another by Umeyama on the camera centres of the
images both sets share, then reports the rotation error of every shared camera after alignment and
the position error as a fraction of the reference's camera extent. `load_reference` reads reference
poses from a COLMAP model or an instant-ngp / nerfstudio `transforms.json`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rtrf.cameras import OPENGL_TO_OPENCV, Cameras


def umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity with dst ~ s * R @ src + t (Umeyama 1991).

    src, dst: (N, 3) corresponding points, N >= 3 and not all collinear.
    Returns scale s (float), rotation R (3, 3) with det +1, translation t (3,).
    """
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"umeyama needs two (N, 3) arrays of the same shape, got {src.shape} and {dst.shape}")
    if len(src) < 3:
        raise ValueError(f"umeyama needs at least 3 point pairs, got {len(src)}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    var_s = (xs**2).sum() / len(src)
    if var_s <= 0:
        raise ValueError("umeyama: the source points all coincide")
    cov = xd.T @ xs / len(src)
    u, d, vt = np.linalg.svd(cov)
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2] = -1.0
    rot = u @ np.diag(sign) @ vt
    scale = float((d * sign).sum() / var_s)
    trans = mu_d - scale * rot @ mu_s
    return scale, rot, trans


@dataclass
class PoseErrors:
    """Pose errors of cameras `a` against reference cameras `b` after similarity alignment.

    n_shared: images present in both sets (matched by file stem).
    n_reference: cameras in the reference set `b`.
    rotation_median_deg, rotation_max_deg: geodesic angle between each aligned camera rotation and
        its reference, degrees, over the shared images.
    position_median_frac: median distance between aligned and reference camera centres divided by
        the reference camera extent (largest pairwise distance between all reference centres).
    """

    n_shared: int
    n_reference: int
    rotation_median_deg: float
    rotation_max_deg: float
    position_median_frac: float


def _stem(name: str) -> str:
    return Path(name).stem


def _index_by_stem(names: list[str], label: str) -> dict[str, int]:
    index: dict[str, int] = {}
    for i, name in enumerate(names):
        stem = _stem(name)
        if stem in index:
            raise ValueError(f"{label}: two images share the stem {stem!r} ({names[index[stem]]!r}, {name!r})")
        index[stem] = i
    return index


def rotation_angle_deg(rot_a: np.ndarray, rot_b: np.ndarray) -> np.ndarray:
    """Geodesic angle in degrees between rotations (..., 3, 3).

    atan2(sin, cos) with sin from the skew part of R_a^T R_b and cos from its trace: accurate to a
    few eps at every angle, where arccos of the trace alone loses half the digits near 0 (an error
    e in the cosine becomes sqrt(2 e) in the angle: about 1e-6 degrees from rounding alone).
    """
    rel = np.swapaxes(rot_a, -1, -2) @ rot_b
    cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    skew = np.stack(
        [rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0], rel[..., 1, 0] - rel[..., 0, 1]], axis=-1
    )
    sin = np.linalg.norm(skew, axis=-1) / 2.0
    return np.degrees(np.arctan2(sin, cos))


def compare_poses(names_a: list[str], cams_a: Cameras, names_b: list[str], cams_b: Cameras) -> PoseErrors:
    """Align cameras `a` onto reference cameras `b` and measure the remaining pose errors.

    Images are matched by file stem ("DSC_0001.JPG" matches "DSC_0001"). The similarity comes from
    Umeyama on the shared camera centres (at least 3, not collinear); rotation errors compare each
    aligned camera-to-world rotation with its reference.
    """
    if len(names_a) != len(cams_a) or len(names_b) != len(cams_b):
        raise ValueError("compare_poses: each names list must have one entry per camera")
    index_a = _index_by_stem(list(names_a), "cameras a")
    index_b = _index_by_stem(list(names_b), "cameras b")
    shared = [stem for stem in index_a if stem in index_b]
    if len(shared) < 3:
        raise ValueError(f"compare_poses needs at least 3 shared images, found {len(shared)}")
    ia = np.array([index_a[s] for s in shared])
    ib = np.array([index_b[s] for s in shared])
    ca, cb = cams_a.centers[ia], cams_b.centers[ib]
    scale, rot, trans = umeyama(ca, cb)
    aligned_centres = scale * ca @ rot.T + trans
    aligned_rot = rot @ cams_a.c2w[ia, :3, :3]
    rot_err = rotation_angle_deg(aligned_rot, cams_b.c2w[ib, :3, :3])
    ref = cams_b.centers
    extent = float(np.max(np.linalg.norm(ref[:, None] - ref[None], axis=-1)))
    pos_err = np.linalg.norm(aligned_centres - cb, axis=1) / max(extent, 1e-12)
    return PoseErrors(
        n_shared=len(shared),
        n_reference=len(cams_b),
        rotation_median_deg=float(np.median(rot_err)),
        rotation_max_deg=float(rot_err.max()),
        position_median_frac=float(np.median(pos_err)),
    )


def camera_disagreement_deg(
    names_a: list[str], cams_a: Cameras, names_b: list[str], cams_b: Cameras
) -> dict[str, float]:
    """Per-camera rotation disagreement of two models of the same images, degrees, keyed by stem.

    Frame-free: for each shared camera i, the median over the other shared cameras j of the angle
    between the relative rotations R_i^T R_j of model a and of model b (R: camera-to-world). One
    camera placed wrongly in one model gets a large value; the others stay near zero, because only
    one of their pairings is affected. No alignment is fitted, so an outlier cannot spoil it.
    """
    index_a = _index_by_stem(list(names_a), "cameras a")
    index_b = _index_by_stem(list(names_b), "cameras b")
    shared = [stem for stem in index_a if stem in index_b]
    if len(shared) < 2:
        return {}
    ra = cams_a.c2w[[index_a[s] for s in shared], :3, :3]
    rb = cams_b.c2w[[index_b[s] for s in shared], :3, :3]
    rel_a = np.swapaxes(ra, -1, -2)[:, None] @ ra[None]  # (S, S, 3, 3): R_i^T R_j
    rel_b = np.swapaxes(rb, -1, -2)[:, None] @ rb[None]
    angles = rotation_angle_deg(rel_a, rel_b)
    np.fill_diagonal(angles, np.nan)
    return {s: float(np.nanmedian(angles[k])) for k, s in enumerate(shared)}


def cameras_from_reconstruction(rec, names: list[str] | None = None) -> tuple[list[str], Cameras]:
    """Registered images of a pycolmap.Reconstruction as (image names, Cameras).

    c2w = inverse([cam_from_world; 0 0 0 1]) (COLMAP camera axes are OpenCV's). Intrinsics are the
    camera's focal lengths and principal point; distortion parameters are ignored (undistort first
    where they matter). `names` picks and orders the images (all must be registered); by default all
    registered images sorted by name.
    """
    by_name = {}
    for image_id in rec.reg_image_ids():
        image = rec.image(image_id)
        by_name[image.name] = image
    if names is None:
        names = sorted(by_name)
    c2w, fx, fy, cx, cy, w, h = [], [], [], [], [], [], []
    for name in names:
        image = by_name[name]
        cam_from_world = np.eye(4)
        cam_from_world[:3] = image.cam_from_world().matrix()
        c2w.append(np.linalg.inv(cam_from_world))
        cam = rec.camera(image.camera_id)
        fx.append(cam.focal_length_x)
        fy.append(cam.focal_length_y)
        cx.append(cam.principal_point_x)
        cy.append(cam.principal_point_y)
        w.append(cam.width)
        h.append(cam.height)
    return list(names), Cameras(np.array(c2w).reshape(-1, 4, 4), fx, fy, cx, cy, w, h)


def _load_transforms_json(path: Path) -> tuple[list[str], Cameras]:
    data = json.loads(path.read_text())
    root = path.parent
    names, c2w, intr = [], [], []
    for k, frame in enumerate(data.get("frames", [])):
        if "file_path" not in frame or "transform_matrix" not in frame:
            raise ValueError(f"{path}: frame {k} has no 'file_path' or 'transform_matrix' (not a transforms.json)")
        file = root / frame["file_path"]
        if not file.suffix and not file.exists():  # NeRF-synthetic style "./train/r_0"
            file = file.with_suffix(".png")
        if not file.exists():
            continue
        merged = {**data, **frame}
        w, h = merged.get("w"), merged.get("h")
        if w is None or h is None:
            from PIL import Image

            with Image.open(file) as im:
                w, h = im.size
        w, h = float(w), float(h)
        if "fl_x" in merged:
            fx = float(merged["fl_x"])
        elif "camera_angle_x" in merged:
            fx = 0.5 * w / np.tan(0.5 * float(merged["camera_angle_x"]))
        else:
            raise ValueError(f"{path}: frame {frame['file_path']!r} has no focal length (fl_x or camera_angle_x)")
        if "fl_y" in merged:
            fy = float(merged["fl_y"])
        elif "camera_angle_y" in merged:
            fy = 0.5 * h / np.tan(0.5 * float(merged["camera_angle_y"]))
        else:
            fy = fx
        cx = float(merged.get("cx", w / 2))
        cy = float(merged.get("cy", h / 2))
        names.append(file.stem)
        c2w.append(np.asarray(frame["transform_matrix"], np.float64).reshape(4, 4) @ OPENGL_TO_OPENCV)
        intr.append((fx, fy, cx, cy, w, h))
    if not names:
        raise ValueError(f"{path}: no frame refers to an existing image file")
    fx, fy, cx, cy, w, h = (np.array(col) for col in zip(*intr))
    return names, Cameras(np.array(c2w), fx, fy, cx, cy, np.round(w), np.round(h))


def load_reference(path: Path) -> tuple[list[str], Cameras]:
    """Reference poses as (image file stems, Cameras with OpenCV-axes c2w).

    `path` is a COLMAP model folder (text or binary, read by pycolmap.Reconstruction), a
    `transforms.json` in instant-ngp / nerfstudio layout (OpenGL c2w, converted with
    OPENGL_TO_OPENCV; frames whose image file is missing are skipped), or a folder holding one.
    Names are sorted by stem for a COLMAP model and in file order for a transforms.json.
    """
    path = Path(path)
    if (
        path.is_dir()
        and (path / "transforms.json").is_file()
        and not any((path / f"cameras.{ext}").is_file() for ext in ("txt", "bin"))
    ):
        path = path / "transforms.json"
    if path.is_file() and path.suffix == ".json":
        return _load_transforms_json(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: neither a COLMAP model folder nor a transforms.json")
    import pycolmap

    rec = pycolmap.Reconstruction(str(path))
    names, cams = cameras_from_reconstruction(rec)
    return [_stem(n) for n in names], cams
