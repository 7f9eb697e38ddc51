"""mesh: the trained field's mesh (`rtrf.mesh.mesh_model`), written as PLY + GLB, with mesh.json.

The stage reads the trained model, the scene's cameras, the view split and the photos, hands them
to the library, and writes the mesh (in the capture's frame or the normalised one, `mesh.frame`),
its stats and timings, and a summary in the log: the level and how it was chosen, the interior
fill, the decimation, the refinement, where the colours came from, and the held-out check.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from rtrf.fields import FIELD_KINDS
from rtrf.mesh import (
    DecimationUnavailableError,
    EmptyFieldError,
    FullFieldError,
    ModelMeshOptions,
    mesh_model,
    save_mesh,
)

from ..cache import TIMINGS
from ..config import MeshConfig
from ..errors import PipelineError
from ..handoffs import MeshSummary, Views
from .common import load_trained, pick_device, read_rgba
from .frame import load_scene
from .spec import Plan, StageSpec, on_trained_model, trained_model_inputs

LOW_AGREEMENT = 0.5
"""Below this F-score between the chosen level's surface and the depth points, the stage warns."""

LOW_PHOTO_COVERAGE = 0.5
"""Below this fraction of vertices that a training photo sees, the stage warns: most of the mesh
is surface no photo shows, fog or the inside of the scene."""


@dataclass
class MeshStageConfig:
    """`pipeline.config.Config.mesh`, the device the field is sampled on, and whether the field is
    dynamic (`mesh.time` is read only then, and only then in the key: static keys stay as they were)."""

    mesh: MeshConfig
    device: str
    dynamic: bool = False

    @classmethod
    def of(cls, plan: Plan) -> MeshStageConfig:
        return cls(plan.config.mesh, plan.config.train.device, FIELD_KINDS[plan.config.model.kind].dynamic)

    def key(self) -> dict:
        mesh = asdict(self.mesh)
        if not self.dynamic:
            del mesh["time"]
        return dict(mesh, device=self.device)


def _options(params: MeshConfig, dynamic: bool) -> ModelMeshOptions:
    """The library's options from the stage's `mesh.*` settings (level 0: chosen; max_faces 0: none;
    a dynamic model's mesh at the field time of `mesh.time`, which needs colors field and refine 0)."""
    if dynamic and (params.colors != "field" or params.refine > 0):
        raise PipelineError(
            "mesh: a dynamic model's mesh shows one time, and the photos show others",
            "use --set mesh.colors=field --set mesh.refine=0 (the rtrf-dynamic preset's)",
        )
    return ModelMeshOptions(
        resolution=params.resolution,
        level_alpha=params.level_alpha or None,
        min_component_fraction=params.min_component_fraction,
        max_faces=params.max_faces or None,
        fill_radius=params.fill_radius,
        refine=params.refine,
        smooth=params.smooth,
        colors=params.colors,
        time=2 * params.time - 1 if dynamic else None,
    )


def run_mesh(
    train_entry: Path, frame_entry: Path, views_entry: Path, image_entry: Path, out: Path, cfg: MeshStageConfig, log
) -> dict:
    params = cfg.mesh
    device = pick_device(cfg.device)
    scene, cams = load_scene(frame_entry)
    model, _ = load_trained(train_entry, device)
    views = Views.load(views_entry)
    train_index = views.train_index

    def read(i: int, size: tuple[int, int]) -> np.ndarray:  # photo i at size (W, H), as photo_colors takes it
        return read_rgba(image_entry / scene.files[i], size)

    try:
        made = mesh_model(model, cams, train_index, views.heldout_index, read, _options(params, cfg.dynamic), device)
    except (EmptyFieldError, FullFieldError) as e:
        raise PipelineError(
            f"mesh: {e}", "the field has no surface at this level: try another --set mesh.level_alpha, or train longer"
        ) from None
    except DecimationUnavailableError as e:
        raise PipelineError(f"mesh: {e}", "pip install fast-simplification, or --set mesh.max_faces=0") from None
    mesh = made.result.mesh
    t = np.asarray(scene.normalized_from_capture, np.float64)
    transform = np.linalg.inv(t) if params.frame == "capture" else np.eye(4)
    save_mesh(mesh, out / "mesh.ply", out / "mesh.glb", transform=transform)
    library_stats = dict(made.result.stats)
    (out / TIMINGS).write_text(json.dumps({"extract_s": library_stats.pop("seconds", None), **made.timings}))
    summary = MeshSummary(
        library_stats,
        frame=params.frame,
        colors=made.colored,
        refined=made.refined,
        heldout_check=made.check,
        volume=float(mesh.volume),
        bounds=np.asarray(mesh.bounds).tolist(),
        time=params.time if cfg.dynamic else None,
    )
    summary.save(out)
    stats = summary.to_json()
    _log_summary(stats, params, len(train_index), log)
    return {"vertices": stats["vertices"], "faces": stats["faces"], "watertight": stats["watertight"]}


