"""One run of the pipeline, the API every verb uses (`run`, `demo`, `bench`):

the run options (declared once: `RunOptions` and `add_run_options`), the configuration they give
(`build_config`), the input's kind (`input_kind`), the output folder's claim (`claim_output_folder`) and the
DAG run itself (`run_pipeline`, or `execute` for options in, results out).
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import yaml

from . import stages as registry
from .config import Config, load_config, parse_set
from .errors import PipelineError
from .safe_write import write_text_atomic

VIEW_STRATEGIES = ("spread", "even", "indices", "random", "sequence")
DEFAULT_TARGETS = ["report"]


@dataclass
class RunOptions:
    """What a run is asked for besides its input and output folder.

    views: training views (None: views.count of the configuration); view_strategy: one of
    VIEW_STRATEGIES or None; view_indices: indices into the training candidates (implies the
    "indices" strategy); preset or config: a preset of configs/ or a YAML file (neither: the default
    preset); sets: `KEY=VALUE` overrides, applied in order; seed: the run's one random seed;
    time_budget: training minutes (steps then unlimited); outputs: the stages to produce (and what
    they need; empty: all, i.e. the report); force: stages re-run even when cached.
    """

    views: int | None = None
    view_strategy: str | None = None
    view_indices: list[int] = field(default_factory=list)
    preset: str | None = None
    config: str | None = None
    sets: list[str] = field(default_factory=list)
    seed: int | None = None
    time_budget: float | None = None
    outputs: list[str] = field(default_factory=list)
    force: list[str] = field(default_factory=list)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> RunOptions:
        """The options `add_run_options` declared on a parser, from its parsed arguments (an option
        that parser did not declare keeps its default)."""
        get = vars(args).get
        return cls(
            views=get("views"),
            view_strategy=get("view_strategy"),
            view_indices=parse_indices(get("view_indices")),
            preset=get("preset"),
            config=get("config"),
            sets=list(get("set") or []),
            seed=get("seed"),
            time_budget=get("time_budget"),
            outputs=stage_list(get("outputs"), "--outputs"),
            force=stage_list(get("force"), "--force"),
        )

    def to_argv(self) -> list[str]:
        """These options as `rtrf-pipeline run` arguments (what `from_args` reads back)."""
        argv: list[str] = []
        for flag, value in (
            ("--preset", self.preset),
            ("--config", self.config),
            ("--outputs", ",".join(self.outputs)),
            ("--force", ",".join(self.force)),
        ):
            if value:
                argv += [flag, value]
        if self.time_budget is not None:
            argv += ["--time-budget", repr(float(self.time_budget))]
        if self.views is not None:
            argv += ["--views", str(self.views)]
        if self.view_strategy:
            argv += ["--view-strategy", self.view_strategy]
        if self.view_indices:
            argv += ["--view-indices", ",".join(map(str, self.view_indices))]
        if self.seed is not None:
            argv += ["--seed", str(self.seed)]
        for s in self.sets:
            argv += ["--set", s]
        return argv

    def overrides(self) -> list[tuple[str, object]]:
        """The configuration keys these options set, in the order they apply (after the preset)."""
        out = [parse_set(s) for s in self.sets]
        if self.views is not None:
            out.append(("views.count", self.views))
        if self.view_strategy:
            out.append(("views.strategy", self.view_strategy))
        if self.view_indices:
            out.append(("views.indices", list(self.view_indices)))
            if not self.view_strategy:
                out.append(("views.strategy", "indices"))
        if self.seed is not None:
            out.append(("seed", self.seed))
        if self.time_budget is not None:  # the clock alone ends training and sets its schedule
            out += [("train.time_budget_s", float(self.time_budget) * 60), ("train.iters", 0)]
            out.append(("train.command_budget_s", 0))
        return out

    def targets(self) -> list[str]:
        return self.outputs or list(DEFAULT_TARGETS)


def add_run_options(
    parser: argparse.ArgumentParser, *, config_file: bool = True, targets: bool = True, time_budget: bool = True
) -> None:
    """Declare RunOptions' command-line options on `parser`: the view and configuration options
    always; --preset and --config with `config_file`, --outputs and --force with `targets`,
    --time-budget with `time_budget` (bench sets these itself)."""
    parser.add_argument(
        "--views", type=int, default=None, help="training views (default: views.count of the preset, 10)"
    )
    parser.add_argument(
        "--view-strategy",
        choices=VIEW_STRATEGIES,
        default=None,
        help="how to choose the training views (default spread: farthest-point over positions and directions)",
    )
    parser.add_argument(
        "--view-indices",
        default=None,
        help="comma-separated indices into the training candidates (implies --view-strategy indices)",
    )
    if config_file:
        parser.add_argument(
            "--preset",
            default=None,
            help="a preset from configs/ (rtrf, rtrf-paper, coord-mlp, "
            "rtrf-no-curriculum, fast, demo, ...); default: rtrf (demo: demo)",
        )
        parser.add_argument("--config", default=None, help="a YAML config file instead of a preset")
    parser.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override any config key, e.g. train.iters=2000 (repeatable)",
    )
    if targets:
        parser.add_argument(
            "--outputs",
            default=None,
            help="comma-separated stages to produce (and what they need); "
            f"default: all ({','.join(registry.STAGE_NAMES)})",
        )
        parser.add_argument("--force", default=None, help="comma-separated stages to re-run even when cached")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default 0)")
    if time_budget:
        parser.add_argument(
            "--time-budget",
            type=float,
            default=None,
            metavar="MINUTES",
            help="train for this wall-clock budget, steps unlimited, whatever the stages after it take; "
            "schedules follow it (default: train.iters steps or train.time_budget_s seconds, whichever "
            "comes first, and sooner where the whole command would exceed train.command_budget_s)",
        )


def parse_indices(text: str | None) -> list[int]:
    if not text:
        return []
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise PipelineError(f"--view-indices '{text}' is not a list of integers", "write it as 26,86,2,55") from None


def stage_list(text: str | None, what: str) -> list[str]:
    """Comma-separated stage names, each checked against the registry."""
    if not text:
        return []
    names = [s.strip() for s in text.split(",") if s.strip()]
    bad = [n for n in names if n not in registry.STAGE_NAMES]
    if bad:
        raise PipelineError(f"{what}: unknown stage '{bad[0]}'", f"stages are: {', '.join(registry.STAGE_NAMES)}")
    return names


DYNAMIC_PRESET = "rtrf-dynamic"
"""The preset of an input whose views carry times, when neither --preset nor --config is given."""


def build_config(opts: RunOptions, source: Path | None = None, echo: Callable[[str], None] | None = None) -> Config:
    """The effective configuration: defaults, the preset or config file, then the options' overrides.
    With neither a preset nor a config file, an input `source` whose views carry times gets
    DYNAMIC_PRESET (said through `echo`), any other the default preset."""
    preset = opts.preset
    if preset is None and opts.config is None and source is not None and input_has_times(Path(source)):
        preset = DYNAMIC_PRESET
        if echo is not None:
            echo(
                f"preset: {DYNAMIC_PRESET}, the input's views carry times (a space-time field; "
                f"--preset rtrf trains a static one and ignores the times)"
            )
    return load_config(preset, Path(opts.config) if opts.config else None, opts.overrides())


def input_has_times(source: Path) -> bool:
    """True for a posed dataset whose views carry times (D-NeRF, nerfstudio frames with "time")."""
    if not source.is_dir():
        return False
    from .formats import detect_format, load_posed

    fmt = detect_format(source)
    if fmt == "dnerf":  # detected by the "time" of its frames
        return True
    # of the other formats only nerfstudio's frames may carry times: the others are not read twice
    return fmt == "nerfstudio" and load_posed(source, fmt).times is not None


# -- the input and the output folder ----------------------------------------------------------------
def input_kind(source: Path) -> str:
    """ "video" for a video file, a posed-dataset format name, or "photos" for any other folder."""
    from .formats import detect_format
    from .frames import VIDEO_EXTENSIONS, is_video_file

    if not source.exists():
        raise PipelineError(
            f"INPUT {source}: does not exist", "pass a folder of photos, a video file or a posed dataset"
        )
    if source.is_file():
        if is_video_file(source):
            return "video"
        raise PipelineError(
            f"INPUT {source}: is a file, and not a video",
            f"pass the folder that holds the photos, or a video file ({', '.join(VIDEO_EXTENSIONS)})",
        )
    fmt = detect_format(source)
    return fmt or "photos"


def describe_input(kind: str, cfg: Config) -> str:
    if kind == "photos":
        return "photos: structure from motion will run"
    if kind == "video":
        return (
            f"video: the sharpest frame of every {1 / cfg.ingest.video_fps:.3g} s is kept "
            f"(ingest.video_fps = {cfg.ingest.video_fps:g}), then structure from motion runs"
        )
    return kind + " dataset: poses given, no structure from motion"


OUTPUT_MARKER = ".rtrf-pipeline"
"""The file that marks a folder as made by this tool (state.json marks the folders of older runs)."""


def claim_output_folder(out: Path, flag: str = "--out") -> None:
    """Make `out` this tool's output folder, or stop without touching it.

    `out` may be absent, an empty folder, or a folder this tool made (its marker or its state.json);
    anything else, such as a folder of the user's own files, is refused, because a run replaces
    OUT/<stage> entries and must never remove what it did not write.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise PipelineError(
            f"{flag} {out}: exists and is a file", "pass a folder path (new or one made by an earlier run)"
        )
    parent = out if out.exists() else next((p for p in out.parents if p.exists()), Path("."))
    if not os.access(parent, os.W_OK):
        raise PipelineError(f"{flag} {out}: no permission to write in {parent}", "choose a folder you can write to")
    if out.is_dir() and not (out / OUTPUT_MARKER).exists() and not (out / "state.json").exists():
        found = sorted(p.name for p in out.iterdir())
        if found:
            shown = ", ".join(found[:5]) + (", ..." if len(found) > 5 else "")
            raise PipelineError(
                f"{flag} {out}: the folder holds files this tool did not make ({shown})",
                "pass a new or empty folder, or the output folder of an earlier run",
            )
    out.mkdir(parents=True, exist_ok=True)
    marker = out / OUTPUT_MARKER
    if not marker.exists():
        write_text_atomic(marker, "made by rtrf-pipeline: cache/, the stage links and state.json are its own\n")


