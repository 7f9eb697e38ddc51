"""train: fit the radiance field to the training views; resumable from its checkpoint."""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rtrf.background import BACKGROUND_COLORS, CONTRACTED
from rtrf.fields import FIELD_KINDS, FieldConfig
from rtrf.model import save_model
from rtrf.trainer import DepthBank, RayBank, TrainConfig, Trainer, TrainingDiverged, previous_checkpoint

from ..config import TrainStageConfig
from ..errors import PipelineError
from ..handoffs import Scene, TrainSummary, Views
from .budget import CommandClock, later_work
from .spec import Plan, StageSpec, image_entry
from .train_ranks import train_on_ranks
from .train_setup import TrainSetup, setup_training

TIME_KEYS = ("time_cells_init", "time_cells_final", "time_smoothness_weight")
"""The `model` keys only the dynamic kinds read."""


@dataclass
class TrainParams:
    """What the train stage runs: the field (`Config.model`), the schedule and stage settings
    (`Config.train`) and the run's seed, which both the trainer's rays and the field's initial
    weights are drawn with."""

    model: FieldConfig
    train: TrainStageConfig
    seed: int
    plan: Plan | None = None  # for the command budget: its start, later stages and their settings

    @classmethod
    def of(cls, plan: Plan) -> TrainParams:
        return cls(plan.config.model, plan.config.train, plan.config.seed, plan)

    def key(self) -> dict:
        # "train" holds the settings as the trainer runs them, its seed included; a static field's
        # key leaves out the time keys it never reads, and one process leaves out nproc, so such runs
        # keep the keys they had
        model = asdict(self.model)
        if not FIELD_KINDS[self.model.kind].dynamic:
            model = {k: v for k, v in model.items() if k not in TIME_KEYS}
        train = asdict(self.train)
        nproc = train.pop("nproc")
        key = {"model": model, "train": dict(train, seed=self.seed), "seed": self.seed}
        return key if nproc == 1 else dict(key, nproc=nproc)


def left_out(field_cfg: FieldConfig, su: TrainSetup) -> list[str]:
    """What this scene's model does without, and why (the plan's reasons are in `su`)."""
    scene, train_cfg, depth = su.scene, su.train_cfg, su.depth
    out = []
    if train_cfg.depth_weight <= 0:
        out.append("depth loss: off (train.depth_weight is 0)")
    elif depth is None:
        out.append("depth loss: none, the input has no sparse points of structure from motion in the box")
    if field_cfg.curriculum_start == field_cfg.curriculum_end:
        out.append(f"channel curriculum: {su.curriculum_why}")
    if su.density_why is not None and not field_cfg.mlp_density:
        out.append(f"the mixing MLP's density: {su.density_why}")
    if train_cfg.distortion_weight <= 0:
        out.append(f"distortion loss: {su.distortion_why}")
    kind, why = su.background, su.background_why
    if kind in BACKGROUND_COLORS:
        out.append(f"background model: none, {why}")
    elif kind != CONTRACTED:
        out.append(f"space outside the box: not modelled, {why}")
    if scene.times is None:
        out.append("time axes: none, the scene is static")
    elif not FIELD_KINDS[field_cfg.kind].dynamic:
        out.append(
            f"time axes: none, the {field_cfg.kind!r} field is static, so the times of the views are "
            f"ignored (the dynamic default is the rtrf-dynamic preset)"
        )
    if not field_cfg.use_planes:
        out.append("plane features: off (coordinate MLP only)")
    return out


def kept_for_time(field_cfg: FieldConfig, times: np.ndarray) -> str:
    """What a dynamic field keeps of time, and why: its time axis against the training times."""
    n = len(np.unique(times))
    why = (
        "fewer than the training times, so the planes cannot fit each frame alone"
        if field_cfg.time_cells_final < n
        else "not fewer than the training times: the time planes can fit each frame alone"
    )
    return (
        f"time axes: HexPlane's space-time planes over {n} training time(s), {field_cfg.time_cells_init} -> "
        f"{field_cfg.time_cells_final} time vertices ({why}), time smoothness x{field_cfg.time_smoothness_weight:g}"
    )


