"""mesh: marching cubes on the field's density, vertices refined and coloured from the photos, PLY + GLB.

The training views are rendered at `CALIBRATION_MAX_SIDE` pixels first; every pixel with opacity
above `SURFACE_MIN_OPACITY` sees the surface at its median depth. With `mesh.level_alpha` 0 (the
default) the iso-level is chosen per scene: `rtrf.mesh.choose_level` keeps the level whose surface
agrees best with those points where the views can check it.

The inside of the surface is filled before marching cubes (`mesh.fill_radius`; 0 turns it off),
so that only the outer surface is meshed: whatever the surface encloses once gaps up to twice
that fraction of the box diagonal are closed, and, where those views show it, the inside of a
shell with wider holes, which a field trained on a few views often leaves (faint density that no
view sees, walled in by the surface and the space the views see; `rtrf.mesh.fill_interior_`). On
a capture that sees the demo scene from above and below, the mesh's F-score against the truth
rises from 0.899 to 0.946 and its colour error falls from 0.118 to 0.105 (BENCHMARKS.md, "Mesh").

Refinement (`mesh.refine`, a fraction of the box diagonal; 0 turns it off): every vertex that two
or more training photos see moves along its normal, at most that far, to where those photos agree
best (`rtrf.mesh.refine_vertices`). The field's surface lies a few grid cells from the truth; the
photos, at their full resolution, put it closer: on the demo, the share of the mesh's area within
0.25 % of the diagonal of the truth rises from 58 % to 64 %, and the difference of its colours from
held-out photos falls from 0.047 to 0.038 (BENCHMARKS.md, "Mesh").

The refined offsets differ from vertex to vertex by a fraction of a cell; `mesh.smooth` Taubin
passes (default 3; volume-preserving) smooth that, and marching cubes' own faceting, before the
colours are read: the demo's mean angle between neighbouring faces falls from 15.5 degrees
(marching cubes) to 9.3, lego's from 13.3 to 12.0.

Vertex colours (`mesh.colors`): "photos" (the default) reads each vertex from the training photos
that see it (visibility from that rendered depth), at their full resolution, and takes the
field's colour only for vertices no training photo sees; "field" takes the field's everywhere.
The field's colour of a vertex is a short ray through it from the training camera that faces it
best (`rtrf.mesh.inward_ray_colors`). The photos keep detail a field trained on a few, downscaled
views blurs: on a demo mesh before refinement, 0.094 mean error against the true texture where
the photos see, the field 0.112; refined and smoothed, the photos 0.082 (BENCHMARKS.md, "Mesh").

The check: the finished mesh's colours against up to `HELDOUT_CHECK_VIEWS` held-out photos, which
neither shaped nor coloured it (`rtrf.mesh.photo_agreement`, mean absolute difference over the
vertices each sees), in mesh.json, the log and the report: a measure of the mesh that needs no
ground truth. A surface in the wrong place shows another part of the texture in a new view.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterable

import numpy as np
import torch
import trimesh

from rtrf.cameras import Cameras
from rtrf.mesh import (ColorFn, DecimationUnavailableError, EmptyFieldError, FullFieldError, extract_mesh,
                       facing_camera, inward_ray_colors, photo_agreement, photo_colors, refine_vertices, save_mesh,
                       vertex_colors)
from rtrf.model import SceneModel
from rtrf.render import render_segment

from ..cache import TIMINGS
from ..config import MeshConfig
from ..errors import PipelineError
from ..handoffs import MeshSummary, Views
from .common import load_trained, pick_device, read_rgba, views_at
from .frame import load_scene
from .spec import Plan, StageSpec, image_entry

CALIBRATION_MAX_SIDE = 100
"""Longest side (pixels) at which the training views are rendered for the surface points."""

SURFACE_MIN_OPACITY = 0.5
"""A pixel gives a surface point only where its ray's opacity exceeds this (not the background)."""

PHOTO_DEPTH_TOLERANCE = 2.0
"""A photo sees a vertex up to this many grid cells behind the surface its rendered depth shows
(1 to 4 change the demo's colour error by 0.001)."""

LOW_AGREEMENT = 0.5
"""Below this F-score between the chosen level's surface and the depth points, the stage warns."""

HELDOUT_CHECK_VIEWS = 10
"""The finished mesh's colours are compared with at most this many held-out photos, evenly spaced
among them (`rtrf.mesh.photo_agreement`; their depth rendered like the training views')."""

LOW_PHOTO_COVERAGE = 0.5
"""Below this fraction of vertices that a training photo sees, the stage warns: most of the mesh
is surface no photo shows, fog or the inside of the scene (the fox capture: 25 %; the demo, whose
slab's underside is in no photo: 64 %)."""


