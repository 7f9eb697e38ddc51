"""video: camera paths rendered to H.264 MP4 (yuv420p, even size, +faststart), `video.paths` of:

- turntable: an orbit about the scene's up axis at the capture's mean elevation and distance
  (`turntable.mp4`, and its colour-mapped depth `turntable_depth.mp4` with `video.depth`), left out
  where the photos leave more than a quarter of the turn unseen (TURNTABLE_MAX_GAP_DEG; the
  fly-through's depth `flythrough_depth.mp4` is written instead);
- flythrough: a smooth path through the training cameras (`rtrf.camera_paths.flythrough`, in
  the order of a tour about the up axis), intrinsics of the first training view (`flythrough.mp4`);
- trajectory: the dataset's own render path where it ships one (NSVF / Tanks and Temples
  `test_traj.txt`, read by the loader and kept by ingest as `trajectory.json`), moved into the scene
  frame with the frame stage's similarity, every pose rendered (`trajectory.mp4`); the log says so
  when the dataset has none.

- timesweep (dynamic models): the first orbit camera held still while time runs 0 -> 1 (`timesweep.mp4`);
- orbit (dynamic models): the turntable orbit with time advancing 0 -> 1 over its frames (`orbit.mp4`).

Every frame of a dynamic model carries its time: on every path, time runs from 0 to 1 over the
frames (video.json says so per path); timesweep and orbit are the default paths for dynamic data
(configs/rtrf-dynamic.yaml) and are skipped, with a log line, for a static model.
Turntable, orbit and fly-through frames inside the scene box are moved out along their view axis
(logged); the dataset's trajectory is rendered as given.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rtrf.camera_paths import flythrough, nearest_to_axes, push_outside_box, turntable
from rtrf.cameras import Cameras, pixel_count

from ..config import VideoConfig
from ..errors import PipelineError
from ..handoffs import CamerasFile, Scene, VideoSummary, Views
from ..video import colorize_depth, probe_video, write_video
from .common import load_trained, pick_device, views_at
from .frame import load_scene
from .ingest import TRAJECTORY_FILE
from .spec import Plan, StageSpec

PATHS = ("turntable", "flythrough", "trajectory", "timesweep", "orbit")
TURNTABLE_MAX_GAP_DEG = 90.0
"""The turntable (and orbit) is left out where the cameras leave a wider gap about the up axis: more
than a quarter of its frames would look at sides no photo saw (the fox's 50 photos leave 268)."""
TIMED_PATHS = ("timesweep", "orbit")
"""The paths that show a dynamic scene through time; a static model has none of them."""
"""The camera paths `video.paths` may list; each writes `<path>.mp4`."""


def check_paths(paths: list[str]) -> None:
    """PipelineError unless `paths` is a non-empty list of names from PATHS."""
    bad = [p for p in paths if p not in PATHS]
    if bad:
        raise PipelineError(f"config key 'video.paths' has unknown path(s) {bad}", f"use some of: {', '.join(PATHS)}")
    if not paths:
        raise PipelineError(
            "config key 'video.paths' is empty",
            f"list at least one of {', '.join(PATHS)}, or leave video out of --outputs",
        )


def even_size(cams: Cameras) -> Cameras:
    """The same cameras with width and height rounded down to even (the last column / row dropped)."""
    return Cameras(
        cams.c2w, cams.fx, cams.fy, cams.cx, cams.cy, cams.width // 2 * 2, cams.height // 2 * 2, cams.near, cams.far
    )


def azimuth_gap(cams: Cameras, center: np.ndarray) -> float:
    """The widest angle about the up axis (z) through `center`, in degrees, in which no camera
    stands: 360 for one camera, small for cameras all around the scene."""
    rel = cams.centers - center
    azimuth = np.sort(np.degrees(np.arctan2(rel[:, 1], rel[:, 0])))
    return float(np.max(np.diff(np.concatenate([azimuth, azimuth[:1] + 360.0]))))


def look_center(cams: Cameras, aabb: np.ndarray) -> np.ndarray:
    """The point the cameras look at (nearest their optical axes), or the box centre when ill-defined."""
    center, cond = nearest_to_axes(cams)
    if cond < 1e-3 or not np.isfinite(center).all():
        center = aabb.mean(0)
    return center


def orbit_for(cams, aabb: np.ndarray, frames: int, max_side: int):
    """Turntable at the capture's mean elevation and distance around the point the cameras look at."""
    center = look_center(cams, aabb)
    rel = cams.centers - center
    dist = float(np.linalg.norm(rel, axis=1).mean())
    elevation = float(np.degrees(np.arcsin(np.clip(rel[:, 2] / np.linalg.norm(rel, axis=1), -1, 1))).mean())
    elevation = float(np.clip(elevation, -80, 80))
    ref = views_at(cams, [0], max_side)
    w, h = int(ref.width[0]) // 2 * 2, int(ref.height[0]) // 2 * 2
    path = turntable(
        center, np.array([0.0, 0.0, 1.0]), dist, elevation, frames, w, h, float(ref.fx[0]), float(ref.fy[0])
    )
    return path, {"center": center.tolist(), "radius": dist, "elevation_deg": elevation, "size": [w, h]}


def flythrough_for(cams: Cameras, train_index: list[int], aabb: np.ndarray, frames: int, max_side: int):
    """Fly-through of the training views at video resolution (intrinsics of the first one)."""
    keys = views_at(cams, train_index, max_side)
    center = look_center(cams.subset(train_index), aabb)
    path = even_size(flythrough(keys, frames, up=(0.0, 0.0, 1.0), center=center, reference=0))
    return path, {"keys": len(train_index), "size": [int(path.width[0]), int(path.height[0])]}


def trajectory_for(scene: Scene, ingest_entry: Path, max_side: int):
    """The dataset's render path in the scene frame at video resolution, or None when it has none."""
    f = ingest_entry / TRAJECTORY_FILE
    if not f.is_file():
        return None, {}
    traj = CamerasFile.load(f).cameras
    traj = traj.transformed(np.asarray(scene.normalized_from_capture, np.float64))
    traj = even_size(traj.resized(np.minimum(1.0, max_side / np.maximum(traj.width, traj.height))))
    return traj, {
        "poses": len(traj),
        "size": [int(traj.width[0]), int(traj.height[0])],
        "source": f"{scene.format} render path",
    }


def frame_times(n: int) -> np.ndarray:
    """The capture times in [0, 1] of n frames through time: 0 -> 1, the first and last included."""
    return np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(n)


def timesweep_for(cams: Cameras, aabb: np.ndarray, frames: int, max_side: int):
    """The orbit's first camera held still for `frames` frames (time runs while it stands)."""
    orbit, info = orbit_for(cams, aabb, frames, max_side)
    still = orbit.subset(np.zeros(frames, np.int64))
    return still, dict(info, camera="the orbit's first")


def path_for(
    kind: str, params: VideoConfig, scene: Scene, cams: Cameras, views: Views, ingest_entry: Path, dynamic: bool
) -> tuple[Cameras | None, dict, str]:
    """(the cameras of path `kind` at video resolution, what video.json says of it, "") for the
    scene's cameras `cams`, or (None, {}, why there is none): a path through time of a static model,
    a turntable of photos taken from one side, a trajectory the dataset does not ship."""
    aabb = np.asarray(scene.aabb)
    if kind in TIMED_PATHS and not dynamic:
        return None, {}, f"{kind}: the model is static (no times), so no {kind}.mp4"
    if kind in ("turntable", "orbit"):
        gap = azimuth_gap(cams, look_center(cams, aabb))
        if gap > TURNTABLE_MAX_GAP_DEG:
            why = (
                f"{kind}: left out, the photos leave {gap:.0f} degrees about the up axis unseen (more than "
                f"{TURNTABLE_MAX_GAP_DEG:.0f}): most of a turn would show sides no photo saw; the fly-through "
                "shows the captured side"
            )
            return None, {}, why
        return (*orbit_for(cams, aabb, params.frames, params.max_side), "")
    if kind == "timesweep":
        return (*timesweep_for(cams, aabb, params.frames, params.max_side), "")
    if kind == "flythrough":
        return (*flythrough_for(cams, views.train_index, aabb, params.frames, params.max_side), "")
    path, info = trajectory_for(scene, ingest_entry, params.max_side)
    if path is None:
        return None, {}, "trajectory: the dataset ships no render path (NSVF test_traj.txt), so no trajectory.mp4"
    return path, info, ""


def video_rays(
    params: VideoConfig, scene: Scene, cams: Cameras, views: Views, ingest_entry: Path, dynamic: bool
) -> int:
    """The rays the video stage renders: every frame's pixels over the paths of `params.paths`
    the scene has (a depth video comes from the same render)."""
    paths = [
        path_for(kind, params, scene, cams, views, ingest_entry, dynamic)[0] for kind in dict.fromkeys(params.paths)
    ]
    return sum(pixel_count(p) for p in paths if p is not None)


def _render(model, path: Cameras, desc: str, depth: bool, times: np.ndarray | None = None):
    """rgb frames (and depth where asked) of `path`, frame i at capture time times[i] (None: static)."""
    rgb, depths = [], []
    for i in tqdm(range(len(path)), desc=desc, unit="frame", dynamic_ncols=True):
        r = model.render_camera(path, i, time=None if times is None else 2 * float(times[i]) - 1)
        rgb.append(r["rgb"])
        if depth:
            depths.append(np.where(r["acc"] > 0.5, r["depth"] / np.maximum(r["acc"], 1e-6), np.inf))
    return rgb, depths


@dataclass
class VideoStageConfig:
    """`pipeline.config.Config.video` with max_side resolved (0 there: the training resolution),
    and the device the field renders on."""

    video: VideoConfig
    device: str

    @classmethod
    def of(cls, plan: Plan) -> VideoStageConfig:
        c = plan.config
        return cls(replace(c.video, max_side=c.video.max_side or c.train.max_side), c.train.device)

    def key(self) -> dict:
        return dict(asdict(self.video), device=self.device)


def run_video(
    train_entry: Path, frame_entry: Path, views_entry: Path, ingest_entry: Path, out: Path, cfg: VideoStageConfig, log
) -> dict:
    params = cfg.video
    check_paths(params.paths)
    device = pick_device(cfg.device)
    scene, cams = load_scene(frame_entry)
    views = Views.load(views_entry)
    model, _ = load_trained(train_entry, device)
    aabb = np.asarray(scene.aabb)
    fps, crf = params.fps, params.crf
    videos, summary = {}, VideoSummary(paths={})

    def encode(name: str, frames) -> None:
        write_video(out / name, frames, fps=fps, crf=crf)
        videos[name] = probe_video(out / name)

    dynamic = model.field.dynamic
    planned = {kind: path_for(kind, params, scene, cams, views, ingest_entry, dynamic) for kind in params.paths}
    # the depth video: the turntable's, or the fly-through's where the plan leaves the turntable out
    with_depth = next((k for k in ("turntable", "flythrough") if planned.get(k, (None,))[0] is not None), None)
    for kind, (path, info, absent) in planned.items():  # listed order, duplicates once
        if path is None:
            log(absent)
            summary.paths[kind] = {"absent": True}
            continue
        moved = 0
        if kind != "trajectory":
            path, moved = push_outside_box(path, aabb, margin=0.0)
            if moved:
                log(f"{moved} {kind} camera(s) were inside the scene box and were moved out along their view axis")
        else:
            lo, hi = aabb
            inside = int(np.sum(np.all((path.centers > lo) & (path.centers < hi), axis=1)))
            if inside:
                log(f"trajectory: {inside} of {len(path)} poses lie inside the scene box (rendered as given)")
        depth = kind == with_depth and params.depth
        times = frame_times(len(path)) if dynamic else None
        rgb, depths = _render(model, path, kind, depth, times)
        encode(f"{kind}.mp4", rgb)
        if depth:
            finite = np.concatenate([d[np.isfinite(d)] for d in depths]) if depths else np.array([])
            near, far = (np.percentile(finite, 1), np.percentile(finite, 99)) if finite.size else (0.0, 1.0)
            encode(f"{kind}_depth.mp4", (colorize_depth(d, near, far) for d in depths))
        summary.paths[kind] = dict(
            info, frames=len(path), moved_cameras=moved, **({"time": [0.0, 1.0]} if dynamic else {})
        )
        log(f"{kind}: {len(path)} frames at {path.width[0]}x{path.height[0]}")
    if "moved_cameras" in summary.paths.get("turntable", {}):  # the keys video.json had before video.paths
        summary.path = summary.paths["turntable"]
        summary.moved_cameras = summary.paths["turntable"]["moved_cameras"]
    summary.videos = videos
    summary.save(out)
    log("videos: " + ", ".join(videos))
    return {"frames": {k: v["frames"] for k, v in summary.paths.items() if "frames" in v}, "videos": list(videos)}


SPEC = StageSpec(
    # views: the training cameras the fly-through visits; ingest: a posed dataset's render path
    "video",
    2,
    lambda plan: ["train", "frame", "views", "ingest"],
    VideoStageConfig.of,
    lambda ctx, cfg: run_video(
        ctx.inputs["train"], ctx.inputs["frame"], ctx.inputs["views"], ctx.inputs["ingest"], ctx.out, cfg, ctx.log
    ),
    outputs=tuple(f"{p}.mp4" for p in PATHS) + ("turntable_depth.mp4", "flythrough_depth.mp4", VideoSummary.FILE),
    shown=("turntable.mp4", "turntable_depth.mp4", "flythrough.mp4", "trajectory.mp4", "timesweep.mp4", "orbit.mp4"),
    libraries=lambda plan: ["torch", "imageio-ffmpeg"],
    check=lambda plan: check_paths(plan.config.video.paths),
)
