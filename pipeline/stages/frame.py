"""frame: one similarity transform that puts the scene upright, centred and scaled, plus its box."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from rtrf.camera_paths import nearest_to_axes
from rtrf.cameras import Cameras

from ..config import FrameConfig
from ..errors import PipelineError
from ..handoffs import CamerasFile, Scene
from .spec import StageSpec, image_entry

MAX_AXIS_UNCERTAINTY = 0.05
"""The vertical method's axis is used when sqrt(least / middle eigenvalue of the camera x axes'
scatter), about its angular error in radians (roll noise over the spread of the x axes), is below
this (about 3 degrees). Otherwise (a straight sideways track, or a short arc of cameras without
roll) the mean camera up is the better estimate, although it carries the cameras' mean pitch."""
SIGN_MIN_AGREEMENT = 0.3
"""The cameras decide the sign of up when their mean y axis has at least this component along it
(1: every camera upright; near 0: cameras rolled every way, as on a hand-waved phone)."""
POINTS_DECISIVE = 0.7
"""The sparse points decide (or contradict) the sign when at least this fraction lies on one
side of the cameras' mean centre along the up axis."""
NEAR_FAR_PERCENTILES = (1.0, 99.0)
NEAR_FAR_MARGIN = 0.5
"""Per-camera near/far: those percentiles of the depths of the sparse points in front of the
camera, widened by this fraction of the near distance (near) and of the far distance (far)."""
MIN_BOUND_POINTS = 20
"""A camera needs this many sparse points in front of it for its own near/far."""


def estimate_up(cameras: Cameras, points: np.ndarray | None = None) -> tuple[np.ndarray, list[str]]:
    """Up vector (3,) by the "vertical" method, and notes on how its sign was chosen.

    The axis is the direction of least variance of the camera x axes (hand-held and orbit cameras
    keep x level) when the x axes spread enough to fix it (MAX_AXIS_UNCERTAINTY); otherwise minus
    the mean camera y axis, made perpendicular to the mean x axis. Sign: against the mean camera y
    axis (OpenCV y points down in the image) when the cameras agree on it (|mean y . up| >=
    SIGN_MIN_AGREEMENT); otherwise from the sparse points, most of which lie below the cameras. A
    decisive disagreement of the two is noted.
    """
    x = cameras.c2w[:, :3, 0]
    y_mean = cameras.c2w[:, :3, 1].mean(0)
    vals, vecs = np.linalg.eigh(x.T @ x / len(x))
    if vals[0] < MAX_AXIS_UNCERTAINTY**2 * vals[1]:
        up = vecs[:, 0]
    else:
        x_mean = x.mean(0) / np.linalg.norm(x.mean(0))
        up = -y_mean + (y_mean @ x_mean) * x_mean
    up = up / np.linalg.norm(up)
    notes = []
    by_cameras = -np.sign(up @ y_mean) or 1.0
    by_points = 0.0
    if points is not None and len(points):
        below = float(np.mean((points - cameras.centers.mean(0)) @ up < 0))
        by_points = 1.0 if below >= POINTS_DECISIVE else -1.0 if below <= 1 - POINTS_DECISIVE else 0.0
    if abs(up @ y_mean) >= SIGN_MIN_AGREEMENT or not by_points:
        sign = by_cameras
        if by_points and by_points != by_cameras:
            notes.append(
                "up: the camera orientations and the sparse points disagree on its sign; "
                "kept the cameras' (most points lie above them)"
            )
    else:
        sign = by_points
        notes.append("up: cameras rolled too much to tell its sign; taken from the sparse points")
    return sign * up, notes


def rotation_to_z(up: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) taking the unit vector `up` to +z."""
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(up, z)
    c = float(up @ z)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k * (1 / (1 + c))


def normalize_scene(
    cameras: Cameras, points: np.ndarray | None, camera_radius: float, percentiles: list[float], padding: float
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The similarity normalized_from_capture (4, 4), the box (2, 3) in the normalised frame, notes."""
    up, notes = estimate_up(cameras, points)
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


