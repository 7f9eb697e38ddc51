"""video: a turntable about the scene's up axis (RGB and colour-mapped depth), H.264 MP4."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rtrf.camera_paths import push_outside_box, turntable

from ..video import colorize_depth, probe_video, write_video
from .common import load_trained, pick_device, views_at
from .frame import load_scene, nearest_to_axes


def orbit_for(cams, aabb: np.ndarray, frames: int, max_side: int):
    """Turntable at the capture's mean elevation and distance around the point the cameras look at."""
    center, cond = nearest_to_axes(cams)
    if cond < 1e-3 or not np.isfinite(center).all():
        center = aabb.mean(0)
    rel = cams.centers - center
    dist = float(np.linalg.norm(rel, axis=1).mean())
    elevation = float(np.degrees(np.arcsin(np.clip(rel[:, 2] / np.linalg.norm(rel, axis=1), -1, 1))).mean())
    elevation = float(np.clip(elevation, -80, 80))
    ref = views_at(cams, [0], max_side)
    w, h = int(ref.width[0]) // 2 * 2, int(ref.height[0]) // 2 * 2
    path = turntable(center, np.array([0.0, 0.0, 1.0]), dist, elevation, frames, w, h, float(ref.fx[0]), float(ref.fy[0]))
    return path, {"center": center.tolist(), "radius": dist, "elevation_deg": elevation, "size": [w, h]}


def run_video(train_entry: Path, frame_entry: Path, out: Path, params: dict, log) -> dict:
    device = pick_device(params["device"])
    scene, cams = load_scene(frame_entry)
    model, _ = load_trained(train_entry, device)
    aabb = np.asarray(scene["aabb"])
    path, info = orbit_for(cams, aabb, params["frames"], params["max_side"])
    path, moved = push_outside_box(path, aabb, margin=0.0)
    if moved:
        log(f"{moved} turntable camera(s) were inside the scene box and were moved out along their view axis")
    rgb_frames, depth_frames = [], []
    for i in tqdm(range(len(path)), desc="video", unit="frame", dynamic_ncols=True):
        r = model.render_camera(path, i)
        rgb_frames.append(r["rgb"])
        depth_frames.append(np.where(r["acc"] > 0.5, r["depth"] / np.maximum(r["acc"], 1e-6), np.inf))
    write_video(out / "turntable.mp4", rgb_frames, fps=params["fps"], crf=params["crf"])
    videos = {"turntable.mp4": probe_video(out / "turntable.mp4")}
    if params["depth"]:
        finite = np.concatenate([d[np.isfinite(d)] for d in depth_frames]) if depth_frames else np.array([])
        near, far = (np.percentile(finite, 1), np.percentile(finite, 99)) if finite.size else (0.0, 1.0)
        write_video(out / "turntable_depth.mp4", (colorize_depth(d, near, far) for d in depth_frames),
                    fps=params["fps"], crf=params["crf"])
        videos["turntable_depth.mp4"] = probe_video(out / "turntable_depth.mp4")
    summary = {"path": info, "moved_cameras": moved, "videos": videos}
    (out / "video.json").write_text(json.dumps(summary, indent=1, default=float))
    log(f"{len(path)} frames at {info['size'][0]}x{info['size'][1]}: " + ", ".join(videos))
    return {"frames": len(path), "videos": list(videos)}
