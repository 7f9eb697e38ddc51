"""mesh: marching cubes on the field's density, vertex colours from short inward rays, PLY + GLB."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from rtrf.mesh import (DecimationUnavailableError, EmptyFieldError, FullFieldError, extract_mesh,
                       inward_ray_color_fn, save_mesh)
from rtrf.render import render_segment

from ..cache import TIMINGS
from ..errors import PipelineError
from .common import load_trained, pick_device
from .frame import load_scene


def run_mesh(train_entry: Path, frame_entry: Path, out: Path, params: dict, log) -> dict:
    device = pick_device(params["device"])
    scene, _ = load_scene(frame_entry)
    model, _ = load_trained(train_entry, device)
    aabb = model.aabb
    res = params["resolution"]
    voxel = float(((aabb[1] - aabb[0]) / (res - 1)).max())

    def density(p: torch.Tensor) -> torch.Tensor:
        # Cells the training marked empty (a dilated grid, so surfaces keep their neighbours)
        # hold no density worth evaluating the network for.
        with torch.no_grad():
            sigma = torch.zeros(p.shape[0], device=p.device)
            occupied = model.occupancy.query(p)
            if bool(occupied.any()):
                sigma[occupied] = model.field.density(p[occupied])
            return sigma

    def render_fn(o, d, near, far):
        return render_segment(model.field, o, d, near, far)

    color_fn = inward_ray_color_fn(render_fn, offset=2 * voxel, length=4 * voxel)
    try:
        # Decimation (mesh.max_faces) runs inside extract_mesh after floater removal and before the
        # colours, so each kept vertex is coloured where it ended up.
        result = extract_mesh(density, color_fn, aabb.cpu(), res, params["level_alpha"],
                              min_component_fraction=params["min_component_fraction"],
                              max_faces=params["max_faces"] or None, device=device)
    except (EmptyFieldError, FullFieldError) as e:
        raise PipelineError(f"mesh: {e}", "the field has no surface at this level: try another "
                            "--set mesh.level_alpha, or train longer") from None
    except DecimationUnavailableError as e:
        raise PipelineError(f"mesh: {e}", "pip install fast-simplification, or --set mesh.max_faces=0") from None
    t = np.asarray(scene["normalized_from_capture"], np.float64)
    transform = np.linalg.inv(t) if params["frame"] == "capture" else np.eye(4)
    save_mesh(result.mesh, out / "mesh.ply", out / "mesh.glb", transform=transform)
    stats = dict(result.stats, frame=params["frame"])
    (out / TIMINGS).write_text(json.dumps({"extract_s": stats.pop("seconds", None)}))
    (out / "mesh.json").write_text(json.dumps(stats, indent=1, default=float))
    dec = stats.get("decimation")
    if dec:
        log(f"decimation to at most {dec['max_faces']:,} faces: {dec['faces_before']:,} -> {dec['faces_after']:,}"
            + (" (after Taubin smoothing)" if dec["smoothed"] else ""))
        if not dec["within_budget"]:
            log(f"warning: the mesh could not be decimated to {dec['max_faces']:,} faces; "
                f"it keeps {dec['faces_after']:,}")
    log(f"{stats['vertices']:,} vertices, {stats['faces']:,} faces, {stats['components_dropped']} floater(s) "
        f"dropped, {params['frame']} frame")
    return {"vertices": stats["vertices"], "faces": stats["faces"], "watertight": stats["watertight"]}
