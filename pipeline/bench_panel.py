"""`rtrf-pipeline bench --panel PANEL.yaml`: the bench of pipeline/bench.py on several scenes (and
budgets) in one command, so that "ahead at equal time" is checked on every scene at once.

The panel file lists scenes, and only scenes:

    scenes:
      - {input: lego, name: lego-8, views: 8, view_indices: [26, 86, 2, 55, 75, 93, 16, 73],
         set: [evaluate.every=8]}
      - {input: fox/images, name: fox, views: 10}

Each entry: `input` (a path; a relative one is read from the panel file's folder, so the file means
the same from any working directory), optionally `name` (its output folder; default: the input's
name, as `bench`'s default output folder), `views`, `view_strategy`, `view_indices` (a list of
indices) and `set` (a list of KEY=VALUE). What is compared (--presets, --budget, --eval-every) and
what applies to every scene (--views, --view-strategy, --view-indices, --seed, --set; a scene's own
entries apply after them) stay on the command line: the file says where to look and the command what
to measure, so one panel file serves every comparison and no setting has two places to come from.
`bench INPUT --budget 5,20` is the panel of that one scene.

Every (scene, budget) is planned first (its input found, every preset's configuration checked), so
a typo stops the panel before anything trains. Each then runs as one single-scene bench
(`bench.run_bench`, bench.json, bench.csv and bench.png as usual) into OUT/<name> (one budget) or
OUT/<name>/<B>min (several); a scene's budgets share one pipeline folder OUT/<name>/run, so its
structure from motion runs once. A bench that fails is recorded with its error and the others go
on; the exit status is 1 when a bench or a preset failed. Then OUT/panel.json, panel.md and panel.png
(pipeline/bench_panel_outputs.py).
"""

from __future__ import annotations

import dataclasses
import re
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path

import yaml

from . import runs
from .bench import BenchPlan, BenchSpec, bench_folder, default_out, failed_presets, plan_bench, run_bench
from .bench_panel_outputs import PANEL_FILES, write_panel
from .errors import PipelineError

SCENE_KEYS = ("input", "name", "views", "view_strategy", "view_indices", "set")
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
"""A scene's name is its folder in OUT: letters, digits, '.', '_' and '-', not starting with a dot."""


@dataclass
class PanelScene:
    """One scene of a panel: its name (its folder in OUT), its input and the run options its presets
    share (the command line's, then the entry's own)."""

    name: str
    input: Path
    options: runs.RunOptions


@dataclass
class PanelItem:
    """One (scene, budget) of a panel: its bench folder relative to OUT, and its checked bench."""

    scene: PanelScene
    budget: float
    folder: str
    plan: BenchPlan


def scene_name(source: Path) -> str:
    """The default name of a scene: the name `bench` gives its default output folder."""
    return default_out(source).name.removesuffix("_bench")


