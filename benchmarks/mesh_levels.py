"""F-score against the true surface at a series of mesh levels, on one density grid:
`python benchmarks/mesh_levels.py RUN CAPTURE RESOLUTION ALPHA[,ALPHA...]` (RUN, CAPTURE as for
`mesh_accuracy.py`). Checks `rtrf.mesh.choose_level` against ground truth: the level it picks
should be near the best of these. Alpha is the opacity of one grid step (the cell diagonal), as in
`mesh.level_alpha`; the meshes are not coloured.
"""
import json
import sys
from pathlib import Path

import numpy as np
import torch
import trimesh
from skimage.measure import marching_cubes

from pipeline.pose_eval import umeyama
from pipeline.stages.common import load_trained
from rtrf.cameras import load_cameras_json
from rtrf.mesh import _drop_floaters, density_grid, density_to_alpha_, fscore, grid_spacing


def main(run: Path, cap: Path, res: int, levels: list[float]) -> None:
    model, _ = load_trained(run / "train", torch.device("cpu"))
    capture_from_normalized = np.linalg.inv(json.loads((run / "frame" / "scene.json").read_text())["normalized_from_capture"])
    names, cams, _ = load_cameras_json(run / "poses" / "cameras.json")
    true_names, true_cams, _ = load_cameras_json(cap / "ground_truth" / "cameras.json")
    s, rot, t = umeyama(cams.centers, true_cams.centers[[true_names.index(n) for n in names]])
    truth = trimesh.load(cap / "ground_truth" / "mesh.ply", process=False)
    diag = float(np.linalg.norm(truth.bounds[1] - truth.bounds[0]))
    box = model.aabb.cpu().numpy()

    def density(p: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            sigma = torch.zeros(p.shape[0])
            occupied = model.occupancy.query(p)
            if bool(occupied.any()):
                sigma[occupied] = model.field.density(p[occupied])
            return sigma

    spacing = grid_spacing(box, res)
    alpha = density_to_alpha_(density_grid(density, box, res), float(np.linalg.norm(spacing)))
    for level in levels:
        verts, faces, _, _ = marching_cubes(alpha, level=level, spacing=tuple(spacing), gradient_direction="ascent")
        mesh, *_ = _drop_floaters(trimesh.Trimesh(verts + box[0], faces, process=False), 0.02)
        v = mesh.vertices @ capture_from_normalized[:3, :3].T + capture_from_normalized[:3, 3]
        f = fscore(trimesh.Trimesh(s * v @ rot.T + t, mesh.faces, process=False), truth, 0.01 * diag)
        print(f"alpha {level:g}: {len(mesh.faces):,} faces, precision {f['precision']:.3f}, "
              f"recall {f['recall']:.3f}, F-score {f['fscore']:.3f}")


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]), [float(x) for x in sys.argv[4].split(",")])