def kept(field_cfg: FieldConfig, su: TrainSetup) -> list[str]:
    """What this scene's model keeps that another scene's would leave out, and why."""
    out = [f"space outside the box: {su.background_why}"] if su.background == CONTRACTED else []
    if field_cfg.curriculum_start != field_cfg.curriculum_end:
        out.append(f"channel curriculum: {su.curriculum_why}")
    if su.density_why is not None and field_cfg.mlp_density:
        out.append(f"the mixing MLP's density: {su.density_why}")
    if su.train_cfg.distortion_weight > 0:
        out.append(f"distortion loss: {su.distortion_why}")
    if su.train_times is not None:
        out.append(kept_for_time(field_cfg, su.train_times))
    return out


def _budget_text(train_cfg: TrainConfig) -> str:
    """ "5000 steps or 1080 s of training, whichever comes first", or the one limit that is set."""
    limits = ([f"{train_cfg.iters} steps"] if train_cfg.iters > 0 else []) + (
        [f"{train_cfg.time_budget_s:.0f} s of training"] if train_cfg.time_budget_s > 0 else []
    )
    return " or ".join(limits) + (", whichever comes first" if len(limits) == 2 else "")


def depth_weight_text(train_cfg: TrainConfig) -> str:
    """The depth loss's weight over the run (`rtrf.schedule.faded`): "weight W throughout" where the two
    keys are equal, else "weight W0 falling to W1 by the end"."""
    start, end = train_cfg.depth_weight, train_cfg.depth_weight_final
    return f"weight {start:g} throughout" if start == end else f"weight {start:g} falling to {end:g} by the end"


def _log_losses(
    trainer: Trainer, depth: DepthBank | None, train_cfg: TrainConfig, random_over: str | None, log
) -> None:
    """The depth loss's rays, and the random training background (`random_over`: the evaluation's one)."""
    if trainer.depth is not None:
        log(
            f"depth loss: {len(depth.depth):,} rays through the sparse points the training views observed, "
            f"{depth_weight_text(train_cfg)}"
        )
    if random_over is not None:
        log(f"training background: a random colour per ray (masked images; evaluation over {random_over})")


def _log_setup(su: TrainSetup, field_cfg: FieldConfig, n_params: int, trainer: Trainer, log) -> None:
    """The views, budget, model size and device; what the run leaves out and keeps; its losses."""
    cams, train_cfg = su.train_cams, su.train_cfg
    log(
        f"{len(su.images)} views at {int(cams.width[0])}x{int(cams.height[0])}, {_budget_text(train_cfg)}, "
        f"{n_params:,} parameters, background {su.background}, device {su.device}"
    )
    for line in left_out(field_cfg, su):
        log(f"left out: {line}")
    for line in kept(field_cfg, su):
        log(f"kept: {line}")
    _log_losses(trainer, su.depth, train_cfg, su.background if su.random_bg else None, log)


def _train_with_bar(
    trainer: Trainer, frame_entry: Path, views_entry: Path, image_dir: Path, params: TrainParams, log
) -> None:
    """Train to the end of the schedule under a progress bar; divergence becomes a PipelineError."""
    bar, progress = progress_bar(trainer)
    try:
        train_on_ranks(trainer, frame_entry, views_entry, image_dir, params, log, progress)
    except TrainingDiverged as e:
        raise PipelineError(
            f"training diverged: {e}", "lower train.lr_grid / train.lr_net, or check the poses"
        ) from None
    finally:
        bar.close()