@dataclass
class RenderedViews:
    """Training views rendered small, and where each sees the surface.

    cameras: the K views at the render size; depth: K (h, w) median depths (world units along each
    pixel's ray, where its opacity reaches 1/2), inf where the pixel's opacity stays below
    `SURFACE_MIN_OPACITY` (it sees no surface, the background).
    """

    cameras: Cameras
    depth: list[np.ndarray]

    def points(self) -> np.ndarray:
        """(M, 3): origin + direction * median depth of every pixel that sees a surface, model frame.
        (The expected depth would lie behind that wherever the density rises over several samples.)"""
        pts = []
        for k, depth in enumerate(self.depth):
            o, d = (t.numpy() for t in self.cameras.rays(k))
            keep = np.isfinite(depth.reshape(-1))
            pts.append(o[keep] + d[keep] * depth.reshape(-1)[keep][:, None])
        return np.concatenate(pts) if pts else np.zeros((0, 3))

    def sees(self, k: int, p: np.ndarray, tolerance: float) -> np.ndarray:
        """(N,) bool: view k has points p (N, 3) in its image, in front of it, and not behind its
        rendered surface (distance at most the pixel's median depth + `tolerance`, world units;
        pixels without a surface see through)."""
        u, v, z = self.cameras.project(k, p)
        depth = self.depth[k]
        u, v = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
        inside = (z > 0) & (u >= 0) & (u < depth.shape[1]) & (v >= 0) & (v < depth.shape[0])
        limit = np.full(len(p), -np.inf)
        limit[inside] = depth[v[inside], u[inside]] + tolerance
        return inside & (np.linalg.norm(p - self.cameras.centers[k], axis=1) <= limit)

    def checkable(self, p: np.ndarray, tolerance: float) -> np.ndarray:
        """(N,) bool: one view sees p (`sees`). A surface no view can see (under the scene, inside an
        object) is neither right nor wrong to them (`rtrf.mesh.choose_level`'s `checkable`)."""
        ok = np.zeros(len(p), bool)
        for k in range(len(self.depth)):
            ok |= self.sees(k, p, tolerance)
        return ok


def render_depth(model: SceneModel, cams: Cameras, index: list[int], max_side: int = CALIBRATION_MAX_SIDE,
                 min_opacity: float = SURFACE_MIN_OPACITY) -> RenderedViews:
    """Views `index` of `cams` rendered at longest side `max_side`: their median depth where the
    opacity exceeds `min_opacity`."""
    sub = views_at(cams, index, max_side)
    depth = []
    for k in range(len(index)):
        r = model.render_camera(sub, k)
        keep = (r["acc"] > min_opacity) & (r["median_depth"] > 0)
        depth.append(np.where(keep, r["median_depth"], np.inf))
    return RenderedViews(sub, depth)


def color_vertices(mesh: trimesh.Trimesh, field_color: ColorFn, device: torch.device,
                   photos: tuple[Cameras, Iterable[np.ndarray], RenderedViews] | None, tolerance: float) -> dict:
    """Colour the mesh's vertices (model frame) in place: where `photos` (the training cameras at
    their images' size, those images as `rtrf.mesh.photo_colors` takes them, and the same views
    rendered) has a photo that sees a vertex (visibility: the rendered depth + `tolerance`, world
    units), from the photos; elsewhere, or everywhere when `photos` is None, from `field_color` (a
    `rtrf.mesh.extract_mesh` color_fn). Returns {"from_photos", "from_field"}: vertex counts."""
    verts, normals = np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals)
    rgba = np.full((len(verts), 4), 255, np.uint8)
    seen = np.zeros(len(verts), bool)
    if photos is not None:
        cameras, images, views = photos
        rgb, seen = photo_colors(verts, normals, cameras, images, lambda k, p: views.sees(k, p, tolerance))
        rgba[seen, :3] = np.round(rgb[seen] * 255.0).astype(np.uint8)
    if not seen.all():
        rgba[~seen] = vertex_colors(field_color, verts[~seen], normals[~seen], device=device)
    mesh.visual.vertex_colors = rgba
    return {"from_photos": int(seen.sum()), "from_field": int((~seen).sum())}


