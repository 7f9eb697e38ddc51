"""Typed configuration: dataclasses, YAML presets in configs/, and `--set key=value` overrides.

An unknown key or a value of the wrong type stops with a PipelineError naming the key and the
closest valid one; a value outside the key's allowed range (`config_check.RANGES`) names the range. The effective configuration is what the stages hash into their cache keys.
"""

from __future__ import annotations

import dataclasses
import difflib
import typing
from dataclasses import asdict, dataclass, field
from pathlib import Path

import yaml

from rtrf.fields import FieldConfig
from rtrf.trainer import TrainConfig, TrainSchedule

from .config_check import check_config
from .errors import PipelineError
from .sfm import PosesConfig

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
DEFAULT_PRESET = "rtrf"
"""The preset applied when neither --preset nor --config is given."""


@dataclass
class IngestConfig:
    max_side: int = 1600  # photos are downscaled so their longest side is at most this (pixels)
    min_images: int = 3  # fewer usable images than this is an error
    video_fps: float = 2.0  # video input: frames kept per second of video (the sharpest of each 1/video_fps s)


@dataclass
class FrameConfig:
    camera_radius: float = 3.0  # photos: cameras are scaled to this mean distance from the centre
    box_percentiles: list[float] = field(default_factory=lambda: [1.0, 99.0])  # of the sparse points
    box_padding: float = 0.15  # fraction of the box size added on every side


@dataclass
class ViewsConfig:
    count: int = 10  # training views (--views)
    strategy: str = "spread"  # spread | even | indices | random | sequence (N frames evenly
    # spaced through the training split, first and last included:
    # the D-NeRF sparse protocol with count 25)
    indices: list[int] = field(default_factory=list)  # with strategy "indices" (--view-indices)


@dataclass
class TrainStageConfig(TrainSchedule):
    max_side: int = 400  # training images are downscaled to this longest side (pixels)
    background: str = "auto"  # auto (masked data: their colour; photos: learned) | white | black |
    # learned (a colour per direction) | contracted (a field over all of space, then that colour)
    curriculum: str = "auto"  # auto: the channel curriculum of `model` only on runs of at least
    # 30000 steps (pipeline.stages.needs.CURRICULUM_MIN_STEPS) | always: as `model` configures it
    sparse_views: int = 4  # at this many training views or fewer the density of an rtrf field is its
    # planes' sum alone, without the mixing MLP's o0 (pipeline.stages.needs.density_for); 0: never
    random_background: bool = True  # masked data: train over a random colour per ray (no floaters
    # faking the background); evaluation uses `background`
    device: str = "auto"  # auto (CUDA when present) | cpu | cuda
    threads: int = 0  # CPU threads for torch; 0 = all cores
    eval_views: int = 3  # held-out views in the training log's PSNR ...
    eval_max_side: int = 0  # ... rendered at this longest side; 0 = max_side, as the evaluate stage ...
    eval_stride: int = 2  # ... at every eval_stride-th pixel of each row and column: a regular
    # quarter of the pixels, whose mean error estimates the whole views' (1 = every pixel)
    command_budget_s: float = 900.0  # wall-clock target of the whole command, seconds (0 = none):
    # training ends early enough for the stages after it to fit, from their work and the trained
    # field's measured render rate (pipeline.stages.budget); never before a third of it
    nproc: int = 1  # processes training one scene data-parallel (--nproc); each renders
    # batch_rays / nproc rays per step, the gradients averaged

    def trainer_config(self, seed: int) -> TrainConfig:
        """What the trainer runs: this schedule and the run's seed (`Config.seed`)."""
        return TrainConfig(**{f.name: getattr(self, f.name) for f in dataclasses.fields(TrainSchedule)}, seed=seed)


@dataclass
class EvaluateConfig:
    every: int = 1  # evaluate every K-th held-out view
    save_renders: bool = True


