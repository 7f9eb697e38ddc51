"""Training loop for a SceneModel on a bank of rays: schedules, NaN guard, log, resumable checkpoints."""

from __future__ import annotations

import copy
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from .banks import DEPTH_EPS, DepthBank, RayBank, depth_loss  # noqa: F401 - re-exported
from .cameras import Cameras
from .encoding import log_spaced_resolutions, resolution_for_voxels
from .model import SceneModel, torch_bytes
from .render import ray_weights
from .sampling import Sampler
from .schedule import EventSchedule, decayed_lr, faded

CHECKPOINT_FORMAT = "rtrf-train-checkpoint-v1"
MIN_OCCUPIED_FRACTION = 1e-3
"""An occupancy update that would leave fewer of the box's cells than this fraction occupied is not
applied."""


@dataclass
class TrainSchedule:
    """Optimisation schedule. Every point in time is a fraction of training progress (0..1)."""

    iters: int = 15000  # step limit (0 = none)
    time_budget_s: float = 1080.0  # limit on the training clock, seconds (0 = none). Training ends
    # at whichever limit it reaches first, and the schedule follows
    # the one further along. On 2 CPU cores every scene stops at the
    # clock, lego's 8 views after about 11000 steps; a GPU reaches the
    # step limit (BENCHMARKS.md, "The field that wins")
    batch_rays: int = 2048
    lr_grid: float = 0.02  # planes and lines
    lr_net: float = 1e-3  # MLPs and background
    lr_final_factor: float = 0.1  # exponential decay to this over a run
    lr_reset_on_upsample: bool = True  # the decay restarts at each grid upsample
    voxels_init: int = 32**3  # grid size at the start
    voxels_final: int = 128**3  # ... and after the last upsample
    upsample_at: list[float] = field(default_factory=lambda: [0.12, 0.17, 0.23, 0.3, 0.37, 0.43, 0.5])
    occupancy_at: list[float] = field(default_factory=lambda: [0.05, 0.1, 0.2, 0.3, 0.45, 0.6, 0.75, 0.9])
    # through the whole run, so that the grid follows the field as its fog clears
    occupancy_resolution: int = 96  # cells along the longest box side (64: a fifth more samples, BENCHMARKS.md)
    occupancy_threshold: float = 1e-2  # alpha of one sample step below which a cell is empty (nerfacc's
    # default; 1e-3 kept the fox's fog: BENCHMARKS.md, seventeenth session)
    step_ratio: float = 0.5  # sample spacing / grid cell size
    max_samples: int = 160  # cap on samples across the box diagonal (sets the finest step)
    outer_samples: int = 32  # contracted fields only: samples of a ray behind the box, even in 1/distance
    termination: float = 1e-2  # a sample behind which less than this transmittance is left (a no-gradient
    # pass finds it) gets no gradient pass; 0 = every sample (nerfacc's 1e-4 kept a fifth more on the fox)
    tv_weight: float = 9e-4  # quadratic smoothness on planes and lines
    l1_weight: float = 8e-5  # L1 on planes and lines ...
    l1_weight_late: float = 4e-5  # ... after the first occupancy update
    log_every: int = 50
    eval_every: int = 500  # held-out PSNR on a small fixed subset
    checkpoint_every: int = 250
    max_bad_steps: int = 20  # consecutive non-finite steps before giving up
    depth_weight: float = 3e-2  # the depth loss's weight at the start, on rays through the sparse points of
    # structure from motion (photos only; 0 = off), falling geometrically (`faded`) to ...
    depth_weight_final: float = 1e-4  # ... this at the end (BENCHMARKS.md, twenty-seventh session)
    depth_rays: int = 256  # such rays per step
    depth_sigma: float = 0.01  # std of the loss's Gaussian about each point, fraction of the box diagonal
    distortion_weight: float = 0.05  # mip-NeRF 360's distortion loss on the colour rays, distances
    # in box diagonals (0 = off); the pipeline leaves it out for masked images trained over random
    # colours (pipeline.stages.needs.distortion_for). At 5 minutes against 0.01: the fox +1.25 dB
    # with 30 % fewer samples per ray, the demo +0.16, lego -0.19 (BENCHMARKS.md, nineteenth session)
    precision: str = "float32"  # float32 | bf16: the network's matmuls under bfloat16 autocast
    # (grid lookups, compositing and the loss stay float32)