def camera_bounds(cameras: Cameras, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-camera near, far (N,) from the depths of the sparse points (P, 3) in front of each camera
    (NEAR_FAR_PERCENTILES widened by NEAR_FAR_MARGIN); 0 and inf for a camera that sees fewer than
    MIN_BOUND_POINTS of them."""
    near = np.zeros(len(cameras))
    far = np.full(len(cameras), np.inf)
    for i in range(len(cameras)):
        z = (points - cameras.centers[i]) @ cameras.forward[i]
        z = z[z > 0]
        if len(z) >= MIN_BOUND_POINTS:
            lo, hi = np.percentile(z, NEAR_FAR_PERCENTILES)
            near[i], far[i] = (1 - NEAR_FAR_MARGIN) * lo, (1 + NEAR_FAR_MARGIN) * hi
    return near, far


def run_frame(cameras_entry: Path, out: Path, cfg: FrameConfig, log) -> dict:
    data = CamerasFile.load(cameras_entry)
    cams = data.cameras
    points_file = cameras_entry / "points.npy"
    points = np.load(points_file) if points_file.exists() else None
    notes: list[str] = []
    if data.aabb is not None:
        t = np.eye(4)
        box = np.asarray(data.aabb, np.float64)
        notes.append(f"{data.format} dataset: its own frame and box kept")
    else:
        t, box, notes = normalize_scene(cams, points, cfg.camera_radius, cfg.box_percentiles, cfg.box_padding)
    if points is None and data.near_far is not None:
        cams = cams.with_bounds(*data.near_far)
        notes.append(f"near/far {data.near_far} from the dataset")
    norm = cams.transformed(t)
    if points is not None:
        points_norm = points @ t[:3, :3].T + t[:3, 3]
        np.save(out / "points.npy", points_norm)
        if (cameras_entry / "observations.npy").exists():  # which camera saw which point (the depth loss)
            shutil.copyfile(cameras_entry / "observations.npy", out / "observations.npy")
        near, far = camera_bounds(norm, points_norm)
        norm = norm.with_bounds(near, far)
        known = near > 0
        if known.any():
            notes.append(
                f"near/far from the sparse points for {int(known.sum())} of {len(norm)} cameras: near "
                f"{near[known].min():.3g}-{near[known].max():.3g}, far {far[known].min():.3g}-"
                f"{far[known].max():.3g} (normalised units)"
            )
    names = data.names
    Scene(
        names=names,
        files=data.files,
        stems=data.stems or [Path(f).stem for f in data.files],
        split=data.split or [""] * len(names),
        background=data.background or "none",
        format=data.format or "photos",
        times=data.times,
        aabb=box.tolist(),
        normalized_from_capture=t.tolist(),
        up=[0.0, 0.0, 1.0],
        cameras=norm.to_dicts(),
        notes=notes,
    ).save(out)
    for n in notes:
        log(n)
    size = box[1] - box[0]
    log(
        f"box {np.round(box[0], 3).tolist()} .. {np.round(box[1], 3).tolist()}, scale {np.cbrt(np.linalg.det(t[:3, :3])):.4g}"
    )
    return {"box_size": size.tolist(), "scale": float(np.cbrt(np.linalg.det(t[:3, :3])))}


def load_scene(frame_entry: Path) -> tuple[Scene, Cameras]:
    """The frame stage's scene.json and its cameras."""
    scene = Scene.load(frame_entry)
    return scene, scene.camera_set()


SPEC = StageSpec(
    # version 3: passes observations.npy on
    "frame",
    3,
    lambda plan: [plan.image_stage],
    lambda plan: plan.config.frame,
    lambda ctx, cfg: run_frame(image_entry(ctx.inputs), ctx.out, cfg, ctx.log),
    outputs=(Scene.FILE, "points.npy", "observations.npy"),
)