@dataclass
class MeshConfig:
    resolution: int = 256  # marching-cubes grid vertices per axis
    level_alpha: float = 0.0  # iso-level on alpha = 1 - exp(-sigma * cell diagonal); 0 = chosen
    # per scene from the training views' rendered depth
    min_component_fraction: float = 0.02  # drop connected components with fewer faces than this fraction
    fill_radius: float = 0.015  # fill the inside of closed surfaces (no inner walls of hollow shells),
    # closing gaps up to 2x this fraction of the box diagonal, and of
    # shells with wider holes where no training view sees in; 0 = off
    max_faces: int = 0  # 0 = keep every face; else quadric decimation to at most this many faces
    refine: float = 0.006  # move each vertex two or more training photos see along its normal,
    # up to this fraction of the box diagonal, to where they agree best; 0 = off
    smooth: int = 3  # Taubin smoothing passes after the refinement (volume-preserving); 0 = off
    frame: str = "capture"  # capture (the input's own frame) | normalized
    colors: str = "photos"  # photos: read from the training photos that see a vertex, the
    # field's colour where none does | field: the field's everywhere
    time: float = 0.5  # dynamic models: the capture time in [0, 1] the mesh shows
    # (colors must be field and refine 0: the photos show other times)


@dataclass
class VideoConfig:
    frames: int = 72
    fps: int = 24
    max_side: int = 400  # longest side of the frames, pixels; 0 = the training resolution
    # (train.command_budget_s keeps their render time from the training clock)
    crf: int = 18
    depth: bool = True  # also write the colour-mapped depth video (of the turntable, else the fly-through)
    paths: list[str] = field(default_factory=lambda: ["turntable", "flythrough", "trajectory"])
    # (dynamic data: timesweep, a fixed camera through time 0 -> 1 | orbit, a turntable with time advancing)
    # turntable: orbit about the up axis (left out where the photos leave more than a quarter of
    # the turn unseen) | flythrough: through the training cameras |
    # trajectory: the dataset's own render path (NSVF test_traj.txt), only where it ships one


@dataclass
class ReportConfig:
    thumbnails: int = 6  # held-out views shown with ground truth beside the render


@dataclass
class Config:
    seed: int = 0
    ingest: IngestConfig = field(default_factory=IngestConfig)
    poses: PosesConfig = field(default_factory=PosesConfig)
    frame: FrameConfig = field(default_factory=FrameConfig)
    views: ViewsConfig = field(default_factory=ViewsConfig)
    model: FieldConfig = field(default_factory=FieldConfig)
    train: TrainStageConfig = field(default_factory=TrainStageConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    mesh: MeshConfig = field(default_factory=MeshConfig)
    video: VideoConfig = field(default_factory=VideoConfig)
    report: ReportConfig = field(default_factory=ReportConfig)

    def to_dict(self) -> dict:
        return asdict(self)


# -- validation ----------------------------------------------------------------------------------
RETIRED_KEYS = {"train.seed": "the run has one seed: set the top-level `seed` (or pass --seed) instead"}
"""Keys an older configuration may still set, each with what to write instead."""


def _suggest(key: str, options: list[str]) -> str:
    close = difflib.get_close_matches(key, options, n=1, cutoff=0.5)
    return f"did you mean '{close[0]}'?" if close else f"valid keys: {', '.join(options)}"


def _coerce(value, tp, key: str):
    origin = typing.get_origin(tp)
    if origin is list:
        (item_tp,) = typing.get_args(tp)
        if isinstance(value, (int, float, str)) and not isinstance(value, bool):
            value = [value]  # a single item: --set video.paths=turntable
        if not isinstance(value, (list, tuple)):
            raise PipelineError(f"config key '{key}' needs a list, got {value!r}", "write it as [a, b, ...] or a,b,...")
        return [_coerce(v, item_tp, f"{key}[{i}]") for i, v in enumerate(value)]
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise PipelineError(f"config key '{key}' needs true or false, got {value!r}", "use true or false")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise PipelineError(f"config key '{key}' needs an integer, got {value!r}", "give a whole number")
    if tp is float:
        if isinstance(value, str):  # YAML 1.1 reads 1e-3 (no dot) as text
            try:
                return float(value)
            except ValueError:
                pass
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise PipelineError(f"config key '{key}' needs a number, got {value!r}", "give a number such as 0.5")
    if tp is str:
        if isinstance(value, str):
            return value
        raise PipelineError(f"config key '{key}' needs text, got {value!r}", "quote the value")
    raise TypeError(f"unsupported config type {tp} for {key}")


def _apply(obj, data: dict, prefix: str = "") -> None:
    if not isinstance(data, dict):
        raise PipelineError(
            f"config section '{prefix.rstrip('.') or '(top level)'}' must be a mapping, got {data!r}",
            "write it as key: value lines",
        )
    hints = typing.get_type_hints(type(obj))
    names = [f.name for f in dataclasses.fields(obj)]
    for key, value in data.items():
        full = f"{prefix}{key}"
        if full in RETIRED_KEYS:
            raise PipelineError(f"config key '{full}' is no longer read", RETIRED_KEYS[full])
        if key not in names:
            raise PipelineError(f"unknown config key '{full}'", _suggest(str(key), names))
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            _apply(current, value, f"{full}.")
        else:
            setattr(obj, key, _coerce(value, hints[key], full))


def available_presets() -> list[str]:
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))


