"""frame: one similarity transform that puts the scene upright, centred and scaled, plus its box."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rtrf.cameras import Cameras, load_cameras_json

from ..errors import PipelineError

MIN_SPREAD = 0.05
"""Camera x axes whose second-largest spread (eigenvalue of their scatter) is below this lie along
one direction, so the vertical method cannot fix the up vector alone."""


def estimate_up(cameras: Cameras) -> np.ndarray:
    """Up vector by the "vertical" method: the direction of least variance of the camera x axes,
    signed against the mean camera y axis (OpenCV y points down). Falls back to minus the mean
    camera y axis when the x axes all point one way (a straight sideways track)."""
    x = cameras.c2w[:, :3, 0]
    y_mean = cameras.c2w[:, :3, 1].mean(0)
    vals, vecs = np.linalg.eigh(x.T @ x / len(x))
    if vals[1] >= MIN_SPREAD:
        up = vecs[:, 0]
    else:
        x_mean = x.mean(0) / np.linalg.norm(x.mean(0))
        up = -y_mean + (y_mean @ x_mean) * x_mean
    up = up / np.linalg.norm(up)
    return -up if up @ y_mean > 0 else up


def nearest_to_axes(cameras: Cameras) -> tuple[np.ndarray, float]:
    """Least-squares point nearest all optical axes, and the smallest eigenvalue of the system
    (per camera; near 0 means the axes are close to parallel and the point is ill-defined)."""
    a = np.zeros((3, 3))
    b = np.zeros(3)
    for o, d in zip(cameras.centers, cameras.forward):
        p = np.eye(3) - np.outer(d, d)
        a += p
        b += p @ o
    return np.linalg.solve(a, b), float(np.linalg.eigvalsh(a)[0] / len(cameras))


def rotation_to_z(up: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) taking the unit vector `up` to +z."""
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(up, z)
    c = float(up @ z)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k * (1 / (1 + c))


def normalize_scene(cameras: Cameras, points: np.ndarray | None, camera_radius: float,
                    percentiles: list[float], padding: float) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The similarity normalized_from_capture (4, 4) and the box (2, 3) in the normalised frame."""
    notes = []
    up = estimate_up(cameras)
    center, conditioning = nearest_to_axes(cameras)
    if (conditioning < 1e-3 or not np.isfinite(center).all()) and points is not None and len(points):
        center = np.median(points, 0)
        notes.append("optical axes nearly parallel: centre at the median sparse point")
    dist = np.linalg.norm(cameras.centers - center, axis=1).mean()
    if not np.isfinite(dist) or dist <= 0:
        raise PipelineError("the cameras coincide: the scene has no extent", "photograph the scene from several places")
    scale = camera_radius / dist
    rot = rotation_to_z(up)
    t = np.eye(4)
    t[:3, :3] = scale * rot
    t[:3, 3] = -scale * rot @ center
    if points is not None and len(points) >= 8:
        p = points @ t[:3, :3].T + t[:3, 3]
        lo, hi = np.percentile(p, percentiles[0], 0), np.percentile(p, percentiles[1], 0)
        notes.append(f"box from the {percentiles[0]:g}-{percentiles[1]:g} percentiles of {len(points)} sparse points")
    else:
        lo, hi = np.full(3, -0.5 * camera_radius), np.full(3, 0.5 * camera_radius)
        notes.append("no sparse points: box is a cube of half the camera distance")
    pad = padding * float((hi - lo).max())
    box = np.stack([lo - pad, hi + pad])
    return t, box, notes


def run_frame(cameras_entry: Path, out: Path, params: dict, log) -> dict:
    names, cams, data = load_cameras_json(cameras_entry / "cameras.json")
    points_file = cameras_entry / "points.npy"
    points = np.load(points_file) if points_file.exists() else None
    notes: list[str] = []
    if data.get("aabb") is not None:
        t = np.eye(4)
        box = np.asarray(data["aabb"], np.float64)
        notes.append(f"{data.get('format')} dataset: its own frame and box kept")
    else:
        t, box, notes = normalize_scene(cams, points, params["camera_radius"], params["box_percentiles"],
                                        params["box_padding"])
    norm = cams.transformed(t)
    if points is not None:
        np.save(out / "points.npy", points @ t[:3, :3].T + t[:3, 3])
    scene = {"names": names, "files": [f["file"] for f in data["frames"]],
             "stems": data.get("stems") or [Path(f["file"]).stem for f in data["frames"]],
             "split": data.get("split") or [""] * len(names), "background": data.get("background", "none"),
             "format": data.get("format", "photos"), "times": data.get("times"),
             "aabb": box.tolist(), "normalized_from_capture": t.tolist(), "up": [0.0, 0.0, 1.0],
             "cameras": norm.to_dicts(), "notes": notes}
    (out / "scene.json").write_text(json.dumps(scene, indent=1))
    for n in notes:
        log(n)
    size = box[1] - box[0]
    log(f"box {np.round(box[0], 3).tolist()} .. {np.round(box[1], 3).tolist()}, scale {np.cbrt(np.linalg.det(t[:3, :3])):.4g}")
    return {"box_size": size.tolist(), "scale": float(np.cbrt(np.linalg.det(t[:3, :3])))}


def load_scene(frame_entry: Path) -> tuple[dict, Cameras]:
    scene = json.loads((frame_entry / "scene.json").read_text())
    return scene, Cameras.from_dicts(scene["cameras"])
