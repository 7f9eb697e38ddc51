"""mesh: marching cubes on the field's density, vertex colours from short inward rays, PLY + GLB.

With `mesh.level_alpha` 0 (the default) the iso-level is chosen per scene: the training views are
rendered at `CALIBRATION_MAX_SIDE` pixels, every pixel with opacity above `SURFACE_MIN_OPACITY`
gives a surface point at its median depth, and `rtrf.mesh.choose_level` keeps the level whose
surface agrees best with those points where the views can check it.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from rtrf.cameras import Cameras
from rtrf.mesh import (DecimationUnavailableError, EmptyFieldError, FullFieldError, extract_mesh,
                       facing_camera, inward_ray_colors, save_mesh)
from rtrf.model import SceneModel
from rtrf.render import render_segment

from ..cache import TIMINGS
from ..errors import PipelineError
from .common import load_trained, pick_device, read_json, views_at
from .frame import load_scene

CALIBRATION_MAX_SIDE = 100
"""Longest side (pixels) at which the training views are rendered for the surface points."""

SURFACE_MIN_OPACITY = 0.5
"""A pixel gives a surface point only where its ray's opacity exceeds this (not the background)."""

LOW_AGREEMENT = 0.5
"""Below this F-score between the chosen level's surface and the depth points, the stage warns."""


def rendered_surface(model: SceneModel, cams: Cameras, index: list[int], max_side: int = CALIBRATION_MAX_SIDE,
                     min_opacity: float = SURFACE_MIN_OPACITY) -> tuple[np.ndarray, Callable]:
    """Where views `index` of `cams`, rendered at `max_side`, see the surface: (points, checkable).

    points (M, 3): each pixel whose opacity exceeds `min_opacity` gives origin + direction * its
    median depth, where its ray's opacity reaches 1/2 (world units of the model's frame). The
    expected depth would lie behind that wherever the density rises over several samples.
    checkable(p (N, 3), tolerance) -> (N,) bool: true where one view can check a point, that is,
    sees it in its image, in front of it, and not behind its rendered surface (distance at most
    the pixel's median depth + `tolerance`; pixels without a surface see through). A surface the
    views cannot check (under the scene, inside an object) is neither right nor wrong to them.
    """
    sub = views_at(cams, index, max_side)
    points, seen_depth = [], []
    for k in range(len(index)):
        r = model.render_camera(sub, k)
        o, d = (t.numpy() for t in sub.rays(k))
        acc, depth = r["acc"].reshape(-1), r["median_depth"].reshape(-1)
        keep = (acc > min_opacity) & (depth > 0)
        points.append(o[keep] + d[keep] * depth[keep][:, None])
        seen_depth.append(np.where(keep, depth, np.inf).reshape(r["acc"].shape))

    def checkable(p: np.ndarray, tolerance: float) -> np.ndarray:
        ok = np.zeros(len(p), bool)
        for k, depth in enumerate(seen_depth):
            u, v, z = sub.project(k, p)
            u, v = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
            inside = (z > 0) & (u >= 0) & (u < depth.shape[1]) & (v >= 0) & (v < depth.shape[0])
            limit = np.full(len(p), -np.inf)
            limit[inside] = depth[v[inside], u[inside]] + tolerance
            ok |= inside & (np.linalg.norm(p - sub.centers[k], axis=1) <= limit)
        return ok

    return (np.concatenate(points) if points else np.zeros((0, 3))), checkable


def occupied_density(model: SceneModel):
    """The `density_fn` of `rtrf.mesh.extract_mesh` for a trained model: its field's sigma, and 0 in
    the cells the training marked empty (a dilated grid, so surfaces keep their neighbours), which
    hold no density worth evaluating the network for."""
    @torch.no_grad()
    def density(p: torch.Tensor) -> torch.Tensor:
        sigma = torch.zeros(p.shape[0], device=p.device)
        occupied = model.occupancy.query(p)
        if bool(occupied.any()):
            sigma[occupied] = model.field.density(p[occupied])
        return sigma
    return density


def run_mesh(train_entry: Path, frame_entry: Path, views_entry: Path, out: Path, params: dict, log) -> dict:
    device = pick_device(params["device"])
    scene, cams = load_scene(frame_entry)
    model, _ = load_trained(train_entry, device)
    aabb = model.aabb
    res = params["resolution"]
    voxel = float(((aabb[1] - aabb[0]) / (res - 1)).max())

    def render_fn(o, d, near, far):
        return render_segment(model.field, o, d, near, far)

    train_index = read_json(views_entry / "views.json")["train_index"]
    centres = torch.as_tensor(cams.centers[train_index], dtype=torch.float32, device=device)

    def color_fn(p: torch.Tensor, inward: torch.Tensor) -> np.ndarray:
        # a short ray through each vertex from the training camera that faces it best
        toward = facing_camera(p, -inward, centres)
        return inward_ray_colors(render_fn, p, toward, offset=2 * voxel, length=4 * voxel, device=device)

    level = params["level_alpha"] or None
    points, checkable = rendered_surface(model, cams, train_index) if level is None else (None, None)
    try:
        # Decimation (mesh.max_faces) runs inside extract_mesh after floater removal and before the
        # colours, so each kept vertex is coloured where it ended up.
        fill = params["fill_radius"] * float(torch.linalg.norm(aabb[1] - aabb[0])) or None   # world units
        result = extract_mesh(occupied_density(model), color_fn, aabb.cpu(), res, level,
                              min_component_fraction=params["min_component_fraction"],
                              max_faces=params["max_faces"] or None, device=device, surface_points=points,
                              checkable=checkable, fill_radius=fill, free_points=cams.centers)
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
    cal = stats.get("level_calibration")
    if cal and cal["level"] is not None:
        tried = ", ".join(f"{t['level']:g}: {t['fscore']:.2f}" for t in cal["tried"])
        k = cal["stride"]
        nth = f"{k}{'th' if 10 <= k % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(k % 10, 'th')}"
        grid = "the grid" if k == 1 else f"every {nth} grid vertex"
        log(f"level: alpha {stats['level']:g} per cell diagonal, chosen by agreement with {cal['points']:,} points "
            f"of the training views' rendered depth (F-score at {cal['tolerance']:.3g} on {grid}; {tried})")
        if cal["fscore"] < LOW_AGREEMENT:
            log(f"warning: at its best level the mesh agrees with the rendered depth only to F-score "
                f"{cal['fscore']:.2f}; the field may be foggy or the views may not see a closed surface")
    elif level is None:
        log(f"level: alpha {stats['level']:g} (no surface point in the training views to choose it from)")
    if stats["interior_filled_voxels"] is not None:
        log(f"interior: {stats['interior_filled_voxels']:,} grid vertices inside closed surfaces filled (gaps up to "
            f"{2 * params['fill_radius']:.1%} of the box diagonal closed; the cameras' space kept open)")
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
