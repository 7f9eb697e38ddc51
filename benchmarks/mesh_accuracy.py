"""A run's mesh against the procedural capture's true surface:
`python benchmarks/mesh_accuracy.py RUN CAPTURE` (RUN: a run's output folder, CAPTURE: the folder
`make_capture` wrote, with ground_truth/). The mesh (capture frame) is mapped onto the true frame by
the Umeyama similarity of the camera centres. Prints the F-score at 1 % of the true box diagonal
against the whole true surface and against its part that a training camera sees (the slab's
underside and sides, and the faces turned away from the 25-degree orbit, are in no photo; the
precision is the same for both), and the mean absolute vertex-colour error (0..1) against the true
texture over vertices inside the true bounds."""
import json
import sys
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from examples.procedural import cast_rays, texture_rgb
from pipeline.pose_eval import umeyama
from rtrf.cameras import load_cameras_json
from rtrf.mesh import fscore

N_SAMPLES = 100000


def visible(points: np.ndarray, cams, index: list[int], tolerance: float) -> np.ndarray:
    """(N,) bool: the true surface point is in view of, and unoccluded from, one of cameras `index`."""
    seen = np.zeros(len(points), bool)
    for i in index:
        c = cams.centers[i]
        d = points - c
        dist = np.linalg.norm(d, axis=1)
        hit, _ = cast_rays(c, d / dist[:, None])
        w2c = np.linalg.inv(cams.c2w[i])
        pc = points @ w2c[:3, :3].T + w2c[:3, 3]
        z = np.maximum(pc[:, 2], 1e-9)
        u, v = cams.fx[i] * pc[:, 0] / z + cams.cx[i], cams.fy[i] * pc[:, 1] / z + cams.cy[i]
        in_view = (pc[:, 2] > 0) & (u >= 0) & (u < cams.width[i]) & (v >= 0) & (v < cams.height[i])
        seen |= in_view & (np.abs(hit - dist) < tolerance)
    return seen


def to_true_frame(run: Path, cap: Path):
    """(map: capture-frame points (N, 3) -> the true frame, by the Umeyama similarity of the camera
    centres; the true mesh; its box diagonal; the true cameras and their names)."""
    names, cams, _ = load_cameras_json(run / "poses" / "cameras.json")
    true_names, true_cams, _ = load_cameras_json(cap / "ground_truth" / "cameras.json")
    s, rot, t = umeyama(cams.centers, true_cams.centers[[true_names.index(n) for n in names]])
    truth = trimesh.load(cap / "ground_truth" / "mesh.ply", process=False)
    diag = float(np.linalg.norm(truth.bounds[1] - truth.bounds[0]))
    return (lambda x: s * x @ rot.T + t), truth, diag, true_cams, true_names


def main(run: Path, cap: Path) -> dict:
    to_true, truth, diag, true_cams, true_names = to_true_frame(run, cap)
    mesh = trimesh.load(run / "mesh" / "mesh.ply", process=False)
    v = to_true(mesh.vertices)
    pred = trimesh.Trimesh(v, mesh.faces, process=False)
    f = fscore(pred, truth, 0.01 * diag, n_samples=N_SAMPLES)
    train = json.loads((run / "views" / "views.json").read_text())["train"]
    g, _ = trimesh.sample.sample_surface(truth, N_SAMPLES, seed=0)
    seen = visible(g, true_cams, [true_names.index(n) for n in train], 1e-3 * diag)
    p, _ = trimesh.sample.sample_surface(pred, N_SAMPLES, seed=0)
    recall_seen = float(np.mean(cKDTree(p).query(g[seen])[0] <= 0.01 * diag))
    prec = f["precision"]
    f_seen = 0.0 if prec + recall_seen == 0 else 2 * prec * recall_seen / (prec + recall_seen)
    colours = np.asarray(mesh.visual.vertex_colors)[:, :3] / 255.0
    inside = np.all((v >= truth.bounds[0] - 0.01 * diag) & (v <= truth.bounds[1] + 0.01 * diag), 1)
    return {"fscore": f, "seen": {"fraction_of_truth": float(seen.mean()), "recall": recall_seen, "fscore": f_seen},
            "diag": diag, "mean_abs_color_error": float(np.abs(colours[inside] - texture_rgb(v[inside])).mean()),
            "vertices": len(v), "inside_fraction": float(inside.mean())}


if __name__ == "__main__":
    print(json.dumps(main(Path(sys.argv[1]), Path(sys.argv[2])), indent=1, default=float))