def heldout_check(mesh: trimesh.Trimesh, model: SceneModel, cams: Cameras, heldout: list[int], read,
                  tolerance: float) -> dict:
    """`rtrf.mesh.photo_agreement` of the mesh's vertex colours (model frame) with up to
    `HELDOUT_CHECK_VIEWS` of the held-out views `heldout` (indices into `cams`), evenly spaced;
    read(i, (W, H)) -> photo i as `photo_colors` takes it; visibility from their rendered depth with
    `tolerance` (world units). Returns its dict plus "views": the camera indices compared with."""
    pick = [heldout[j] for j in np.unique(np.linspace(0, len(heldout) - 1, HELDOUT_CHECK_VIEWS).round().astype(int))]
    views = render_depth(model, cams, pick)
    full = cams.subset(pick)
    images = (read(i, (int(full.width[k]), int(full.height[k]))) for k, i in enumerate(pick))
    colors = np.asarray(mesh.visual.vertex_colors)[:, :3] / 255.0
    check = photo_agreement(np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals), colors, full, images,
                            lambda k, p: views.sees(k, p, tolerance))
    return dict(check, views=pick)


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


def run_mesh(train_entry: Path, frame_entry: Path, views_entry: Path, image_entry: Path, out: Path,
             cfg: MeshStageConfig, log) -> dict:
    settings = cfg.mesh
    device = pick_device(cfg.device)
    scene, cams = load_scene(frame_entry)
    model, _ = load_trained(train_entry, device)
    aabb = model.aabb
    res = settings.resolution
    voxel = float(((aabb[1] - aabb[0]) / (res - 1)).max())

    def render_fn(o, d, near, far):
        return render_segment(model.field, o, d, near, far)

    views = Views.load(views_entry)
    train_index = views.train_index
    centres = torch.as_tensor(cams.centers[train_index], dtype=torch.float32, device=device)

    def field_color(p: torch.Tensor, inward: torch.Tensor) -> np.ndarray:
        # a short ray through each vertex from the training camera that faces it best
        toward = facing_camera(p, -inward, centres)
        return inward_ray_colors(render_fn, p, toward, offset=2 * voxel, length=4 * voxel, device=device)

    level = settings.level_alpha or None
    use_photos = settings.colors == "photos" or settings.refine > 0
    fill = settings.fill_radius * float(torch.linalg.norm(aabb[1] - aabb[0])) or None   # world units
    tolerance = PHOTO_DEPTH_TOLERANCE * voxel
    rendered = render_depth(model, cams, train_index) if level is None or use_photos or fill else None
    try:
        # Decimation (mesh.max_faces) runs inside extract_mesh after floater removal; the colours
        # come after it, so each kept vertex is coloured where it ended up.
        result = extract_mesh(occupied_density(model), None, aabb.cpu(), res, level,
                              min_component_fraction=settings.min_component_fraction,
                              max_faces=settings.max_faces or None, device=device,
                              surface_points=rendered.points() if level is None else None,
                              checkable=rendered.checkable if level is None else None, fill_radius=fill,
                              free_points=cams.centers,
                              seen=(lambda p: rendered.checkable(p, tolerance)) if fill else None)
    except (EmptyFieldError, FullFieldError) as e:
        raise PipelineError(f"mesh: {e}", "the field has no surface at this level: try another "
                            "--set mesh.level_alpha, or train longer") from None
    except DecimationUnavailableError as e:
        raise PipelineError(f"mesh: {e}", "pip install fast-simplification, or --set mesh.max_faces=0") from None

    def read(i: int, size: tuple[int, int]) -> np.ndarray:   # photo i at size (W, H), as photo_colors takes it
        return read_rgba(image_entry / scene.files[i], size)

    refined, refine_s, photos = None, 0.0, None
    if use_photos:
        full = cams.subset(train_index)

        def images() -> Iterable[np.ndarray]:   # the training photos at full size, one at a time
            return (read(i, (int(full.width[k]), int(full.height[k]))) for k, i in enumerate(train_index))

        if settings.refine > 0:
            t0 = time.perf_counter()
            reach = settings.refine * float(torch.linalg.norm(aabb[1] - aabb[0]))   # world units
            refined = refine_vertices(result.mesh, full, images(), lambda k, p: rendered.sees(k, p, tolerance), reach)
            refined["max_offset"] = reach
            refine_s = time.perf_counter() - t0
        if settings.colors == "photos":
            photos = (full, images(), rendered)
    if settings.smooth:
        trimesh.smoothing.filter_taubin(result.mesh, iterations=settings.smooth)   # in place
    t0 = time.perf_counter()
    colored = color_vertices(result.mesh, field_color, device, photos, tolerance)
    color_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    heldout = views.heldout_index
    check = heldout_check(result.mesh, model, cams, heldout, read, tolerance) if heldout else None
    check_s = time.perf_counter() - t0
    t = np.asarray(scene.normalized_from_capture, np.float64)
    transform = np.linalg.inv(t) if settings.frame == "capture" else np.eye(4)
    save_mesh(result.mesh, out / "mesh.ply", out / "mesh.glb", transform=transform)
    library_stats = dict(result.stats)
    (out / TIMINGS).write_text(json.dumps({"extract_s": library_stats.pop("seconds", None), "refine_s": refine_s,
                                           "colors_s": color_s, "heldout_check_s": check_s}))
    summary = MeshSummary(library_stats, frame=settings.frame, colors=colored, refined=refined, heldout_check=check,
                          volume=float(result.mesh.volume), bounds=np.asarray(result.mesh.bounds).tolist())
    summary.save(out)
    stats = summary.to_json()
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
        log(f"interior: {stats['interior_filled_voxels']:,} grid vertices filled inside closed surfaces (gaps up to "
            f"{2 * settings.fill_radius:.1%} of the box diagonal closed) and inside shells with wider holes, where "
            f"the field is faint and no training view sees in; the cameras' space kept open")
    dec = stats.get("decimation")
    if dec:
        log(f"decimation to at most {dec['max_faces']:,} faces: {dec['faces_before']:,} -> {dec['faces_after']:,}"
            + (" (after Taubin smoothing)" if dec["smoothed"] else ""))
        if not dec["within_budget"]:
            log(f"warning: the mesh could not be decimated to {dec['max_faces']:,} faces; "
                f"it keeps {dec['faces_after']:,}")
    n = stats["vertices"]
    if settings.smooth:
        log(f"smoothing: {settings.smooth} Taubin passes")
    if refined is not None:
        log(f"refinement: {refined['moved'] / n:.1%} of the vertices moved along their normals to where the "
            f"training photos agree (median {refined['median_offset']:.3g}, at most {refined['max_offset']:.3g}, "
            f"world units); the others lie where fewer than two photos see them or show no clear match")
    if photos is None:
        log("colours: from the field for every vertex (mesh.colors=field)")
    else:
        log(f"colours: {colored['from_photos'] / n:.1%} of the vertices from the {len(train_index)} training photos "
            f"that see them, {colored['from_field'] / n:.1%} (seen by no training photo) from the field")
    if photos is not None and colored["from_photos"] < LOW_PHOTO_COVERAGE * n:
        log(f"warning: only {colored['from_photos'] / n:.0%} of the mesh's vertices lie where a training photo sees "
            f"a surface; the rest is fog or hidden surface the field made up (more views, or a longer training, help)")
    if check is None:
        log("check: no held-out views to compare the mesh's colours with")
    elif check["mean_abs_error"] is None:
        log(f"check: none of the {check['photos']} held-out views sees the mesh")
    else:
        log(f"check: the mesh's colours differ from {check['photos']} held-out photos by {check['mean_abs_error']:.3f} "
            f"on average (0..1, over {check['pairs']:,} vertex views; photos it was not coloured from)")
    log(f"{stats['vertices']:,} vertices, {stats['faces']:,} faces, {stats['components_dropped']} floater(s) "
        f"dropped, {settings.frame} frame")
    return {"vertices": stats["vertices"], "faces": stats["faces"], "watertight": stats["watertight"]}