@dataclass
class TrainConfig(TrainSchedule):
    """The schedule and the random seed of the rays drawn each step: what `Trainer` runs."""

    seed: int = 0


class TrainingDiverged(RuntimeError):
    """Raised after `max_bad_steps` consecutive non-finite steps."""


def previous_checkpoint(path: Path) -> Path:
    """Where `Trainer.save_checkpoint(path)` keeps the checkpoint it replaced: NAME.prev.pt."""
    path = Path(path)
    return path.with_name(f"{path.stem}.prev{path.suffix}")


CHECKPOINT_KEYS = {"model_args", "model", "optimizer", "state", "generator", "torch_rng"}
STATE_KEYS = {"step", "elapsed", "lr_since", "lr_mult", "skipped", "l1_weight", "upsample_next", "occupancy_next"}


def read_checkpoint(path: Path) -> tuple[dict | None, str]:
    """(the checkpoint's contents, "") when `path` holds a whole training checkpoint, else (None,
    what is wrong; "" for a missing file)."""
    path = Path(path)
    if not path.exists():
        return None, ""
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - truncated or foreign file: its reason is reported, never raised
        return None, f"unreadable ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else 'no detail'})"
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT or not CHECKPOINT_KEYS <= set(data):
        return None, f"not a training checkpoint ({CHECKPOINT_FORMAT})"
    if not isinstance(data["state"], dict) or not STATE_KEYS <= set(data["state"]):
        return None, "incomplete training state"
    return data, ""


def mse_to_psnr(mse: float) -> float:
    return -10.0 * math.log10(max(mse, 1e-10))


