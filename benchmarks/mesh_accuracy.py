"""A run's mesh against the procedural capture's true surface:
`python benchmarks/mesh_accuracy.py RUN CAPTURE` (RUN: a run's output folder, CAPTURE: the folder
`make_capture` wrote, with ground_truth/). The mesh (capture frame) is mapped onto the true frame by
the Umeyama similarity of the camera centres; prints the F-score at 1 % of the true box diagonal and
the mean absolute vertex-colour error (0..1) against the true texture, over vertices inside the true
bounds."""
import json
import sys
from pathlib import Path

import numpy as np
import trimesh

from examples.procedural import texture_rgb
from pipeline.pose_eval import umeyama
from rtrf.cameras import load_cameras_json
from rtrf.mesh import fscore


def main(run: Path, cap: Path) -> dict:
    names, cams, _ = load_cameras_json(run / "poses" / "cameras.json")
    true_names, true_cams, _ = load_cameras_json(cap / "ground_truth" / "cameras.json")
    s, rot, t = umeyama(cams.centers, true_cams.centers[[true_names.index(n) for n in names]])
    mesh = trimesh.load(run / "mesh" / "mesh.ply", process=False)
    v = s * mesh.vertices @ rot.T + t
    truth = trimesh.load(cap / "ground_truth" / "mesh.ply", process=False)
    diag = float(np.linalg.norm(truth.bounds[1] - truth.bounds[0]))
    f = fscore(trimesh.Trimesh(v, mesh.faces, process=False), truth, 0.01 * diag)
    colours = np.asarray(mesh.visual.vertex_colors)[:, :3] / 255.0
    inside = np.all((v >= truth.bounds[0] - 0.01 * diag) & (v <= truth.bounds[1] + 0.01 * diag), 1)
    return {"fscore": f, "diag": diag, "mean_abs_color_error": float(np.abs(colours[inside] - texture_rgb(v[inside])).mean()),
            "vertices": len(v), "inside_fraction": float(inside.mean())}


if __name__ == "__main__":
    print(json.dumps(main(Path(sys.argv[1]), Path(sys.argv[2])), indent=1, default=float))
