"""What each training process of the train stage builds from the stage's inputs (rank 0 in the
stage, ranks 1.. in `train_ranks`): the scene, the training views, the model, the depth rays."""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from rtrf.background import BACKGROUND_COLORS
from rtrf.encoding import resolution_for_voxels
from rtrf.fields import FIELD_KINDS, FieldConfig
from rtrf.model import SceneModel
from rtrf.trainer import DepthBank, TrainConfig

from ..errors import PipelineError
from ..formats.base import observations_in
from ..handoffs import Scene, Views
from .common import load_views, pick_device, set_threads
from .frame import load_scene
from .needs import background_for, curriculum_for, density_for, distortion_for


def sparse_depth(frame_entry: Path, train_cams, train_index: list[int], aabb: np.ndarray) -> DepthBank | None:
    """Rays of the training views through the sparse points they observed (frame's points.npy and
    observations.npy, written for photos and COLMAP models), or None for an input without them."""
    points, observations = frame_entry / "points.npy", frame_entry / "observations.npy"
    if not (points.exists() and observations.exists()):
        return None
    seen = observations_in(np.load(observations), train_index)  # (training view, point row)
    return DepthBank.from_points(train_cams, np.load(points), seen, aabb)


def field_times(field_cfg: FieldConfig, scene: Scene, index: list[int]) -> np.ndarray | None:
    """The field times in [-1, 1] of views `index` for a dynamic field, None for a static one; a
    PipelineError for a dynamic field on a scene without times."""
    if not FIELD_KINDS[field_cfg.kind].dynamic:
        return None
    if scene.times is None:
        raise PipelineError(
            f"model.kind {field_cfg.kind!r} is a dynamic field, and this scene carries no times",
            "use a static preset (rtrf, the default) for a static scene",
        )
    return np.asarray([scene.times[i] for i in index], np.float32)


@dataclass
class TrainSetup:
    """What one training process builds from the stage's inputs: the scene, the training views
    (cameras, images), the background, the model, the depth rays and the held-out log subset."""

    scene: Scene
    train_cams: object
    images: list
    background: str
    background_why: str  # the reason for `background` (`background_for`)
    curriculum_why: str  # whether the model keeps its channel curriculum, and why (`curriculum_for`)
    density_why: str | None  # whether the mixing MLP's o0 joins the density, and why (`density_for`;
    # None for a field whose density has no such choice)
    distortion_why: str  # the distortion loss's weight, and why (`distortion_for`)
    random_bg: bool
    train_cfg: TrainConfig
    model: SceneModel
    depth: DepthBank | None
    eval_set: tuple | None
    device: torch.device
    train_times: np.ndarray | None  # (V,) field times of the training views, None for a static field
    eval_times: np.ndarray | None  # (E,) those of the held-out log subset


def setup_training(
    frame_entry: Path, views_entry: Path, image_dir: Path, params, rank: int = 0, with_eval: bool = True
) -> TrainSetup:
    """The model and data of one training process of `params` (the stage's TrainParams; `rank` of
    `params.train.nproc`; its device is
    CUDA device `rank` on a machine with several); `with_eval`: load the held-out log subset."""
    tp = params.train
    set_threads(tp.threads if tp.threads > 0 or tp.nproc == 1 else max(1, (os.cpu_count() or 1) // tp.nproc))
    device = pick_device(tp.device)
    if device.type == "cuda" and tp.nproc > 1:
        device = torch.device("cuda", rank % torch.cuda.device_count())
    scene, cams = load_scene(frame_entry)
    views = Views.load(views_entry)
    background, background_why = background_for(scene, tp.background)
    random_bg = tp.random_background and background in BACKGROUND_COLORS
    train_cams, images = load_views(
        scene, cams, image_dir, views.train_index, tp.max_side, None if random_bg else background
    )
    eval_index = views.heldout_index[:: max(1, len(views.heldout_index) // max(1, tp.eval_views))][: tp.eval_views]
    eval_set = None
    if eval_index and with_eval:
        side = tp.eval_max_side or tp.max_side
        eval_cams, eval_images = load_views(scene, cams, image_dir, eval_index, side, background)
        stride = tp.eval_stride
        eval_set = (eval_cams.strided(stride), [np.ascontiguousarray(im[::stride, ::stride]) for im in eval_images])
    train_cfg = tp.trainer_config(params.seed)
    distortion, distortion_why = distortion_for(train_cfg.distortion_weight, random_bg)
    train_cfg = replace(train_cfg, distortion_weight=distortion)
    torch.manual_seed(params.seed)
    aabb = torch.tensor(scene.aabb, dtype=torch.float32)
    size = (aabb[1] - aabb[0]).tolist()
    occ = [max(4, round(train_cfg.occupancy_resolution * s / max(size))) for s in size]
    field_cfg, curriculum_why = curriculum_for(params.model, train_cfg.iters, tp.curriculum)
    field_cfg, density_why = density_for(field_cfg, len(views.train_index), tp.sparse_views)
    model = SceneModel(
        field_cfg,
        aabb,
        resolution_for_voxels(train_cfg.voxels_init, size),
        background,
        occ,
        train_cfg.step_ratio,
        train_cfg.max_samples,
        train_cfg.outer_samples,
    )
    train_times = field_times(params.model, scene, views.train_index)
    eval_times = field_times(params.model, scene, eval_index) if eval_set else None
    # the sparse points of structure from motion hold still; a dynamic scene's do not
    depth = (
        None
        if train_times is not None
        else sparse_depth(frame_entry, train_cams, views.train_index, np.asarray(scene.aabb))
    )
    return TrainSetup(
        scene,
        train_cams,
        images,
        background,
        background_why,
        curriculum_why,
        density_why,
        distortion_why,
        random_bg,
        train_cfg,
        model,
        depth,
        eval_set,
        device,
        train_times,
        eval_times,
    )
