"""F-score against the true surface at a series of mesh levels, on one density grid:
`python benchmarks/mesh_levels.py RUN CAPTURE RESOLUTION ALPHA[,ALPHA...]` (RUN, CAPTURE as for
`mesh_accuracy.py`). Checks `rtrf.mesh.choose_level` against ground truth: the level it picks
should be near the best of these. Alpha is the opacity of one grid step (the cell diagonal), as in
`mesh.level_alpha`; the interior is filled as the mesh stage fills it (the default
`mesh.fill_radius`, the cameras' space kept open, what the training views see from their rendered
depth); the meshes are not coloured.
"""

import sys
from pathlib import Path

import numpy as np
import torch
import trimesh

from benchmarks.mesh_accuracy import normalized_to_capture, to_true_frame
from pipeline.config import MeshConfig
from pipeline.handoffs import Views
from pipeline.stages.common import load_trained
from pipeline.stages.frame import load_scene
from rtrf.mesh import (
    CALIBRATION_RESOLUTION,
    PHOTO_DEPTH_TOLERANCE,
    density_grid,
    density_to_alpha_,
    fscore,
    grid_predicate,
    grid_spacing,
    level_surface,
    occupied_density,
    render_depth,
)


def main(run: Path, cap: Path, res: int, levels: list[float]) -> None:
    model, _ = load_trained(run / "train", torch.device("cpu"))
    to_capture = normalized_to_capture(run)
    to_true, truth, diag, _, _ = to_true_frame(run, cap)
    box = model.aabb.cpu().numpy()
    spacing = grid_spacing(box, res)
    alpha = density_to_alpha_(density_grid(occupied_density(model), box, res), float(np.linalg.norm(spacing)))
    fill = MeshConfig().fill_radius * float(np.linalg.norm(box[1] - box[0]))
    cameras = load_scene(run / "frame")[1]
    views = render_depth(model, cameras, Views.load(run / "views").train_index)
    tolerance = PHOTO_DEPTH_TOLERANCE * float(spacing.max())
    seen = grid_predicate(
        lambda p: views.checkable(p, tolerance),
        box[0],
        spacing,
        alpha.shape,
        stride=max(1, res // CALIBRATION_RESOLUTION),
    )
    for level in levels:
        mesh = level_surface(alpha, level, box[0], spacing, fill_radius=fill, free_points=cameras.centers, seen=seen)
        f = fscore(trimesh.Trimesh(to_true(to_capture(mesh.vertices)), mesh.faces, process=False), truth, 0.01 * diag)
        print(
            f"alpha {level:g}: {len(mesh.faces):,} faces, precision {f['precision']:.3f}, "
            f"recall {f['recall']:.3f}, F-score {f['fscore']:.3f}"
        )


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]), [float(x) for x in sys.argv[4].split(",")])
