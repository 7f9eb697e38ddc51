"""The mesh of a trained scene model: marching cubes on its density, vertices refined and coloured
from its photos, and checked against held-out photos.

The training views are rendered at `CALIBRATION_MAX_SIDE` pixels first (`render_depth`); every
pixel with opacity above `SURFACE_MIN_OPACITY` sees the surface at its median depth. Without a
level the iso-level is chosen per scene: `choose_level` keeps the level whose surface agrees best
with those points where the views can check it.

The inside of the surface is filled before marching cubes (`fill_radius`), so that only the outer
surface is meshed: whatever the surface encloses once gaps up to twice that fraction of the box
diagonal are closed, and, where those views show it, the inside of a shell with wider holes,
which a field trained on a few views often leaves (faint density that no view sees, walled in by
the surface and the space the views see; `fill_interior_`).

Refinement (`refine`, a fraction of the box diagonal): every vertex that two or more training
photos see moves along its normal, at most that far, to where those photos agree best
(`refine_vertices`): the field's surface lies a few grid cells from the truth, the photos, at
their full resolution, put it closer. The refined offsets differ from vertex to vertex by a
fraction of a cell; `smooth` Taubin passes (volume-preserving) smooth that, and marching cubes'
own faceting, before the colours are read.

Vertex colours (`colors`): "photos" reads each vertex from the training photos that see it
(visibility from the rendered depth), at their full resolution, and takes the field's colour only
for vertices no training photo sees; "field" takes the field's everywhere. The field's colour of a
vertex is a short ray through it from the training camera that faces it best
(`inward_ray_colors`, `facing_camera`): the photos keep detail that a field trained on a few,
downscaled views blurs.

The check: the finished mesh's colours against held-out photos (`heldout_check`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from ..cameras import Cameras
from ..rays import Rays
from ..render import render_segment
from .color import ColorFn, Photos, color_vertices, facing_camera, inward_ray_colors
from .extract import MeshOptions, MeshResult, ViewEvidence, extract_mesh
from .refine import refine_vertices, smooth
from .score import heldout_check
from .views import PHOTO_DEPTH_TOLERANCE, RenderedViews, occupied_density, render_depth

if TYPE_CHECKING:
    from ..model import SceneModel

PhotoReader = Callable[[int, tuple[int, int]], np.ndarray]
"""(camera index i, size (W, H)) -> photo i as (H, W, 4) float32 premultiplied colour and alpha in
0..1, as `photo_colors` takes it."""


@dataclass(frozen=True)
class ModelMeshOptions:
    """How `mesh_model` meshes a trained model.

    resolution: grid vertices per axis; level_alpha: the alpha level, strictly inside (0, 1), or
    None to choose it (`choose_level`); min_component_fraction, max_faces (None: no budget): as in
    `MeshOptions`; fill_radius: fraction of the box diagonal (0: no fill); refine: the farthest a
    vertex moves, fraction of the box diagonal (0: no refinement); smooth: Taubin passes (0: none);
    colors: "photos" or "field"; time: the field time in [-1, 1] of the mesh of a dynamic model
    (None for a static one). The photos of a dynamic capture were taken at other times, so a mesh
    at a time takes its colours from the field and is neither refined nor checked against them.
    """

    resolution: int
    level_alpha: float | None
    min_component_fraction: float
    max_faces: int | None
    fill_radius: float
    refine: float
    smooth: int
    colors: str
    time: float | None = None

    def __post_init__(self) -> None:
        if self.time is not None and (self.colors == "photos" or self.refine > 0):
            raise ValueError(
                "a mesh at a time (dynamic model) takes colors 'field' and refine 0: "
                "the photos show the scene at other times"
            )


@dataclass
class ModelMesh:
    """What `mesh_model` made.

    result: the mesh (model frame, refined, smoothed and coloured) and `extract_mesh`'s stats (taken
        before refinement); colored: `color_vertices`' counts; refined: `refine_vertices`' dict plus
        "max_offset" (world units), None without refinement; check: `heldout_check`'s dict, None
        without held-out views; timings: seconds of "refine_s", "colors_s", "heldout_check_s".
    """

    result: MeshResult
    colored: dict
    refined: dict | None
    check: dict | None
    timings: dict


def _field_color(
    model: SceneModel, centres: torch.Tensor, voxel: float, device: torch.device, time: float | None = None
) -> ColorFn:
    """A short ray through each vertex from the training camera (centres (K, 3)) that faces it best,
    at field time `time` (None: static)."""

    def render_fn(o, d, near, far):
        return render_segment(model.field, Rays.make(o, d, near, far, time))

    def field_color(p: torch.Tensor, inward: torch.Tensor) -> np.ndarray:
        toward = facing_camera(p, -inward, centres)
        return inward_ray_colors(render_fn, p, toward, offset=2 * voxel, length=4 * voxel, device=device)

    return field_color


def _extract(
    model: SceneModel,
    cams: Cameras,
    options: ModelMeshOptions,
    rendered: RenderedViews | None,
    fill: float | None,
    tolerance: float,
    device: torch.device,
) -> MeshResult:
    """`extract_mesh` on the model's occupied density, uncoloured; decimation (max_faces) runs inside
    it after floater removal and the colours come later, so each kept vertex is coloured where it
    ended up."""
    choose = options.level_alpha is None
    views = ViewEvidence(
        surface_points=rendered.points() if choose else None,
        checkable=rendered.checkable if choose else None,
        free_points=cams.centers,
        seen=(lambda p: rendered.checkable(p, tolerance)) if fill else None,
    )
    mesh_options = MeshOptions(
        resolution=options.resolution,
        level_alpha=options.level_alpha,
        min_component_fraction=options.min_component_fraction,
        max_faces=options.max_faces,
        fill_radius=fill,
    )
    return extract_mesh(
        occupied_density(model, options.time), None, model.aabb.cpu(), mesh_options, views, device=device
    )


def mesh_model(
    model: SceneModel,
    cams: Cameras,
    train_index: list[int],
    heldout_index: list[int],
    read: PhotoReader,
    options: ModelMeshOptions,
    device: torch.device,
) -> ModelMesh:
    """The mesh of a trained model (module doc), in its model frame.

    cams: every view of the scene (model frame, at the photos' sizes); train_index, heldout_index:
    indices into cams; read: the photos. Raises `EmptyFieldError`, `FullFieldError` and
    `DecimationUnavailableError` as `extract_mesh` does.
    """
    aabb = model.aabb
    voxel = float(((aabb[1] - aabb[0]) / (options.resolution - 1)).max())
    diagonal = float(torch.linalg.norm(aabb[1] - aabb[0]))  # world units
    centres = torch.as_tensor(cams.centers[train_index], dtype=torch.float32, device=device)
    use_photos = options.colors == "photos" or options.refine > 0
    fill = options.fill_radius * diagonal or None
    tolerance = PHOTO_DEPTH_TOLERANCE * voxel
    rendered = (
        render_depth(model, cams, train_index, time=options.time)
        if options.level_alpha is None or use_photos or fill
        else None
    )
    result = _extract(model, cams, options, rendered, fill, tolerance, device)

    refined, refine_s, photos = None, 0.0, None
    if use_photos:
        full = cams.subset(train_index)

        def images() -> Iterable[np.ndarray]:  # the training photos at full size, one at a time
            return (read(i, (int(full.width[k]), int(full.height[k]))) for k, i in enumerate(train_index))

        if options.refine > 0:
            t0 = time.perf_counter()
            reach = options.refine * diagonal
            refined = refine_vertices(
                result.mesh, Photos(full, images(), lambda k, p: rendered.sees(k, p, tolerance)), reach
            )
            refined["max_offset"] = reach
            refine_s = time.perf_counter() - t0
        if options.colors == "photos":
            photos = (full, images(), rendered)
    if options.smooth:
        smooth(result.mesh, options.smooth)
    t0 = time.perf_counter()
    colored = color_vertices(
        result.mesh, _field_color(model, centres, voxel, device, options.time), device, photos, tolerance
    )
    color_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    checked = heldout_index if options.time is None else []  # held-out photos are of other times
    check = heldout_check(result.mesh, model, cams, checked, read, tolerance) if checked else None
    check_s = time.perf_counter() - t0
    return ModelMesh(
        result, colored, refined, check, {"refine_s": refine_s, "colors_s": color_s, "heldout_check_s": check_s}
    )
