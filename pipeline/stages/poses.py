"""poses: structure from motion on the ingested photos (skipped for posed datasets)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..cache import TIMINGS
from ..handoffs import CamerasFile, Ingest, Poses
from ..sfm import PosesConfig, run_sfm
from .spec import Plan, StageSpec


@dataclass
class PosesStageConfig:
    """What structure from motion runs with: `pipeline.config.Config.poses` with its matcher resolved
    for the input kind, and the run's seed. from_auto (whether the matcher was "auto") only words
    the log, so it is not in the cache key."""

    options: PosesConfig
    seed: int
    from_auto: bool = False

    @classmethod
    def of(cls, plan: Plan) -> PosesStageConfig:
        poses = plan.config.poses
        return cls(poses.resolved(plan.kind), plan.config.seed, poses.matcher == "auto")

    def key(self) -> dict:
        return dict(asdict(self.options), seed=self.seed)


SPARSE_MODEL = "sparse/0"
"""The kept model as a COLMAP binary model (cameras.bin, images.bin, points3D.bin and COLMAP's rigs.bin,
frames.bin) of the undistorted pinhole images in images/: the layout COLMAP opens (`colmap gui`,
File > Import model, with images/ as the image folder) and other tools read."""
UNDISTORTED_MODEL = "undistorted/sparse"
"""Where `run_sfm` leaves the model of its undistorted images, inside its work folder."""


def write_colmap_model(model_dir: Path, names: list[str], dest: Path) -> None:
    """Write the COLMAP model at `model_dir` in binary to `dest`, keeping exactly the images `names`
    registered (an image `run_sfm` left out of its result is deregistered, with its observations)."""
    import pycolmap

    rec = pycolmap.Reconstruction(str(model_dir))
    registered = {rec.image(i).name: i for i in rec.reg_image_ids()}
    missing = sorted(set(names) - set(registered))
    if missing:
        raise RuntimeError(f"the undistorted model in {model_dir} lacks the registered images {missing}")
    for name, image_id in registered.items():
        if name not in names:
            rec.deregister_frame(rec.image(image_id).frame_id)
    dest.mkdir(parents=True)
    rec.write_binary(str(dest))


def run_poses(ingest_entry: Path, out: Path, work: Path, cfg: PosesStageConfig, log) -> dict:
    ingest = Ingest.load(ingest_entry)
    by_file = {Path(im["file"]).name: im["name"] for im in ingest.images}
    names = list(by_file)
    images_dir = out / "images"
    images_dir.mkdir()
    sources = {Path(im["file"]).name: im.get("source", im["file"]) for im in ingest.images}
    if cfg.from_auto:
        log(
            f"matcher: {cfg.options.matcher} (poses.matcher auto: "
            f"{'ordered video frames' if ingest.kind == 'video' else 'unordered photos'})"
        )
    result = run_sfm(
        ingest_entry / "images", names, work / "sfm", images_dir, cfg.options, log, labels=sources, seed=cfg.seed
    )
    write_colmap_model(work / "sfm" / UNDISTORTED_MODEL, result.names, out / SPARSE_MODEL)
    frame_names = [by_file[n] for n in result.names]
    CamerasFile(
        frame_names,
        result.cameras,
        [f"images/{n}" for n in result.names],
        format="photos",
        background="none",
        split=[""] * len(frame_names),
        posed=False,
    ).save(out)
    np.save(out / "points.npy", result.points.astype(np.float64))
    np.save(out / "point_colors.npy", result.point_colors.astype(np.uint8))
    np.save(out / "observations.npy", result.observations)
    attempts = [{k: v for k, v in a.items() if k != "seconds"} for a in result.attempts]
    timings = {"steps": result.timings, "attempts": {a["name"]: a.get("seconds") for a in result.attempts}}
    (out / TIMINGS).write_text(json.dumps(timings, indent=1, default=float))
    Poses(
        registered=len(result.names),
        total=len(names),
        rung=result.rung,
        unregistered={by_file[k]: v for k, v in result.unregistered.items()},
        mean_reprojection_error_px=result.mean_reprojection_error,
        attempts=attempts,
        warnings=result.warnings,
        options=cfg.key(),
        points=int(len(result.points)),
    ).save(out)
    for w in result.warnings:
        log(f"warning: {w}")
    log(
        f"registered {len(result.names)} of {len(names)} photos ({result.rung} mapping, "
        f"reprojection error {result.mean_reprojection_error:.2f} px, {len(result.points)} points)"
    )
    return {
        "registered": len(result.names),
        "total": len(names),
        "rung": result.rung,
        "mean_reprojection_error_px": result.mean_reprojection_error,
    }


SPEC = StageSpec(
    # version 4: the kept attempt's unconfirmed cameras re-localised or left out;
    # version 5: sparse/0, the COLMAP binary model
    "poses",
    5,
    lambda plan: ["ingest"],
    PosesStageConfig.of,
    lambda ctx, cfg: run_poses(ctx.inputs["ingest"], ctx.out, ctx.work, cfg, ctx.log),
    outputs=(
        CamerasFile.FILE,
        Poses.FILE,
        "images",
        SPARSE_MODEL,
        "points.npy",
        "point_colors.npy",
        "observations.npy",
        TIMINGS,
    ),
    libraries=lambda plan: ["pycolmap"],
    applies=lambda plan: plan.needs_sfm,
)