def read_yaml(path: Path) -> dict:
    try:
        data = yaml.safe_load(Path(path).read_text())
    except yaml.YAMLError as e:
        raise PipelineError(f"{path}: not valid YAML ({str(e).splitlines()[0]})", "fix the file's syntax") from None
    except UnicodeDecodeError:
        raise PipelineError(f"{path}: not a text file, so not a YAML config", "pass a .yaml file") from None
    except OSError as e:
        raise PipelineError(f"{path}: cannot be read ({e.strerror})", "check the path") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise PipelineError(f"{path}: the top level must be a mapping of sections", "see configs/rtrf.yaml")
    return data


def parse_set(item: str) -> tuple[str, object]:
    """'train.iters=2000' -> ('train.iters', 2000), the value read as YAML."""
    if "=" not in item:
        raise PipelineError(f"--set '{item}' is not key=value", "write it as --set train.iters=2000")
    key, raw = item.split("=", 1)
    key = key.strip()

    def read(text: str):
        try:
            return yaml.safe_load(text) if text.strip() else ""
        except yaml.YAMLError:
            raise PipelineError(
                f"--set {key}: cannot read the value '{text}'", "write lists as a,b,c or [a, b, c]"
            ) from None

    value = read(raw)
    if isinstance(value, str) and "," in value:
        value = [read(v) for v in value.split(",")]
    return key, value


def nest(key: str, value) -> dict:
    out: dict = {}
    node = out
    parts = key.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value
    return out


def load_config(
    preset: str | None = None, config_file: Path | None = None, overrides: list[tuple[str, object]] | None = None
) -> Config:
    """Defaults, then the preset (configs/NAME.yaml) or a config file, then overrides, validated."""
    cfg = Config()
    if preset and config_file:
        raise PipelineError("--preset and --config both given", "use one of them")
    if preset:
        path = CONFIG_DIR / f"{preset}.yaml"
        if not path.exists():
            names = available_presets()
            raise PipelineError(
                f"unknown preset '{preset}'", _suggest(preset, names) + f" (presets: {', '.join(names)})"
            )
        _apply(cfg, read_yaml(path))
    elif config_file:
        _apply(cfg, read_yaml(Path(config_file)))
    else:
        _apply(cfg, read_yaml(CONFIG_DIR / f"{DEFAULT_PRESET}.yaml"))
    for key, value in overrides or []:
        _apply(cfg, nest(key, value))
    check_config(cfg)
    return cfg
