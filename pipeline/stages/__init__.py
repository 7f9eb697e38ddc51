"""The stages of `rtrf-pipeline run` and how they depend on each other.

ingest -> [poses] -> frame -> views -> train -> evaluate, mesh, video -> report.
`poses` (structure from motion) exists only for photo folders and videos (whose ingest extracts the
sharpest frame of each window): a posed dataset's cameras come from ingest, so a scene with poses
never runs it.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from ..dag import Stage, StageContext
from ..sfm import SfmOptions

STAGE_NAMES = ["ingest", "poses", "frame", "views", "train", "evaluate", "mesh", "video", "report"]
SFM_KINDS = ("photos", "video")
"""Input kinds without poses: structure from motion (the poses stage) finds them."""
VIDEO_ONLY_INGEST_KEYS = ("video_fps",)
"""IngestConfig keys that only a video's ingest reads (left out of the other kinds' cache keys)."""


def resolve_matcher(matcher: str, kind: str) -> str:
    """PosesConfig.matcher "auto" -> "sequential" for video frames (ordered in time), "exhaustive"
    for photos; an explicit "exhaustive" or "sequential" is kept."""
    if matcher != "auto":
        return matcher
    return "sequential" if kind == "video" else "exhaustive"


@dataclass
class Plan:
    """What one `run` works on: the effective configuration, the input and its kind."""

    config: object          # pipeline.config.Config
    source: Path
    kind: str               # "photos", "video" or a posed-dataset format name

    @property
    def needs_sfm(self) -> bool:
        return self.kind in SFM_KINDS

    @property
    def image_stage(self) -> str:
        return "poses" if self.needs_sfm else "ingest"


def build_stages(plan: Plan) -> list[Stage]:
    from .evaluate import run_evaluate
    from .frame import run_frame
    from .ingest import ingest_photos, ingest_posed, ingest_video
    from .mesh import run_mesh
    from .poses import run_poses
    from .report import run_report
    from .train import run_train
    from .video import check_paths as check_video_paths
    from .video import run_video
    from .views import run_views

    cfg = plan.config
    check_video_paths(cfg.video.paths)  # before any stage runs, not after training
    img = plan.image_stage
    sfm = plan.needs_sfm   # photos or video: the poses stage runs structure from motion

    def ingest(ctx: StageContext) -> dict:
        p = ctx.params
        if plan.kind == "video":
            return ingest_video(ctx.source, ctx.out, p["video_fps"], p["max_side"], p["min_images"], ctx.log)
        if plan.kind == "photos":
            return ingest_photos(ctx.source, ctx.out, p["max_side"], p["min_images"], ctx.log)
        return ingest_posed(ctx.source, plan.kind, ctx.out, p["max_side"], p["min_images"], ctx.log)

    def poses(ctx: StageContext) -> dict:
        opts = SfmOptions(**{k: v for k, v in ctx.params.items() if k in SfmOptions.__dataclass_fields__})
        if cfg.poses.matcher == "auto":
            ctx.log(f"matcher: {opts.matcher} (poses.matcher auto: "
                    f"{'ordered video frames' if plan.kind == 'video' else 'unordered photos'})")
        return run_poses(ctx.inputs["ingest"], ctx.out, ctx.work, opts, ctx.log)

    def ingest_params(p: Plan) -> dict:
        params = dict(asdict(p.config.ingest), kind=p.kind)
        if p.kind != "video":
            for k in VIDEO_ONLY_INGEST_KEYS:
                params.pop(k)
        return params

    def poses_params(p: Plan) -> dict:
        params = dict(asdict(p.config.poses), seed=p.config.seed)
        params["matcher"] = resolve_matcher(params["matcher"], p.kind)
        return params

    def field_params(p) -> dict:
        return {"device": p.config.train.device, "max_side": p.config.train.max_side}

    stages = [
        # version 4: 16-bit grey photos scaled to 8 bit (not clipped); a posed dataset's damaged images left out
        Stage("ingest", 4, [], ingest_params, ingest,
              ["pillow"] + (["opencv-contrib-python-headless"] if plan.kind == "video" else []), hashes_source=True),
    ]
    if sfm:
        # version 3: observations.npy (which photo saw which sparse point)
        stages.append(Stage("poses", 3, ["ingest"], poses_params, poses, ["pycolmap"]))
    stages += [
        # version 3: passes observations.npy on
        Stage("frame", 3, [img], lambda p: asdict(p.config.frame),
              lambda ctx: run_frame(ctx.inputs[img], ctx.out, ctx.params, ctx.log)),
        Stage("views", 1, ["frame", img], lambda p: dict(asdict(p.config.views), seed=p.config.seed),
              lambda ctx: run_views(ctx.inputs["frame"], ctx.inputs[img], ctx.out, ctx.params, ctx.log),
              ["opencv-contrib-python-headless"]),
        # version 3: train.json says which limit (steps or time budget) ended the run
        Stage("train", 3, ["frame", "views", img],
              lambda p: {"model": asdict(p.config.model), "train": asdict(p.config.train), "seed": p.config.seed},
              lambda ctx: run_train(ctx.inputs["frame"], ctx.inputs["views"], ctx.inputs[img], ctx.out, ctx.work,
                                    ctx.params, ctx.log), ["torch"]),
        Stage("evaluate", 1, ["train", "frame", "views", img],
              lambda p: dict(asdict(p.config.evaluate), **field_params(p)),
              lambda ctx: run_evaluate(ctx.inputs["train"], ctx.inputs["frame"], ctx.inputs["views"], ctx.inputs[img],
                                       ctx.out, ctx.params, ctx.log), ["torch", "scikit-image"]),
        # version 3: the level chosen from the training views' depth (views: which views those are);
        # version 4: the interior filled, the level chosen against the median depth where the views see;
        # the decimator's version is part of the key only when it runs.
        # version 5: vertex colours from the training photos (the images are an input);
        # version 6: vertices refined from the photos (mesh.refine) and smoothed (mesh.smooth), colours
        # checked against held-out photos
        # version 7: the inside of shells with wide holes filled where no training view sees in
        Stage("mesh", 7, ["train", "frame", "views", img],
              lambda p: dict(asdict(p.config.mesh), device=p.config.train.device),
              lambda ctx: run_mesh(ctx.inputs["train"], ctx.inputs["frame"], ctx.inputs["views"], ctx.inputs[img],
                                   ctx.out, ctx.params, ctx.log),
              ["torch", "scikit-image", "trimesh"] + (["fast-simplification"] if cfg.mesh.max_faces else [])),
        # views: the training cameras the fly-through visits; ingest: a posed dataset's render path
        Stage("video", 2, ["train", "frame", "views", "ingest"],
              lambda p: dict(asdict(p.config.video), device=p.config.train.device,
                             max_side=p.config.video.max_side or p.config.train.max_side),
              lambda ctx: run_video(ctx.inputs["train"], ctx.inputs["frame"], ctx.inputs["views"], ctx.inputs["ingest"],
                                    ctx.out, ctx.params, ctx.log),
              ["torch", "imageio-ffmpeg"]),
    ]
    report_deps = ["ingest"] + (["poses"] if sfm else []) + ["frame", "views", "train", "evaluate", "mesh", "video"]
    # version 2: says which limit ended training; version 3: where the mesh's colours came from;
    # version 4: how many vertices the photos moved, and the mesh's held-out check
    stages.append(Stage("report", 4, report_deps, lambda p: asdict(p.config.report),
                        lambda ctx: run_report(ctx.inputs, ctx.out, ctx.params, ctx.log), ["matplotlib"]))
    return stages
