"""The stages of `rtrf-pipeline run` and how they depend on each other.

ingest -> [poses] -> frame -> views -> train -> evaluate, mesh, video -> report.
`poses` (structure from motion) exists only for photo folders and videos (whose ingest extracts the
sharpest frame of each window): a posed dataset's cameras come from ingest, so a scene with poses
never runs it.

Each stage is one module of this package exporting `SPEC` (a `spec.StageSpec`: its name, version,
dependencies, typed configuration and output names); REGISTRY lists them in run order. A new stage
is its module and one line in REGISTRY. A stage's cache key includes the digests of its module and
of the repository modules it imports (`pipeline.code_digest`).
"""

from __future__ import annotations

import importlib

from ..code_digest import code_digests
from ..dag import Stage
from .spec import SFM_KINDS, Plan, StageSpec

REGISTRY = ("ingest", "poses", "frame", "views", "train", "evaluate", "mesh", "video", "report")
"""The stage modules, in run order; each module's name is its stage's name."""
STAGE_NAMES = list(REGISTRY)

__all__ = ["REGISTRY", "SFM_KINDS", "STAGE_NAMES", "Plan", "StageSpec", "build_stages", "needed", "specs"]


def specs() -> list[StageSpec]:
    """The registered stages' specs (importing their modules), in run order."""
    out = []
    for name in REGISTRY:
        spec = importlib.import_module(f"{__name__}.{name}").SPEC
        if spec.name != name:
            raise RuntimeError(f"pipeline/stages/{name}.py exports the spec of stage '{spec.name}'")
        out.append(spec)
    return out


def needed(plan: Plan, targets: list[str]) -> frozenset[str]:
    """The stages of `plan` that producing `targets` runs: those and their dependencies."""
    deps = {s.name: s.deps(plan) for s in specs() if s.applies(plan)}
    out, todo = set(), list(targets)
    while todo:
        name = todo.pop()
        if name in deps and name not in out:
            out.add(name)
            todo += deps[name]
    return frozenset(out)


def build_stages(plan: Plan) -> list[Stage]:
    """The DAG's stages for `plan`; every stage's check runs first, before any stage does."""
    chosen = [s for s in specs() if s.applies(plan)]
    for s in chosen:
        if s.check is not None:
            s.check(plan)
    return [s.stage(plan, code_digests(f"{__name__}.{s.name}")) for s in chosen]
