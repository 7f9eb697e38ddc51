"""A finished `rtrf-pipeline run` folder as the benchmark scripts read it (`load_run`): the trained
model, the cameras, the views and the training rays at the training resolution."""

from dataclasses import dataclass
from pathlib import Path

from pipeline.handoffs import TrainSummary, Views
from pipeline.stages.common import load_views
from pipeline.stages.frame import load_scene
from rtrf.banks import RayBank
from rtrf.cameras import Cameras
from rtrf.model import SceneModel, load_model


@dataclass
class FinishedRun:
    """model: the trained SceneModel; cams: every posed camera; views: the training / held-out
    split; side: the training images' long side, pixels; bank: the training views' rays."""

    model: SceneModel
    cams: Cameras
    views: Views
    side: int
    bank: RayBank


def load_run(run: Path) -> FinishedRun:
    """RUN's train, frame, views and image stage entries, loaded as the train stage loads them."""
    model, _ = load_model(run / "train" / "model.pt")
    scene, cams = load_scene(run / "frame")
    views = Views.load(run / "views")
    image_dir = run / ("poses" if (run / "poses").is_dir() else "ingest")
    side = max(TrainSummary.load(run / "train").image_size)
    sub, images = load_views(scene, cams, image_dir, views.train_index, side, model.background_kind)
    return FinishedRun(model, cams, views, side, RayBank.from_images(sub, [im[..., :3] for im in images]))