@dataclass
class MeshStageConfig:
    """`pipeline.config.Config.mesh` and the device the field is sampled on."""

    mesh: MeshConfig
    device: str

    @classmethod
    def of(cls, plan: Plan) -> MeshStageConfig:
        return cls(plan.config.mesh, plan.config.train.device)

    def key(self) -> dict:
        return dict(asdict(self.mesh), device=self.device)


SPEC = StageSpec(
    # version 3: the level chosen from the training views' depth (views: which views those are);
    # version 4: the interior filled, the level chosen against the median depth where the views see;
    # the decimator's version is part of the key only when it runs.
    # version 5: vertex colours from the training photos (the images are an input);
    # version 6: vertices refined from the photos (mesh.refine) and smoothed (mesh.smooth), colours
    # checked against held-out photos
    # version 7: the inside of shells with wide holes filled where no training view sees in
    "mesh", 7, lambda plan: ["train", "frame", "views", plan.image_stage], MeshStageConfig.of,
    lambda ctx, cfg: run_mesh(ctx.inputs["train"], ctx.inputs["frame"], ctx.inputs["views"], image_entry(ctx.inputs),
                              ctx.out, cfg, ctx.log),
    outputs=("mesh.ply", "mesh.glb", MeshSummary.FILE, TIMINGS), shown=("mesh.ply", "mesh.glb"),
    libraries=lambda plan: ["torch", "scikit-image", "trimesh"]
    + (["fast-simplification"] if plan.config.mesh.max_faces else []))
