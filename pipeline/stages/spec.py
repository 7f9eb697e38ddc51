"""The stage contract: what one stage module exports (`SPEC`), and the plan every stage is built for.

A stage module exports a `StageSpec`: its name, version, dependencies, its typed configuration
(a dataclass built from the run's `pipeline.config.Config`, handed to its run function and hashed
into its cache key) and the names of the files it writes. `pipeline.stages.build_stages` turns the
registered specs into the DAG's stages for one plan.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ..config import Config
from ..dag import Stage, StageContext

SFM_KINDS = ("photos", "video")
"""Input kinds without poses: structure from motion (the poses stage) finds them."""


@dataclass
class Plan:
    """What one `run` works on: the effective configuration, the input and its kind; when the
    command began (a time.monotonic() value, None: no command clock) and the stages it produces
    (None: all of them). Neither of the last two is part of any cache key."""

    config: Config
    source: Path
    kind: str  # "photos", "video" or a posed-dataset format name
    started: float | None = None
    produces: frozenset[str] | None = None

    @property
    def needs_sfm(self) -> bool:
        return self.kind in SFM_KINDS

    @property
    def image_stage(self) -> str:
        """The stage whose entry holds the images and their cameras: poses, or ingest for posed data."""
        return "poses" if self.needs_sfm else "ingest"


def image_entry(inputs: dict[str, Path]) -> Path:
    """The entry of the image stage among a stage's inputs (poses where it ran, else ingest)."""
    return inputs["poses"] if "poses" in inputs else inputs["ingest"]


def trained_model_inputs(plan: Plan) -> list[str]:
    """The inputs of a stage that renders the trained model against the photos: train, frame,
    views and the image stage."""
    return ["train", "frame", "views", plan.image_stage]


def on_trained_model(run: Callable[..., dict]) -> Callable[[StageContext, object], dict]:
    """A StageSpec's run calling `run(train, frame, views, images, out, config, log)` with the
    entries of `trained_model_inputs`."""
    return lambda ctx, cfg: run(
        ctx.inputs["train"], ctx.inputs["frame"], ctx.inputs["views"], image_entry(ctx.inputs), ctx.out, cfg, ctx.log
    )


def cache_params(config) -> dict:
    """A stage configuration's part of the cache key: its `key()` where it has one, else all its fields."""
    key = getattr(config, "key", None)
    return key() if callable(key) else asdict(config)


def _always(plan: Plan) -> bool:
    return True


@dataclass(frozen=True)
class StageSpec:
    """One stage. deps, libraries: of a plan (a stage reads the image stage's entry, poses or ingest);
    config(plan): the typed configuration `run(ctx, config)` gets; outputs: the files and folders it
    writes into its entry; shown: those of them a run's summary lists; applies(plan): whether the
    plan has this stage at all; check(plan): raises PipelineError before any stage runs."""

    name: str
    version: int
    deps: Callable[[Plan], list[str]]
    config: Callable[[Plan], object]
    run: Callable[[StageContext, object], dict]
    outputs: tuple[str, ...]
    shown: tuple[str, ...] = ()
    libraries: Callable[[Plan], list[str]] = field(default=lambda plan: [])
    applies: Callable[[Plan], bool] = _always
    check: Callable[[Plan], None] | None = None
    hashes_source: bool = False

    def stage(self, plan: Plan, code: dict[str, str]) -> Stage:
        """The DAG's stage for `plan`; `code`: the digests of the modules that compute it
        (`pipeline.code_digest.code_digests`), part of its cache key."""
        config = self.config(plan)
        return Stage(
            self.name,
            self.version,
            self.deps(plan),
            lambda p: cache_params(config),
            lambda ctx: self.run(ctx, config),
            self.libraries(plan),
            self.hashes_source,
            code,
        )
