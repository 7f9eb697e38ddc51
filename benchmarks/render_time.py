"""Time one evaluation frame of a trained run: `python benchmarks/render_time.py RUN SIDE`.

Renders camera 0 of RUN (scene order) at longest side SIDE with early ray termination
(`SceneModel.render_camera`) and densely (`render_rays` in chunks), and prints both times, their
largest colour difference and the samples evaluated per ray."""

import sys
import time
from pathlib import Path

import torch

from pipeline.stages.frame import load_scene
from rtrf.cameras import views_at
from rtrf.model import load_model
from rtrf.rays import Rays
from rtrf.render import render_rays


def main(run: Path, side: int) -> None:
    model, _ = load_model(run / "train" / "model.pt")
    model.eval()
    _, cams = load_scene(run / "frame")
    cam = views_at(cams, [0], side)
    rays = Rays.make(*cam.rays(0))
    with torch.no_grad():
        t0 = time.perf_counter()
        dense = torch.cat(
            [
                render_rays(model.field, model.background, rays[i : i + 8192], model.sampler).rgb
                for i in range(0, len(rays), 8192)
            ]
        )
        t1 = time.perf_counter()
        marching = model.render_camera(cam, 0)["rgb"].reshape(-1, 3)
        t2 = time.perf_counter()
    diff = (dense.clamp(0, 1) - torch.from_numpy(marching)).abs().max()
    print(
        f"{int(cam.width[0])}x{int(cam.height[0])}: dense {t1 - t0:.2f} s, early termination {t2 - t1:.2f} s, "
        f"max colour difference {float(diff):.4f}"
    )


if __name__ == "__main__":
    main(Path(sys.argv[1]), int(sys.argv[2]))