def _summary(
    trainer: Trainer, su: TrainSetup, field_cfg: FieldConfig, records: list[dict], n_params: int, t0: float
) -> TrainSummary:
    """train.json of a finished run: its limits, speed and last errors from the log `records`,
    what it left out and kept; `t0`: when this run's training began (time.time())."""
    train_cfg, background = su.train_cfg, su.background
    steps = [r for r in records if "loss" in r]
    last = steps[-1] if steps else {}
    heldout = [r for r in steps if r.get("heldout_psnr") is not None]
    return TrainSummary(
        steps=trainer.step,
        train_seconds=round(trainer.elapsed, 2),
        stopped_by=trainer.stopped_by(),
        step_limit=train_cfg.iters,
        time_budget_s=round(trainer.clock_s, 1) if math.isfinite(trainer.clock_s) else 0.0,
        stage_seconds_this_run=round(time.time() - t0, 2),
        parameters=n_params,
        final_train_psnr=last.get("psnr"),
        final_heldout_psnr=heldout[-1]["heldout_psnr"] if heldout else None,
        rays_per_s=float(np.mean([r["rays_per_s"] for r in steps])) if steps else None,
        samples_per_ray=float(np.mean([r["samples_per_ray"] for r in steps])) if steps else None,
        skipped_steps=trainer.skipped,
        background=background,
        training_background="random per ray" if su.random_bg else background,
        device=str(su.device),
        resolution=su.model.resolution,
        left_out=left_out(field_cfg, su),
        image_size=[int(su.train_cams.width[0]), int(su.train_cams.height[0])],
        kept=kept(field_cfg, su) or None,
    )


def run_train(
    frame_entry: Path, views_entry: Path, image_dir: Path, out: Path, work: Path, params: TrainParams, log
) -> dict:
    """Train the field on the training views, resuming from work/'s checkpoint; write model.pt,
    train_log.jsonl and train.json to `out`."""
    su = setup_training(frame_entry, views_entry, image_dir, params)
    log_path = work / "train_log.jsonl"
    ckpt = work / "checkpoint.pt"

    def append(rec: dict) -> None:
        with open(log_path, "a") as f:
            f.write(json.dumps(rec) + "\n")

    trainer = Trainer(
        su.model,
        su.train_cfg,
        RayBank.from_images(su.train_cams, su.images, su.train_times),
        su.eval_set,
        ckpt,
        append,
        su.device,
        su.depth,
        eval_times=su.eval_times,
    )
    resume(trainer, ckpt, log_path, append, log)
    trainer.clock = command_clock(params, trainer, su.scene, views_entry, image_dir, log)
    n_params = sum(p.numel() for p in su.model.parameters())
    _log_setup(su, su.model.field.config, n_params, trainer, log)
    t0 = time.time()
    _train_with_bar(trainer, frame_entry, views_entry, image_dir, params, log)
    t_refine = time.perf_counter()
    refined = su.model.refine_occupancy(su.train_cfg.occupancy_threshold)
    log(f"occupancy grid {refined} in {time.perf_counter() - t_refine:.1f} s")
    save_model(out / "model.pt", su.model, {"step": trainer.step, "elapsed_s": trainer.elapsed})
    records = read_log(log_path, log)
    (out / "train_log.jsonl").write_text("".join(json.dumps(rec) + "\n" for rec in records))
    summary = _summary(trainer, su, su.model.field.config, records, n_params, t0)
    summary.save(out)
    log(
        f"{trainer.step} steps in {trainer.elapsed:.0f} s (ended by the {summary.limit_text()}), train PSNR {summary.final_train_psnr or float('nan'):.2f} dB"
        + (
            f", held-out PSNR {summary.final_heldout_psnr:.2f} dB (log subset)"
            if summary.final_heldout_psnr is not None
            else ""
        )
    )
    return {
        k: getattr(summary, k)
        for k in ("steps", "train_seconds", "final_train_psnr", "final_heldout_psnr", "parameters")
    }


def command_clock(params: TrainParams, trainer: Trainer, scene: Scene, views_entry: Path, image_dir: Path, log):
    """The trainer's `clock` that keeps the whole command within train.command_budget_s
    (`budget.CommandClock`), or None where there is no such target: it is 0, the run has no start
    time, or training runs on several processes (each would measure its own rates and the ranks'
    schedules would part)."""
    plan, target = params.plan, params.train.command_budget_s
    if target <= 0 or plan is None or plan.started is None:
        return None
    if params.train.nproc > 1:
        log("command budget: not applied on several training processes (train.nproc > 1)")
        return None
    views, dynamic = Views.load(views_entry), trainer.model.field.dynamic
    work = later_work(plan.config, plan.produces, scene, scene.camera_set(), views, image_dir, dynamic)
    log(
        f"command budget {target:.0f} s: training ends in time for "
        + (", ".join(f"{name} ({w.rays / 1e6:.1f}M rays)" for name, w in work.items()) or "the stages after it")
    )
    return CommandClock(plan.started + target, target, work, trainer.model, trainer.rays)


