"""Time one evaluation frame of a trained run: `python benchmarks/render_time.py RUN SIZE [CAMERA]`.

SIZE is a longest side (400: camera CAMERA (default 0, scene order) resized to it) or WxH (1280x720:
the camera resized to width W, its image cut to H rows about the principal point, so a square
Blender camera frames a wide view). Renders the frame with early ray termination
(`SceneModel.render_camera`, what the evaluate and video stages run) and without it (`render_rays`,
the training renderer, in chunks; the occupancy grid skips empty space in both), and prints both
times, their largest colour difference and the samples evaluated per ray. After a warm-up render of
64 rows, the frame with early termination is timed REPEATS times and its median printed (a shared
or throttled CPU moves single timings by a fifth); the one without it once."""

import dataclasses
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from pipeline.stages.frame import load_scene
from rtrf.cameras import Cameras, views_at
from rtrf.model import load_model
from rtrf.rays import Rays
from rtrf.render import render_chunked, render_rays

REPEATS = 5


def camera_at(cams: Cameras, i: int, size: str) -> Cameras:
    """Camera i at longest side `size`, or resized to width W and cut to H rows for `size` "WxH"."""
    if "x" not in size:
        return views_at(cams, [i], int(size))
    w, h = (int(v) for v in size.split("x"))
    cam = cams.subset([i])
    cam = cam.resized(np.array([w / float(cam.width[0])]))
    cut = (int(cam.height[0]) - h) / 2
    return dataclasses.replace(cam, height=np.array([h]), cy=cam.cy - cut)


def main(run: Path, size: str, camera: int = 0) -> None:
    model, _ = load_model(run / "train" / "model.pt")
    model.eval()
    _, cams = load_scene(run / "frame")
    cam = camera_at(cams, camera, size)
    o, d = cam.rays(0)
    rays = Rays.make(o, d, float(cam.near[0]), float(cam.far[0]))
    with torch.no_grad():
        render_chunked(model.field, model.background, rays[: 64 * int(cam.width[0])], model.sampler)  # warm-up
        seconds = []
        for _ in range(REPEATS):
            t0 = time.perf_counter()
            marching = model.render_camera(cam, 0)["rgb"].reshape(-1, 3)
            seconds.append(time.perf_counter() - t0)
        t1 = time.perf_counter()
        out = [
            render_rays(model.field, model.background, rays[i : i + 8192], model.sampler)
            for i in range(0, len(rays), 8192)
        ]
        t2 = time.perf_counter()
        n_marched = render_chunked(model.field, model.background, rays, model.sampler).n_samples
    full = torch.cat([o.rgb for o in out]).clamp(0, 1)
    diff = (full - torch.from_numpy(marching)).abs().max()
    n = len(rays)
    print(
        f"{int(cam.width[0])}x{int(cam.height[0])}, {torch.get_num_threads()} threads: early termination "
        f"{statistics.median(seconds):.2f} s (median of {REPEATS}; {min(seconds):.2f}-{max(seconds):.2f}; "
        f"{n_marched / n:.1f} samples per ray), without it {t2 - t1:.2f} s "
        f"({sum(o.n_samples for o in out) / n:.1f} samples per ray), max colour difference {float(diff):.4f}"
    )


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2], int(sys.argv[3]) if len(sys.argv) > 3 else 0)