# -- running ----------------------------------------------------------------------------------------
def run_pipeline(
    source: Path, out: Path, cfg: Config, targets: list[str], force: set[str], echo: Callable[[str], None] = print
) -> list:
    """Run the stages `targets` need on `source` into `out` (claimed once the stages are built, so a
    configuration error leaves it untouched; config.yaml written there once the folder is locked);
    returns the DAG's StageResult per stage."""
    from .dag import Engine

    started = time.monotonic()
    kind = input_kind(source)
    plan = registry.Plan(cfg, source.resolve(), kind, started)
    own_poses = "poses" in targets and not plan.needs_sfm
    if own_poses:
        targets = [plan.image_stage if t == "poses" else t for t in targets]
    plan = replace(plan, produces=registry.needed(plan, targets))
    stages = registry.build_stages(plan)
    claim_output_folder(out)
    names = {s.name for s in stages}
    if own_poses:
        echo("poses: the input carries its own poses, so structure from motion is not needed (ingest reads them)")
    echo(f"input: {source} ({describe_input(kind, cfg)})")
    engine = Engine(stages, out, plan, plan.source, echo)
    return engine.run(
        targets,
        force & names,
        on_locked=lambda: write_text_atomic(out / "config.yaml", yaml.safe_dump(asdict(cfg), sort_keys=False)),
    )


@dataclass
class RunResult:
    config: Config
    out: Path
    results: list  # dag.StageResult per stage that ran or was reused, in order


def execute(source: Path, out: Path, opts: RunOptions, echo: Callable[[str], None] = print) -> RunResult:
    """`rtrf-pipeline run`: the configuration of `opts`, then the DAG on `source` into `out`."""
    cfg = build_config(opts, Path(source), echo)
    results = run_pipeline(Path(source), Path(out), cfg, opts.targets(), set(opts.force), echo)
    return RunResult(cfg, Path(out), results)


def shown_outputs(out: Path, results: list) -> list[Path]:
    """The files a run's summary lists, OUT/<stage>/<file>: each stage's `shown` outputs that exist,
    in stage order, for the stages of this run (an earlier run's outputs of other stages are not listed)."""
    planned = {r.name for r in results}
    return [
        out / s.name / f for s in registry.specs() if s.name in planned for f in s.shown if (out / s.name / f).exists()
    ]
