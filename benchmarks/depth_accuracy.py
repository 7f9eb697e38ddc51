"""How far a run's rendered surface lies from the procedural capture's true surface:
`python benchmarks/depth_accuracy.py RUN CAPTURE` (RUN: a run's output folder, CAPTURE: the folder
`make_capture` wrote). Renders the training views and every 4th held-out view at 100 px
(`rtrf.mesh.render_depth`: one point per pixel with opacity above 0.5, at its median
depth), maps the points onto the true frame (`mesh_accuracy.to_true_frame`) and prints, per set,
the number of opaque pixels and their distance to the true surface (fractions of the box diagonal)."""

import json
import sys
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from benchmarks.mesh_accuracy import normalized_to_capture, to_true_frame
from pipeline.handoffs import Views
from pipeline.stages.common import load_trained
from pipeline.stages.frame import load_scene
from rtrf.mesh import render_depth


def main(run: Path, cap: Path) -> dict:
    to_true, truth, diag, _, _ = to_true_frame(run, cap)
    _, cams = load_scene(run / "frame")
    model, _ = load_trained(run / "train", torch.device("cpu"))
    views = Views.load(run / "views")
    tree = cKDTree(trimesh.sample.sample_surface(truth, 1_000_000, seed=0)[0])
    to_capture = normalized_to_capture(run)
    out = {}
    for name, index in (("train", views.train_index), ("heldout", views.heldout_index[::4])):
        p = render_depth(model, cams, index).points()
        d = tree.query(to_true(to_capture(p)))[0] / diag
        out[name] = {
            "opaque_pixels": len(p),
            "median": float(np.median(d)),
            "mean": float(d.mean()),
            "within_1_percent": float((d < 0.01).mean()),
        }
    return out


if __name__ == "__main__":
    print(json.dumps(main(Path(sys.argv[1]), Path(sys.argv[2])), indent=1))
