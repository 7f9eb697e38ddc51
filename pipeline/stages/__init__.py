"""The stages of `rtrf-pipeline run` and how they depend on each other.

ingest -> [poses] -> frame -> views -> train -> evaluate, mesh, video -> report.
`poses` (structure from motion) exists only for photo folders: a posed dataset's cameras come
from ingest, so a scene with poses never runs it.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from ..dag import Stage, StageContext
from ..sfm import SfmOptions

STAGE_NAMES = ["ingest", "poses", "frame", "views", "train", "evaluate", "mesh", "video", "report"]


@dataclass
class Plan:
    """What one `run` works on: the effective configuration, the input and its kind."""

    config: object          # pipeline.config.Config
    source: Path
    kind: str               # "photos" or a posed-dataset format name

    @property
    def image_stage(self) -> str:
        return "poses" if self.kind == "photos" else "ingest"


def build_stages(plan: Plan) -> list[Stage]:
    from .evaluate import run_evaluate
    from .frame import run_frame
    from .ingest import ingest_photos, ingest_posed
    from .mesh import run_mesh
    from .poses import run_poses
    from .report import run_report
    from .train import run_train
    from .video import run_video
    from .views import run_views

    cfg = plan.config
    img = plan.image_stage
    photos = plan.kind == "photos"

    def ingest(ctx: StageContext) -> dict:
        p = ctx.params
        if photos:
            return ingest_photos(ctx.source, ctx.out, p["max_side"], p["min_images"], ctx.log)
        return ingest_posed(ctx.source, plan.kind, ctx.out, p["max_side"], p["min_images"], ctx.log)

    def poses(ctx: StageContext) -> dict:
        opts = SfmOptions(**{k: v for k, v in ctx.params.items() if k in SfmOptions.__dataclass_fields__})
        return run_poses(ctx.inputs["ingest"], ctx.out, ctx.work, opts, ctx.log)

    def field_params(p) -> dict:
        return {"device": p.config.train.device, "max_side": p.config.train.max_side}

    stages = [
        Stage("ingest", 1, [], lambda p: dict(asdict(p.config.ingest), kind=p.kind), ingest,
              ["pillow"], hashes_source=True),
    ]
    if photos:
        stages.append(Stage("poses", 1, ["ingest"], lambda p: dict(asdict(p.config.poses), seed=p.config.seed),
                            poses, ["pycolmap"]))
    stages += [
        Stage("frame", 1, [img], lambda p: asdict(p.config.frame),
              lambda ctx: run_frame(ctx.inputs[img], ctx.out, ctx.params, ctx.log)),
        Stage("views", 1, ["frame", img], lambda p: dict(asdict(p.config.views), seed=p.config.seed),
              lambda ctx: run_views(ctx.inputs["frame"], ctx.inputs[img], ctx.out, ctx.params, ctx.log),
              ["opencv-contrib-python-headless"]),
        Stage("train", 1, ["frame", "views", img],
              lambda p: {"model": asdict(p.config.model), "train": asdict(p.config.train), "seed": p.config.seed},
              lambda ctx: run_train(ctx.inputs["frame"], ctx.inputs["views"], ctx.inputs[img], ctx.out, ctx.work,
                                    ctx.params, ctx.log), ["torch"]),
        Stage("evaluate", 1, ["train", "frame", "views", img],
              lambda p: dict(asdict(p.config.evaluate), **field_params(p)),
              lambda ctx: run_evaluate(ctx.inputs["train"], ctx.inputs["frame"], ctx.inputs["views"], ctx.inputs[img],
                                       ctx.out, ctx.params, ctx.log), ["torch", "scikit-image"]),
        Stage("mesh", 1, ["train", "frame"], lambda p: dict(asdict(p.config.mesh), device=p.config.train.device),
              lambda ctx: run_mesh(ctx.inputs["train"], ctx.inputs["frame"], ctx.out, ctx.params, ctx.log),
              ["torch", "scikit-image", "trimesh"]),
        Stage("video", 1, ["train", "frame"],
              lambda p: dict(asdict(p.config.video), device=p.config.train.device,
                             max_side=p.config.video.max_side or p.config.train.max_side),
              lambda ctx: run_video(ctx.inputs["train"], ctx.inputs["frame"], ctx.out, ctx.params, ctx.log),
              ["torch", "imageio-ffmpeg"]),
    ]
    report_deps = ["ingest"] + (["poses"] if photos else []) + ["frame", "views", "train", "evaluate", "mesh", "video"]
    stages.append(Stage("report", 1, report_deps, lambda p: asdict(p.config.report),
                        lambda ctx: run_report(ctx.inputs, ctx.out, ctx.params, ctx.log), ["matplotlib"]))
    return stages
