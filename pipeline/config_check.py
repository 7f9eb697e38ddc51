"""The allowed values of every configuration key, checked before any stage runs.

`RANGES` holds each numeric key's interval (a list's items each lie in it), `choices` each text
key's allowed set; the relations between keys (an order, a divisibility) follow them. Every
refusal is a PipelineError naming the key, the allowed values and the key's default.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from rtrf.fields import field_kinds
from rtrf.fields.config import DENSITY_PLANES

from .errors import PipelineError


@dataclass(frozen=True)
class Range:
    """The finite numbers from `lo` to `hi`, each end included unless its `*_open` says not;
    `or_zero` also allows 0, the value that switches a feature off."""

    lo: float
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False
    or_zero: bool = False

    def holds(self, value: float) -> bool:
        if self.or_zero and value == 0:
            return True
        above = value > self.lo if self.lo_open else value >= self.lo
        below = value < self.hi if self.hi_open else value <= self.hi
        return above and below and math.isfinite(value)  # NaN fails every comparison

    def __str__(self) -> str:
        lo, hi = (f"{x:g}" if math.isinf(x) or not float(x).is_integer() else str(int(x)) for x in (self.lo, self.hi))
        low = f"({lo}" if self.lo_open or math.isinf(self.lo) else f"[{lo}"
        high = f"{hi})" if self.hi_open or math.isinf(self.hi) else f"{hi}]"
        return ("0 or " if self.or_zero else "") + f"{low}, {high}"


COUNT = Range(1)  # a whole number of things or of steps, at least one
OFF_OR_MORE = Range(0)  # 0 switches it off (or means "all" / "the default"), else a count or weight
POSITIVE = Range(0, lo_open=True)  # a size, rate or scale: above 0, finite
FRACTION = Range(0, 1)  # a point in training progress, a capture time, a share
ALPHA = Range(0, 1, hi_open=True)  # an opacity 1 - exp(-sigma * step): 1 is never reached

RANGES: dict[str, Range] = {
    "seed": Range(0, 2**31 - 1),  # a C int for COLMAP's RANSAC, where a negative seed means "from the clock"
    "ingest.max_side": COUNT,
    "ingest.min_images": COUNT,
    "ingest.video_fps": POSITIVE,
    "frame.camera_radius": POSITIVE,
    "frame.box_percentiles": Range(0, 100),  # their order and count: `_check_relations`
    "frame.box_padding": FRACTION,  # of the box size, on every side
    "views.count": Range(0),  # 0 and 1 the views stage refuses, naming the capture's candidates (2..N)
    "views.indices": OFF_OR_MORE,  # indices into the candidates (their upper end is the data's)
    "train.iters": OFF_OR_MORE,
    "train.time_budget_s": OFF_OR_MORE,
    "train.command_budget_s": OFF_OR_MORE,
    "train.batch_rays": COUNT,
    "train.lr_grid": POSITIVE,
    "train.lr_net": POSITIVE,
    "train.lr_final_factor": Range(0, 1, lo_open=True),  # a decay, so at most 1; 0 would stop learning
    "train.voxels_init": COUNT,
    "train.voxels_final": COUNT,
    "train.upsample_at": FRACTION,
    "train.occupancy_at": FRACTION,
    "train.occupancy_resolution": COUNT,
    "train.occupancy_threshold": ALPHA,
    "train.step_ratio": POSITIVE,
    "train.max_samples": COUNT,
    "train.outer_samples": OFF_OR_MORE,
    "train.termination": ALPHA,  # a transmittance; 0 switches early termination off
    "train.tv_weight": OFF_OR_MORE,
    "train.l1_weight": OFF_OR_MORE,
    "train.l1_weight_late": OFF_OR_MORE,
    "train.log_every": COUNT,
    "train.eval_every": COUNT,
    "train.checkpoint_every": COUNT,
    "train.max_bad_steps": COUNT,
    "train.depth_weight": OFF_OR_MORE,
    "train.depth_weight_final": POSITIVE,
    "train.depth_rays": COUNT,
    "train.depth_sigma": POSITIVE,
    "train.distortion_weight": OFF_OR_MORE,
    "train.max_side": COUNT,
    "train.threads": OFF_OR_MORE,
    "train.eval_views": OFF_OR_MORE,
    "train.eval_max_side": OFF_OR_MORE,
    "train.eval_stride": COUNT,
    "train.nproc": COUNT,
    "train.sparse_views": OFF_OR_MORE,
    "evaluate.every": COUNT,
    "model.channels": COUNT,
    "model.mlp_width": COUNT,
    "model.color_width": COUNT,
    "model.feature_dim": COUNT,
    "model.density_shift": Range(-math.inf, math.inf),  # a shift of softplus's input: any finite number
    "model.distance_scale": POSITIVE,
    "model.sh_degree": Range(0, 3),  # the degrees `rtrf.sh.sh_basis` evaluates
    "model.view_frequencies": OFF_OR_MORE,
    "model.feature_frequencies": OFF_OR_MORE,
    "model.density_channels": COUNT,
    "model.init_std": POSITIVE,
    "model.curriculum_start": FRACTION,
    "model.curriculum_end": FRACTION,
    "model.time_cells_init": Range(2),  # vertices of the time axis
    "model.time_cells_final": Range(2),
    "model.time_smoothness_weight": OFF_OR_MORE,
    "mesh.resolution": Range(8),  # marching cubes on fewer vertices per axis shows no shape
    "mesh.level_alpha": ALPHA,  # 0 = chosen per scene
    "mesh.min_component_fraction": Range(0, 1, hi_open=True),  # 1 would drop every component
    "mesh.fill_radius": Range(0, 0.5, hi_open=True),  # of the box diagonal: half of it fills the box
    "mesh.max_faces": Range(4, or_zero=True),  # a closed surface has at least 4 faces
    "mesh.refine": Range(0, 0.1, hi_open=True),  # of the box diagonal: a nudge, not a move
    "mesh.smooth": OFF_OR_MORE,
    "mesh.time": FRACTION,
    "video.frames": COUNT,
    "video.fps": COUNT,
    "video.max_side": OFF_OR_MORE,  # 0 = the training resolution
    "video.crf": Range(0, 51),  # libx264's constant-rate-factor scale
    "report.thumbnails": OFF_OR_MORE,
}
"""Every numeric configuration key but those of `poses` (`PosesConfig.check`): its allowed values."""

ORDERED = ("train.upsample_at", "train.occupancy_at")
"""Lists of training-progress points whose events fire in list order, so nondecreasing."""

NOT_BELOW = (
    ("train.voxels_init", "train.voxels_final", "upsampling never coarsens the grid"),
    ("model.curriculum_start", "model.curriculum_end", "channels fade in after they start to (equal: no curriculum)"),
)
"""(low key, high key, why): pairs whose second value may not be below the first."""


def choices(cfg) -> dict[str, tuple[str, tuple[str, ...]]]:
    """Each text key of `cfg` (a `pipeline.config.Config`; not imported, which would be a cycle)
    with an allowed set: key -> (its value, the allowed values)."""
    return {
        "views.strategy": (cfg.views.strategy, ("spread", "even", "indices", "random", "sequence")),
        "train.background": (cfg.train.background, ("auto", "white", "black", "learned", "contracted")),
        "train.curriculum": (cfg.train.curriculum, ("auto", "always")),
        "train.device": (cfg.train.device, ("auto", "cpu", "cuda")),
        "train.precision": (cfg.train.precision, ("float32", "bf16")),
        "mesh.frame": (cfg.mesh.frame, ("capture", "normalized")),
        "mesh.colors": (cfg.mesh.colors, ("photos", "field")),
        "model.kind": (cfg.model.kind, tuple(field_kinds())),  # the one registry of field kinds
        "model.density_planes": (cfg.model.density_planes, DENSITY_PLANES),
    }


def leaves(obj, prefix: str = "") -> dict[str, tuple[object, object]]:
    """Every key of a config below its sections: 'section.key' -> (value, default)."""
    out: dict[str, tuple[object, object]] = {}
    defaults = type(obj)()
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out.update(leaves(value, f"{prefix}{f.name}."))
        else:
            out[f"{prefix}{f.name}"] = (value, getattr(defaults, f.name))
    return out


def check_config(cfg) -> None:
    """PipelineError naming the first key of `cfg` (a `pipeline.config.Config`) whose value is
    outside its allowed values."""
    for key, (value, options) in choices(cfg).items():
        if value not in options:
            raise PipelineError(f"config key '{key}' is '{value}'", f"use one of: {', '.join(options)}")
    cfg.poses.check()
    values = leaves(cfg)
    for key, allowed in RANGES.items():
        value, default = values[key]
        for name, v in [(f"{key}[{i}]", v) for i, v in enumerate(value)] if isinstance(value, list) else [(key, value)]:
            if not allowed.holds(v):
                raise PipelineError(
                    f"config key '{name}' is {v}, outside {allowed}", f"use {allowed} (default {default})"
                )
    try:
        cfg.model.validate()
    except ValueError as e:
        raise PipelineError(f"config key 'model.{str(e).split()[0]}': {e}", "see rtrf/fields/config.py") from None
    _check_relations(cfg, values)


def _check_relations(cfg, values: dict[str, tuple[object, object]]) -> None:
    """The rules that tie one key's value to another's (`values`: `leaves(cfg)`)."""
    t = cfg.train
    if not t.iters and not t.time_budget_s:
        raise PipelineError(
            "config keys 'train.iters' and 'train.time_budget_s' are both 0: training would never end",
            "set a step limit (train.iters, default 15000) or a time budget (--time-budget MINUTES)",
        )
    box = cfg.frame.box_percentiles
    if len(box) != 2 or not box[0] < box[1]:
        raise PipelineError(
            f"config key 'frame.box_percentiles' is {box}",
            "give two percentiles [low, high] with 0 <= low < high <= 100 (default [1, 99])",
        )
    for key in ORDERED:
        points = values[key][0]
        if points != sorted(points):
            raise PipelineError(f"config key '{key}' is {points}, not in increasing order", "list the points sorted")
    for low_key, high_key, why in NOT_BELOW:
        low, high = values[low_key][0], values[high_key][0]
        if low > high:
            raise PipelineError(f"config key '{high_key}' ({high}) is below '{low_key}' ({low})", why)
    if t.batch_rays % t.nproc:
        raise PipelineError(
            f"config key 'train.batch_rays' ({t.batch_rays}) does not split evenly over train.nproc = {t.nproc}",
            f"use a multiple of {t.nproc}",
        )
    views = cfg.views
    if views.strategy == "indices" and not views.indices:
        raise PipelineError(
            "config key 'views.indices' is empty, and views.strategy is 'indices'", "e.g. --view-indices 26,86,2,55"
        )
    if len(set(views.indices)) != len(views.indices):
        raise PipelineError(
            f"config key 'views.indices' (--view-indices) lists a view twice: {views.indices}", "give each index once"
        )