def _whole(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _scene_of(entry, where: str, base: Path, common: runs.RunOptions) -> PanelScene:
    """The scene of one `scenes:` entry (`where`: the file and the entry, for the messages)."""
    if not isinstance(entry, dict):
        raise PipelineError(f"{where}: is {entry!r}, not a mapping", "write each scene as - {input: PATH, ...}")
    bad = [k for k in entry if k not in SCENE_KEYS]
    if bad:
        raise PipelineError(f"{where}: unknown key '{bad[0]}'", f"a scene takes: {', '.join(SCENE_KEYS)}")
    if entry.get("input") in (None, ""):
        raise PipelineError(f"{where}: has no 'input'", "give every scene its input: - {input: PATH}")
    source = Path(str(entry["input"])).expanduser()
    source = source if source.is_absolute() else base / source
    opts = dataclasses.replace(common, view_indices=list(common.view_indices), sets=list(common.sets))
    if entry.get("views") is not None:
        if not _whole(entry["views"]) or entry["views"] < 1:
            raise PipelineError(f"{where}: views is {entry['views']!r}", "give a whole number of views, e.g. views: 8")
        opts.views = entry["views"]
    if entry.get("view_strategy") is not None:
        if entry["view_strategy"] not in runs.VIEW_STRATEGIES:
            raise PipelineError(
                f"{where}: view_strategy is {entry['view_strategy']!r}",
                f"use one of: {', '.join(runs.VIEW_STRATEGIES)}",
            )
        opts.view_strategy = entry["view_strategy"]
    if entry.get("view_indices") is not None:
        indices = entry["view_indices"]
        if not isinstance(indices, list) or not indices or not all(_whole(i) for i in indices):
            raise PipelineError(
                f"{where}: view_indices is {indices!r}", "write a list of indices, e.g. view_indices: [26, 86, 2]"
            )
        opts.view_indices = list(indices)
    if entry.get("set") is not None:
        sets = entry["set"]
        if not isinstance(sets, list) or not all(isinstance(s, str) and "=" in s for s in sets):
            raise PipelineError(
                f"{where}: set is {sets!r}", "write a list of KEY=VALUE items, e.g. set: [train.max_side=200]"
            )
        opts.sets += sets
    name = entry.get("name")
    name = scene_name(source) if name is None else str(name)
    if not NAME.match(name) or name in PANEL_FILES:
        raise PipelineError(
            f"{where}: name {name!r} cannot be a folder name", "use letters, digits, '.', '_' and '-', e.g. lego-8"
        )
    return PanelScene(name, source, opts)


def load_panel(path: Path, common: runs.RunOptions) -> list[PanelScene]:
    """The scenes of a panel file, each entry checked; every message names the file and the entry."""
    path = Path(path)
    if not path.is_file():
        raise PipelineError(
            f"--panel {path}: {'is not a file' if path.exists() else 'does not exist'}",
            "pass a YAML file with a scenes: list",
        )
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise PipelineError(f"{path}: not valid YAML ({e})", "fix the file") from None
    if not isinstance(data, dict) or "scenes" not in data:
        raise PipelineError(f"{path}: has no 'scenes:' list", "write scenes: [{input: PATH}, ...]")
    bad = [k for k in data if k != "scenes"]
    if bad:
        raise PipelineError(
            f"{path}: unknown top-level key '{bad[0]}'",
            "the file takes scenes: only; presets, budgets and common settings go on the command line",
        )
    if not isinstance(data["scenes"], list) or not data["scenes"]:
        raise PipelineError(f"{path}: the 'scenes:' list is empty", "list at least one scene: - {input: PATH}")
    scenes = [_scene_of(e, f"{path}: scenes[{k}]", path.parent, common) for k, e in enumerate(data["scenes"])]
    names = [s.name for s in scenes]
    for k, name in enumerate(names):
        if name in names[:k]:
            raise PipelineError(
                f"{path}: scenes[{names.index(name)}] and scenes[{k}] are both named '{name}'",
                "give each scene its own name: (it is the scene's folder)",
            )
    return scenes


def plan_panel(
    scenes: list[PanelScene], spec: BenchSpec, budgets: list[float], out: Path, where: str
) -> list[PanelItem]:
    """Every (scene, budget) checked before anything runs, as PanelItems in run order (scene by
    scene, budgets in the given order); `spec` holds the presets and steps every bench shares."""
    items = []
    for scene in scenes:
        if scene.input.is_dir() and out.resolve().is_relative_to(scene.input.resolve()):
            raise PipelineError(
                f"--out {out}: inside the input folder {scene.input} of scene '{scene.name}'",
                "write the panel outside every scene (its files are hashed as the input)",
            )
        for budget in budgets:
            folder = scene.name if len(budgets) == 1 else f"{scene.name}/{budget:g}min"
            one = dataclasses.replace(spec, source=scene.input, budget=budget, options=scene.options)
            try:
                plan = plan_bench(one)
            except PipelineError as e:
                raise PipelineError(f"{where}: scene '{scene.name}': {e.message}", e.hint) from None
            items.append(PanelItem(scene, budget, folder, plan))
    return items


def run_item(item: PanelItem, out: Path) -> dict:
    """One (scene, budget) bench into out/<folder>; its panel record (the bench under "bench").
    Never raises: a failure is recorded with its message and the panel goes on."""
    rec = {
        "scene": item.scene.name,
        "budget_minutes": item.budget,
        "out": item.folder,
        "status": "ok",
        "error": None,
        "bench": None,
    }
    try:
        folder = bench_folder(out / item.folder, item.scene.input)
        rec["bench"] = run_bench(item.plan, folder, out / item.scene.name / "run")
    except Exception as e:  # noqa: BLE001 - one scene's failure, whatever it is, must not stop the panel
        rec["status"] = "failed"
        rec["error"] = (
            str(e) if isinstance(e, PipelineError) else f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=4)}"
        )
        print(f"  {item.folder}: failed: {rec['error'].splitlines()[0]}", flush=True)
    return rec


def cmd_panel(args, budgets: list[float]) -> int:
    """The panel of --panel's scenes (or of INPUT alone) at every budget: plan all, run each, write
    OUT/panel.json, panel.md and panel.png; 1 when a bench or a preset failed."""
    if args.panel and args.input:
        raise PipelineError(
            f"bench: both INPUT ({args.input}) and --panel ({args.panel}) given", "pass one: a scene or a panel"
        )
    common = runs.RunOptions.from_args(args)
    if args.panel:
        panel_file = Path(args.panel).resolve()
        scenes = load_panel(Path(args.panel), common)
        where = str(args.panel)
        out = Path(args.out) if args.out else Path(f"{panel_file.stem}_bench")
    elif args.input:
        source = Path(args.input)
        panel_file, scenes, where = None, [PanelScene(scene_name(source), source, common)], "bench"
        out = Path(args.out) if args.out else default_out(source)
    else:
        raise PipelineError("bench: no scene given", "pass INPUT (a scene) or --panel PANEL.yaml")
    spec = BenchSpec.from_args(args, scenes[0].input, budgets[0])  # each item takes its own scene and budget
    items = plan_panel(scenes, spec, budgets, out, where)
    runs.claim_output_folder(out)
    print(
        f"panel: {len(scenes)} scene(s) x {len(budgets)} budget(s) ({', '.join(f'{b:g}' for b in budgets)} min), "
        f"presets {', '.join(spec.presets)}; {len(items)} benches into {out}",
        flush=True,
    )
    records = []
    for k, item in enumerate(items):
        print(f"\n== {k + 1}/{len(items)}: scene {item.scene.name}, {item.budget:g} min ==", flush=True)
        records.append(run_item(item, out))
    write_panel(out, panel_file, scenes, spec.presets, budgets, records)
    bad = [r["out"] for r in records if r["status"] != "ok" or failed_presets(r["bench"])]
    if bad:
        print(f"error: failed (a bench, or a preset in it): {', '.join(bad)}", file=sys.stderr)
        return 1
    return 0