def resume(trainer: Trainer, ckpt: Path, log_path: Path, append, log) -> None:
    """Resume `trainer` from its checkpoint (or the one before it) and cut the log back to the
    checkpoint's step, marking the resume; with no usable checkpoint, start over (and say why
    when there was one)."""
    if trainer.load_checkpoint(ckpt, report=lambda line: log(f"checkpoint {line}: not used")):
        log(f"resumed from checkpoint at step {trainer.step}")
        # drop what the killed run logged after its last checkpoint
        kept = [rec for rec in read_log(log_path, log) if rec["step"] <= trainer.step]
        log_path.write_text("".join(json.dumps(rec) + "\n" for rec in kept))
        append({"step": trainer.step, "wall_s": round(trainer.elapsed, 3), "event": f"resumed at step {trainer.step}"})
        return
    if ckpt.exists() or previous_checkpoint(ckpt).exists():
        log("no usable checkpoint: training starts over from step 0")
    log_path.unlink(missing_ok=True)


def progress_bar(trainer: Trainer):
    """(a tqdm bar, the Trainer's progress_bar callback updating it): steps under a step limit,
    thousandths of the schedule under a time budget."""
    cfg = trainer.cfg
    by_steps = cfg.time_budget_s <= 0
    total = cfg.iters if by_steps else 1000
    bar = tqdm(
        total=total,
        initial=int(trainer.progress() * total),
        desc="train",
        unit="step" if by_steps else "‰",
        dynamic_ncols=True,
        mininterval=1.0,
    )

    def progress(tr: Trainer, rec: dict) -> None:
        bar.n = int(tr.progress() * total)
        post = {
            "loss": f"{rec['loss']:.4f}" if rec["loss"] else "-",
            "psnr": f"{rec['psnr']:.2f}" if rec["psnr"] else "-",
            "rays/s": f"{rec['rays_per_s']:.0f}",
        }
        if rec.get("heldout_psnr"):
            post["heldout"] = f"{rec['heldout_psnr']:.2f}"
        bar.set_postfix(post)
        bar.refresh()

    return bar, progress


def read_log(path: Path, log) -> list[dict]:
    """The records of a training log (one JSON object per line, each with "step"), [] when there is
    none. A line that does not parse (the last one cut short by a full disk or a power cut) is
    dropped and `log` says which; a damaged log never stops a resume."""
    if not path.exists():
        return []
    records, bad = [], []
    lines = path.read_bytes().decode("utf-8", errors="replace").splitlines()
    for k, line in enumerate(lines, 1):
        try:
            rec = json.loads(line)
        except ValueError:
            rec = None
        if isinstance(rec, dict) and isinstance(rec.get("step"), int):
            records.append(rec)
        elif line.strip():
            bad.append(k)
    if bad:
        where = "its last line" if bad == [len(lines)] else f"line(s) {', '.join(map(str, bad[:10]))}"
        log(f"{path.name}: {where} of {len(lines)} cut short or damaged (a full disk or power cut?): dropped")
    return records


SPEC = StageSpec(
    # version 3: train.json says which limit (steps or time budget) ended the run
    "train",
    3,
    lambda plan: ["frame", "views", plan.image_stage],
    TrainParams.of,
    lambda ctx, cfg: run_train(
        ctx.inputs["frame"], ctx.inputs["views"], image_entry(ctx.inputs), ctx.out, ctx.work, cfg, ctx.log
    ),
    outputs=("model.pt", TrainSummary.FILE, "train_log.jsonl"),
    libraries=lambda plan: ["torch"],
)