class Trainer:
    """Trains a SceneModel; every `checkpoint_every` steps it writes a checkpoint it can resume from.

    eval_set: a few (cameras, images) at low resolution for the held-out PSNR in the log.
    eval_times: (len(images),) field times in [-1, 1] each eval view renders at (dynamic), or None.
    depth: rays through the sparse points for the depth loss (`TrainConfig.depth_weight`), or None.
    log_fn: receives each log record (a dict) — the caller appends it as a JSON line.
    clock: None, or called at each occupancy update's point (applied or skipped) to return (the
    training clock's new limit in seconds, why): `set_clock`; the pipeline's keeps a command on time.
    """

    def __init__(
        self,
        model: SceneModel,
        config: TrainConfig,
        rays: RayBank,
        eval_set: tuple[Cameras, list[np.ndarray]] | None = None,
        checkpoint_path: Path | None = None,
        log_fn: Callable[[dict], None] | None = None,
        device: torch.device | str = "cpu",
        depth: DepthBank | None = None,
        eval_times: np.ndarray | None = None,
        clock: Callable[[Trainer], tuple[float, str]] | None = None,
    ) -> None:
        dynamic = model.field.dynamic
        if dynamic != (rays.times is not None):
            raise ValueError(
                f"the {model.field.config.kind!r} field is {'dynamic' if dynamic else 'static'}: "
                f"its training rays {'need' if dynamic else 'must not carry'} times"
            )
        if dynamic and eval_set and (eval_times is None or len(eval_times) != len(eval_set[1])):
            raise ValueError("a dynamic field's held-out views need one time each (eval_times)")
        if dynamic and depth is not None and config.depth_weight > 0:
            raise ValueError("the depth loss takes rays without times: it is for static photo captures")
        self.model = model.to(device)
        self.cfg = config
        self.rays = rays.to(device)
        self.depth = depth.to(device) if depth is not None and config.depth_weight > 0 else None
        self.diagonal = float(torch.linalg.norm(model.aabb[1] - model.aabb[0]))  # world units
        self.depth_sigma = config.depth_sigma * self.diagonal
        self.eval_set = eval_set
        self.eval_times = None if eval_times is None else [float(t) for t in eval_times]
        self.checkpoint_path = checkpoint_path
        self.log_fn = log_fn or (lambda rec: None)
        self.device = torch.device(device)
        self.generator = torch.Generator().manual_seed(config.seed)
        self.voxel_steps = log_spaced_resolutions(config.voxels_init, config.voxels_final, len(config.upsample_at))
        self.upsamples = EventSchedule(list(config.upsample_at))
        self.occupancy_updates = EventSchedule(list(config.occupancy_at))
        self.clock = clock
        self.clock_s = config.time_budget_s or math.inf  # the clock's limit (0: none)
        self.clock_from = (0.0, 0.0)  # (progress, elapsed) where the clock's limit was last set
        self.step = 0
        self.elapsed = 0.0  # training seconds (the clock of a time budget)
        self.eval_seconds = 0.0  # on the log's held-out PSNR and the clock's probes, not in `elapsed`
        self.lr_since = 0.0
        self.lr_mult = 1.0
        self.skipped = 0
        self.bad_in_a_row = 0
        self.l1_weight = config.l1_weight
        self.shard = None  # distributed hook: an rtrf.distributed.Shard (set by its caller), or None
        self.optimizer = self._make_optimizer()
        self._good = None

    # -- schedule ------------------------------------------------------------------------
    def progress(self) -> float:
        """Training progress in [0, 1]: the larger of step / iters and the clock's progress, which
        runs linearly from `clock_from` to 1 at `clock_s` seconds (of the limits that are set)."""
        by_steps = self.step / self.cfg.iters if self.cfg.iters > 0 else 0.0
        p0, e0 = self.clock_from
        by_clock = p0 + (1 - p0) * (self.elapsed - e0) / (self.clock_s - e0) if self.clock_s > e0 else 1.0
        return min(1.0, max(by_steps, by_clock))

    def set_clock(self, seconds: float) -> None:
        """End training at `seconds` of the training clock (at most `time_budget_s` where set). The
        schedule goes on from where it is, so nothing fires twice or is skipped: from here on
        progress runs linearly to 1 at the new limit."""
        self.clock_from = (self.progress(), self.elapsed)
        self.clock_s = min(seconds, self.cfg.time_budget_s or math.inf)

    def stopped_by(self) -> str:
        """Which limit ended (or ends) the run: "steps" or "time budget"."""
        return "steps" if self.cfg.iters > 0 and self.step >= self.cfg.iters else "time budget"

    def _reclock(self) -> list[str]:
        """Ask `clock` for the training clock's limit and set it; the log line saying so and why."""
        seconds, why = self.clock(self)
        before = f"{self.clock_s:.0f}"  # "inf" for a run the steps alone limited
        self.set_clock(seconds)
        was = "" if f"{self.clock_s:.0f}" == before else f" (was {before})"
        return [f"training clock {self.clock_s:.0f} s{was}: {why}"]

    def done(self) -> bool:
        return self.progress() >= 1.0

    def _make_optimizer(self) -> torch.optim.Optimizer:
        grid = self.model.field.grid_parameters()
        grid_ids = {id(p) for p in grid}
        net = [p for p in self.model.parameters() if id(p) not in grid_ids]
        groups = [{"params": net, "lr": self.cfg.lr_net, "base_lr": self.cfg.lr_net}]
        if grid:
            groups.append({"params": grid, "lr": self.cfg.lr_grid, "base_lr": self.cfg.lr_grid})
        if self.shard is not None:  # distributed hook: the DDP wrapper follows the parameters
            self.shard.wrap(self.model)
        return torch.optim.Adam(groups, betas=(0.9, 0.99))

    def _set_lr(self, progress: float) -> None:
        for g in self.optimizer.param_groups:
            g["lr"] = decayed_lr(g["base_lr"], progress, self.lr_since, self.cfg.lr_final_factor) * self.lr_mult

    def _apply_events(self, progress: float) -> list[str]:
        events = []
        updates = self.occupancy_updates.due(progress)
        for k in updates:
            previous = self.model.occupancy.occupied.clone()
            update = (
                self.model.occupancy.update if self.shard is None else self.shard.occupancy_update(self.model.occupancy)
            )
            frac = update(
                self.model.field.occupancy_density,
                self.model.step,
                self.cfg.occupancy_threshold,
                generator=self.generator,
            )  # distributed hook above: a shard's update is rank 0's, broadcast
            in_box = self.model.occupancy.box_fraction()
            if in_box < MIN_OCCUPIED_FRACTION:
                # A field that has not grown any density in the box yet would leave nothing there to sample.
                self.model.occupancy.occupied = previous
                events.append(
                    f"occupancy update {k + 1} skipped: only {in_box:.2%} of the box's cells above the threshold"
                )
                continue
            self.l1_weight = self.cfg.l1_weight_late
            where = f" ({in_box:.1%} of the box's)" if self.model.occupancy.contracted else ""
            events.append(f"occupancy update {k + 1}: {frac:.1%} of cells occupied{where}")
        if updates and self.clock is not None:
            t1 = time.perf_counter()  # off the training clock, as the log's held-out PSNR
            events += self._reclock()
            self.eval_seconds += time.perf_counter() - t1
        for k in self.upsamples.due(progress):
            if self.model.field.grid is None:
                continue
            size = (self.model.aabb[1] - self.model.aabb[0]).tolist()
            spatial = resolution_for_voxels(self.voxel_steps[k], size)
            res = self.model.field.grid_resolution(spatial, (k + 1) / len(self.voxel_steps))
            self.model.set_resolution(res)
            self.optimizer = self._make_optimizer()
            if self.cfg.lr_reset_on_upsample:
                self.lr_since = progress
            events.append(f"grid upsampled to {res}")
        return events

    # -- one step --------------------------------------------------------------------------
    def _loss(self, progress: float) -> tuple[torch.Tensor, float, int]:
        n = self.rays.rgb.shape[0]
        idx = torch.randint(0, n, (self.cfg.batch_rays,), generator=self.generator).to(self.device)
        target, bg = self.rays.rgb[idx], None
        if self.rays.alpha is not None:
            bg = torch.rand(idx.shape[0], 3, generator=self.generator).to(self.device)
            a = self.rays.alpha[idx, None]
            target = target + bg * (1 - a)
        sampler, render = self._training_sampler(), self.model.render
        if self.shard is not None:  # distributed hook: this rank's slice, rendered through the DDP wrapper
            idx, target, bg, sampler = self.shard.local(idx, target, bg, sampler)
            render = self.shard.forward
        with self._autocast():
            out = render(
                self.rays.batch(idx), sampler, progress, background_rgb=bg, distortion=self.cfg.distortion_weight > 0
            )
        mse = torch.mean((out.rgb - target) ** 2)
        loss = mse
        field = self.model.field
        if self.cfg.tv_weight > 0 and (smoothness := field.smoothness()) is not None:
            loss = loss + self.cfg.tv_weight * smoothness
        if self.l1_weight > 0 and (l1 := field.l1_penalty()) is not None:
            loss = loss + self.l1_weight * l1
        if self.depth is not None:
            loss = loss + self._depth_term(progress)
        if out.distortion is not None:
            loss = loss + self.cfg.distortion_weight * out.distortion.mean() / self.diagonal
        return loss, float(mse.detach()), out.n_samples

    def _training_sampler(self) -> Sampler:
        """The model's sampler with this step's jitter and the early termination of training."""
        return replace(self.model.sampler.jittered(self.generator), termination=self.cfg.termination)

    def _autocast(self):
        """bfloat16 autocast around the network with `precision` bf16, a no-op with float32."""
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.cfg.precision == "bf16")

    def _depth_term(self, progress: float) -> torch.Tensor:
        """The depth loss at this progress's weight (`faded` from depth_weight to depth_weight_final)."""
        b = self.depth
        j = torch.randint(0, b.depth.shape[0], (self.cfg.depth_rays,), generator=self.generator).to(self.device)
        with self._autocast():
            w, t, delta = ray_weights(self.model.field, b.batch(j), self._training_sampler(), progress)
        weight = faded(self.cfg.depth_weight, self.cfg.depth_weight_final, progress)
        return weight * depth_loss(w, t, delta, b.depth[j], self.depth_sigma)

    def _finite_grads(self) -> bool:
        grads = [p.grad for p in self.model.parameters() if p.grad is not None]
        return all(bool(torch.isfinite(g).all()) for g in grads)

    def _snapshot(self) -> None:
        self._good = (
            copy.deepcopy(self.model.state_dict()),
            copy.deepcopy(self.optimizer.state_dict()),
            list(self.model.resolution),
        )

    def _restore(self) -> None:
        if self._good is None:
            return
        state, opt, res = self._good
        if res != self.model.resolution:
            self.model.set_resolution(res)
            self.optimizer = self._make_optimizer()
        self.model.load_state_dict(state)
        self.optimizer.load_state_dict(opt)

    # -- evaluation on the small held-out subset ----------------------------------------------
    @torch.no_grad()
    def heldout_psnr(self) -> float | None:
        if not self.eval_set:
            return None
        cams, images = self.eval_set
        vals = []
        for i, img in enumerate(images):
            rgb = self.model.render_camera(cams, i, time=None if self.eval_times is None else self.eval_times[i])["rgb"]
            vals.append(mse_to_psnr(float(np.mean((rgb - img[..., :3]) ** 2))))
        return float(np.mean(vals))

    # -- the loop ------------------------------------------------------------------------------
    def train(self, progress_bar=None) -> SceneModel:
        """Run until progress reaches 1, resuming from the checkpoint when one exists."""
        cfg = self.cfg
        window_rays, window_samples, window_time, window_mse = 0, 0, 0.0, []
        self._snapshot()
        while not self.done():
            t0 = time.perf_counter()
            p = self.progress()
            events = self._apply_events(p)
            if events:
                self._snapshot()  # a restore must not undo an upsample or occupancy update
            self._set_lr(p)
            loss, mse, n_samples = self._loss(p)
            self.optimizer.zero_grad(set_to_none=True)
            ok = math.isfinite(float(loss.detach()))
            ok = ok if self.shard is None else self.shard.all_agree(ok)  # distributed hook: one rank skips, all skip
            if ok and loss.requires_grad:  # a batch whose rays all miss has nothing to learn
                loss.backward()
                ok = self._finite_grads()
            if ok:
                self.optimizer.step()
                self.bad_in_a_row = 0
                window_mse.append(mse)
            else:
                self.skipped += 1
                self.bad_in_a_row += 1
                self.lr_mult *= 0.5
                self._restore()
                events.append(f"non-finite loss or gradient: step skipped, state restored, lr x{self.lr_mult:g}")
                if self.bad_in_a_row >= cfg.max_bad_steps:
                    raise TrainingDiverged(f"{self.bad_in_a_row} consecutive non-finite steps at step {self.step}")
            self.step += 1
            dt = time.perf_counter() - t0
            self.elapsed += dt
            window_rays += cfg.batch_rays
            window_samples += n_samples
            window_time += dt
            for e in events:
                self.log_fn({"step": self.step, "wall_s": round(self.elapsed, 3), "event": e})
            last = self.done()
            if self.step % cfg.log_every == 0 or last:
                rec = {
                    "step": self.step,
                    "wall_s": round(self.elapsed, 3),
                    "progress": round(self.progress(), 4),
                    "loss": float(loss.detach()) if ok else None,
                    "psnr": mse_to_psnr(float(np.mean(window_mse))) if window_mse else None,
                    "rays_per_s": round(window_rays / max(window_time, 1e-9), 1),
                    "samples_per_ray": round(window_samples / max(window_rays, 1), 2),
                    "skipped": self.skipped,
                    "lr_net": self.optimizer.param_groups[0]["lr"],
                }
                if self.step % cfg.eval_every == 0 or last:
                    # Off the training clock: the budget and wall_s are training time only.
                    t1 = time.perf_counter()
                    rec["heldout_psnr"] = self.heldout_psnr()
                    self.eval_seconds += time.perf_counter() - t1
                    rec["eval_s"] = round(self.eval_seconds, 3)
                self.log_fn(rec)
                if progress_bar is not None:
                    progress_bar(self, rec)
                window_rays, window_samples, window_time, window_mse = 0, 0, 0.0, []
                if ok:
                    self._snapshot()
            if self.checkpoint_path is not None and (self.step % cfg.checkpoint_every == 0) and not last:
                self.save_checkpoint(self.checkpoint_path)
        return self.model

    # -- checkpoints ----------------------------------------------------------------------------
    def state(self) -> dict:
        return {
            "step": self.step,
            "elapsed": self.elapsed,
            "eval_seconds": self.eval_seconds,
            "lr_since": self.lr_since,
            "lr_mult": self.lr_mult,
            "skipped": self.skipped,
            "l1_weight": self.l1_weight,
            "upsample_next": self.upsamples.next_index,
            "occupancy_next": self.occupancy_updates.next_index,
            "clock_s": self.clock_s,
            "clock_from": list(self.clock_from),
        }

    def save_checkpoint(self, path: Path) -> None:
        """Model arguments + state_dict, optimiser, schedule position and RNG states. Atomic and
        durable: written to a temporary file, flushed to the disk, then renamed over `path`; the
        checkpoint it replaces is kept as `previous_checkpoint(path)`, for a resume should the
        new one be damaged (a power cut before the disk wrote it)."""
        path = Path(path)
        tmp = path.with_suffix(".tmp")
        try:
            with open(tmp, "wb") as f:
                f.write(
                    torch_bytes(
                        {
                            "format": CHECKPOINT_FORMAT,
                            "model_args": self.model.constructor_args(),
                            "model": self.model.state_dict(),
                            "optimizer": self.optimizer.state_dict(),
                            "state": self.state(),
                            "train_config": asdict(self.cfg),
                            "generator": self.generator.get_state(),
                            "torch_rng": torch.get_rng_state(),
                        }
                    )
                )
                f.flush()
                os.fsync(f.fileno())
        except BaseException:
            tmp.unlink(missing_ok=True)  # a full disk leaves no half-written file behind
            raise
        if path.exists():
            os.replace(path, previous_checkpoint(path))
        os.replace(tmp, path)

    def load_checkpoint(self, path: Path, report: Callable[[str], None] | None = None) -> bool:
        """Resume from `path`, or, when that file is unusable, from `previous_checkpoint(path)`;
        False (and nothing changed) when neither is usable. `report` gets one line per file that
        exists but could not be used, saying why."""
        path = Path(path)
        for candidate in (path, previous_checkpoint(path)):
            data, problem = read_checkpoint(candidate)
            if data is not None:
                self._apply_checkpoint(data)
                return True
            if problem and report is not None:
                report(f"{candidate.name}: {problem}")
        return False

    def _apply_checkpoint(self, data: dict) -> None:
        """Set the model, optimiser, schedule position and RNG states from `read_checkpoint`'s dict."""
        args = data["model_args"]
        self.model.set_resolution(args["resolution"])
        self.model.occupancy.occupied = torch.ones(args["occupancy_resolution"], dtype=torch.bool)
        self.model.load_state_dict(data["model"])
        self.model.to(self.device)
        s = data["state"]
        self.step, self.elapsed, self.lr_since = s["step"], s["elapsed"], s["lr_since"]
        self.eval_seconds = s.get("eval_seconds", 0.0)
        self.lr_mult, self.skipped, self.l1_weight = s["lr_mult"], s["skipped"], s["l1_weight"]
        self.upsamples.next_index, self.occupancy_updates.next_index = s["upsample_next"], s["occupancy_next"]
        if "clock_s" in s:  # a checkpoint from before the clock could be set keeps time_budget_s
            self.clock_s, self.clock_from = float(s["clock_s"]), tuple(s["clock_from"])
        self.optimizer = self._make_optimizer()
        self.optimizer.load_state_dict(data["optimizer"])
        self.generator.set_state(data["generator"])
        torch.set_rng_state(data["torch_rng"])