def _log_summary(stats: dict, params: MeshConfig, n_train: int, log) -> None:
    """The mesh stage's log: level, fill, decimation, smoothing, refinement, colours, check, counts."""
    level = params.level_alpha or None
    colored, refined, check = stats["colors"], stats["refined"], stats["heldout_check"]
    from_photos = params.colors == "photos"
    cal = stats.get("level_calibration")
    if cal and cal["level"] is not None:
        tried = ", ".join(f"{t['level']:g}: {t['fscore']:.2f}" for t in cal["tried"])
        k = cal["stride"]
        nth = f"{k}{'th' if 10 <= k % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(k % 10, 'th')}"
        grid = "the grid" if k == 1 else f"every {nth} grid vertex"
        log(
            f"level: alpha {stats['level']:g} per cell diagonal, chosen by agreement with {cal['points']:,} points "
            f"of the training views' rendered depth (F-score at {cal['tolerance']:.3g} on {grid}; {tried})"
        )
        if cal["fscore"] < LOW_AGREEMENT:
            log(
                f"warning: at its best level the mesh agrees with the rendered depth only to F-score "
                f"{cal['fscore']:.2f}; the field may be foggy or the views may not see a closed surface"
            )
    elif level is None:
        log(f"level: alpha {stats['level']:g} (no surface point in the training views to choose it from)")
    if stats["interior_filled_voxels"] is not None:
        log(
            f"interior: {stats['interior_filled_voxels']:,} grid vertices filled inside closed surfaces (gaps up to "
            f"{2 * params.fill_radius:.1%} of the box diagonal closed) and inside shells with wider holes, where "
            f"the field is faint and no training view sees in; the cameras' space kept open"
        )
    dec = stats.get("decimation")
    if dec:
        log(
            f"decimation to at most {dec['max_faces']:,} faces: {dec['faces_before']:,} -> {dec['faces_after']:,}"
            + (" (after Taubin smoothing)" if dec["smoothed"] else "")
        )
        if not dec["within_budget"]:
            log(
                f"warning: the mesh could not be decimated to {dec['max_faces']:,} faces; "
                f"it keeps {dec['faces_after']:,}"
            )
    n = stats["vertices"]
    if params.smooth:
        log(f"smoothing: {params.smooth} Taubin passes")
    if refined is not None:
        log(
            f"refinement: {refined['moved'] / n:.1%} of the vertices moved along their normals to where the "
            f"training photos agree (median {refined['median_offset']:.3g}, at most {refined['max_offset']:.3g}, "
            f"world units); the others lie where fewer than two photos see them or show no clear match"
        )
    if not from_photos:
        log("colours: from the field for every vertex (mesh.colors=field)")
    else:
        log(
            f"colours: {colored['from_photos'] / n:.1%} of the vertices from the {n_train} training photos "
            f"that see them, {colored['from_field'] / n:.1%} (seen by no training photo) from the field"
        )
    if from_photos and colored["from_photos"] < LOW_PHOTO_COVERAGE * n:
        log(
            f"warning: only {colored['from_photos'] / n:.0%} of the mesh's vertices lie where a training photo sees "
            f"a surface; the rest is fog or hidden surface the field made up (more views, or a longer training, help)"
        )
    if check is None:
        log("check: no held-out views to compare the mesh's colours with")
    elif check["mean_abs_error"] is None:
        log(f"check: none of the {check['photos']} held-out views sees the mesh")
    else:
        log(
            f"check: the mesh's colours differ from {check['photos']} held-out photos by {check['mean_abs_error']:.3f} "
            f"on average (0..1, over {check['pairs']:,} vertex views; photos it was not coloured from)"
        )
    log(
        f"{stats['vertices']:,} vertices, {stats['faces']:,} faces, {stats['components_dropped']} floater(s) "
        f"dropped, {params.frame} frame"
    )


SPEC = StageSpec(
    # version 3: the level chosen from the training views' depth (views: which views those are);
    # version 4: the interior filled, the level chosen against the median depth where the views see;
    # the decimator's version is part of the key only when it runs.
    # version 5: vertex colours from the training photos (the images are an input);
    # version 6: vertices refined from the photos (mesh.refine) and smoothed (mesh.smooth), colours
    # checked against held-out photos
    # version 7: the inside of shells with wide holes filled where no training view sees in
    "mesh",
    7,
    trained_model_inputs,
    MeshStageConfig.of,
    on_trained_model(run_mesh),
    outputs=("mesh.ply", "mesh.glb", MeshSummary.FILE, TIMINGS),
    shown=("mesh.ply", "mesh.glb"),
    libraries=lambda plan: (
        ["torch", "scikit-image", "trimesh"] + (["fast-simplification"] if plan.config.mesh.max_faces else [])
    ),
)
