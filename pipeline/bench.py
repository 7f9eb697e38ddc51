"""`rtrf-pipeline bench`: held-out error against run time for several presets on one scene (the verb's
options: pipeline/bench_cli.py; several scenes and budgets in one command: pipeline/bench_panel.py).

Every preset trains on the same views for the same wall-clock budget (`--time-budget`, so each
run ends with a finished model), then the evaluate stage scores it on every held-out view. Each
preset runs as its own process (`python -m pipeline.cli run ...`), so its peak resident memory is
its own (read from the kernel when the process ends, `os.wait4`), and a crash in one preset does not
stop the others. All presets share one pipeline output folder, OUT/run: what they have in common
(ingest, structure from motion, frame, views) is computed once and reused from its cache; train and
evaluate are always re-run (`--force train,evaluate`), so every figure is measured by this bench.
Every preset takes the first preset's ingest, poses, frame and views settings, seed, and held-out
measurement settings (SHARED_SECTIONS, PINNED_KEYS; its own model and training settings stay), so
all use the same images, poses and views, and structure from motion runs once. For photos and video
the shared stages run first in a process of their own ("prepare"), so that structure from motion is
neither timed nor counted in the first preset's peak memory. A preset whose run would train exactly
as an earlier one's (`trained_as`: at a time budget the plan leaves the channel curriculum out, so
`rtrf-no-curriculum` trains as `rtrf`) is not trained again: its record is the earlier one's under
its own name, marked `same_as`, with a note saying why.

Outputs in OUT (default `./<SCENE name>_bench`):

- bench.json: the machine, the common settings and one record per preset (curve, final evaluation,
  rays/s, samples per ray, parameters, peak memory, per-stage seconds); non-finite numbers are
  written as null with a line in "notes".
- bench.csv: one row per preset and training-log point (kind "log") plus one row per preset for the
  final evaluation (kind "final"); columns CSV_COLUMNS, empty cells where a value was not measured.
- bench.png: held-out PSNR against training wall time, every preset on one figure; the curve is
  the training log's small held-out subset, the star at its end the full evaluation.
- presets/<preset>/: the preset's run.log (everything its process printed) and copies of its
  train.json, train_log.jsonl, metrics.json, views.json, state.json and config.yaml.
- run/: the shared pipeline output folder (cache; its stage links point at the last preset's entries).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

from . import runs
from .bench_collect import CURVE_WHAT, FINAL_WHAT, collect
from .bench_outputs import (
    CSV_COLUMNS,
    comparability_notes,
    csv_rows,
    finite,
    summary_table,
    twin_note,
    write_csv,
    write_plot,
)
from .errors import PipelineError
from .machine import load_average, machine_info
from .runs import RunOptions, build_config
from .stages.needs import curriculum_for

FORMAT = "rtrf-bench-v1"
DEFAULT_PRESETS = "rtrf,rtrf-paper,coord-mlp"
DEFAULT_EVAL_EVERY = 50
SHARED_SECTIONS = ("ingest", "poses", "frame", "views")
"""Config sections every preset takes from the first one (after --set and the view options): the same
images, poses, scene frame and training views for all, and one structure from motion to share."""
PINNED_KEYS = ("seed", "train.eval_views", "train.eval_max_side", "train.eval_stride", "evaluate.every")
"""... and these keys, so that every preset is measured on the same held-out views."""
PACKAGE_ROOT = Path(__file__).resolve().parent.parent
SECONDS_WHAT = (
    "training wall time on the trainer's clock, the one the budget runs on: every step, "
    "grid upsample and occupancy update; not the log's held-out renders (eval_s in the log), "
    "loading, checkpoint writes or the evaluate stage"
)


DEFINITIONS = {
    "seconds": SECONDS_WHAT,
    "curve": CURVE_WHAT,
    "final": FINAL_WHAT,
    "rays_per_s": "training rays per second of step time, mean over the log's windows (train.json)",
    "samples_per_ray": "samples evaluated per training ray, mean over the log's windows",
    "parameters": "initial: at the start of training; final: the trained model (after grid upsamples)",
    "peak_rss_mb": "peak resident set size of the preset's process (python, torch, data and "
    "every stage it ran), MB; GPU memory is not included",
    "stages": "seconds each stage took when its cache entry was built; action ran or reused",
    "csv": "bench.csv columns " + ", ".join(CSV_COLUMNS) + ": kind log = a training-log point "
    "(heldout_psnr only where the log measured it), kind final = the final evaluation",
}
"""What each figure of bench.json is (written into it)."""


# -- the bench's plan ------------------------------------------------------------------------------
def _presets(text: str) -> list[str]:
    names = [s.strip() for s in (text or "").split(",") if s.strip()]
    if not names:
        raise PipelineError("--presets is empty", "list presets, e.g. --presets rtrf,coord-mlp")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise PipelineError(f"--presets lists '{dup[0]}' twice", "give each preset once")
    return names


@dataclass
class BenchSpec:
    """One single-scene bench: the scene; the presets in the order they run (the first one's shared
    settings are every preset's); the training budget in minutes; the run options every preset
    shares (views, view strategy and indices, seed, --set items; never a preset or a time budget);
    the steps between the curve's held-out points."""

    source: Path
    presets: list[str]
    budget: float
    options: RunOptions
    eval_every: int = DEFAULT_EVAL_EVERY

    @classmethod
    def from_args(cls, args, source: Path, budget: float) -> BenchSpec:
        return cls(Path(source), _presets(args.presets), budget, RunOptions.from_args(args), args.eval_every)


@dataclass
class BenchPlan:
    """A checked BenchSpec: the input's kind, each preset's plan (`plan_presets`) and the pins."""

    spec: BenchSpec
    kind: str
    plans: list[dict]
    pinned: dict


def base_options(spec: BenchSpec) -> RunOptions:
    """The run options every preset shares: the spec's view options, --set items and seed, and the
    budget as the time budget."""
    return replace(spec.options, time_budget=spec.budget)


def _get(cfg, key: str):
    obj = cfg
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def _fmt(value) -> str:
    """A config value as `--set` reads it back (YAML)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return json.dumps(list(value))
    return str(value)


def pins(first, eval_every: int) -> dict:
    """Key -> value every preset gets: the first preset's shared sections and measurement keys."""
    out = {k: _get(first, k) for k in PINNED_KEYS}
    for section in SHARED_SECTIONS:
        for f in dataclasses.fields(getattr(first, section)):
            out[f"{section}.{f.name}"] = getattr(getattr(first, section), f.name)
    out["train.eval_every"] = eval_every
    return out


def plan_presets(spec: BenchSpec) -> tuple[list[dict], dict]:
    """Each preset's run options and effective config (the user's --set items, then the pinned keys
    where the preset differs), all validated before anything runs; and the pins."""
    names = spec.presets
    base = base_options(spec)
    if spec.eval_every is None or spec.eval_every < 1:
        raise PipelineError(
            f"--eval-every {spec.eval_every}: must be a whole number of steps, at least 1", "e.g. --eval-every 50"
        )
    pinned = pins(build_config(replace(base, preset=names[0])), spec.eval_every)
    plans = []
    for name in names:
        own = build_config(replace(base, preset=name))
        extra = [f"{k}={_fmt(v)}" for k, v in pinned.items() if _get(own, k) != v]
        cfg = build_config(replace(base, preset=name, sets=base.sets + extra))
        if cfg.train.eval_every % cfg.train.log_every:
            extra.append(f"train.log_every={math.gcd(cfg.train.log_every, cfg.train.eval_every)}")
            cfg = build_config(replace(base, preset=name, sets=base.sets + extra))
        wrong = [k for k, v in pinned.items() if _get(cfg, k) != v]
        if wrong:  # a value that does not survive the round trip through --set
            raise PipelineError(
                f"preset {name}: cannot set {wrong[0]} to {pinned[wrong[0]]!r} like the first preset",
                f"pass --set {wrong[0]}=VALUE",
            )
        trains, why = trained_as(cfg)
        twin = next((p for p in plans if p["trains"] == trains), None)
        plans.append(
            {
                "name": name,
                "config": cfg,
                "options": replace(base, preset=name, sets=base.sets + extra),
                "bench_sets": extra,
                "trains": trains,
                "curriculum": why,
                "same_as": twin["name"] if twin else None,
                "same_why": twin["curriculum"] if twin else None,
            }
        )
    return plans, pinned


def trained_as(cfg) -> tuple[dict, str]:
    """What a run of `cfg` trains and evaluates with once the plan has made the one choice it makes
    from the configuration alone, the channel curriculum (pipeline/stages/needs.py): the config as a
    dict, and that choice's reason. Two presets with equal dicts run the same method on the bench
    (under the curriculum rule, at a time budget, `rtrf` and `rtrf-no-curriculum`)."""
    model, why = curriculum_for(cfg.model, cfg.train.iters, cfg.train.curriculum)
    return replace(cfg, model=model).to_dict(), why


def _child_argv(source: Path, run_dir: Path, plan: dict, outputs: list[str], force: list[str]) -> list[str]:
    opts = replace(plan["options"], outputs=outputs, force=force)
    return ["run", str(source), "--out", str(run_dir), *opts.to_argv()]


# -- one process per preset -------------------------------------------------------------------------
def run_child(argv: list[str], log_path: Path, label: str) -> dict:
    """Run `python -m pipeline.cli ARGV`, its output into log_path (stage lines echoed); returns
    returncode, wall seconds, peak resident set size (MB) and the error line when it failed."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join([str(PACKAGE_ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    cmd = [sys.executable, "-m", "pipeline.cli", *argv]
    t0 = time.time()
    peak_mb = None
    tail: list[str] = []
    with open(log_path, "w") as log:
        log.write("$ " + shlex.join(cmd) + "\n")
        log.flush()
        proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True, errors="replace", bufsize=1
        )
        try:
            for line in proc.stdout:
                log.write(line)
                shown = line.rstrip("\n").split("\r")[-1].rstrip()
                if shown:
                    tail = (tail + [shown])[-40:]
                if shown.startswith("[") or shown.startswith("error:"):
                    print(f"  {label}: {shown}", flush=True)
            proc.stdout.close()
            if hasattr(os, "wait4"):
                _, status, usage = os.wait4(proc.pid, 0)
                proc.returncode = os.waitstatus_to_exitcode(status)
                # ru_maxrss: kilobytes on Linux, bytes on macOS
                peak_mb = usage.ru_maxrss / (1024 * 1024 if sys.platform == "darwin" else 1024)
            else:
                proc.wait()
        except BaseException:
            if proc.returncode is None:
                proc.terminate()
                proc.wait()
            raise
    error = None
    if proc.returncode != 0:
        errors = [t for t in tail if t.startswith("error:")]
        error = errors[-1] if errors else (tail[-1] if tail else f"exit status {proc.returncode}")
    return {
        "command": shlex.join(["rtrf-pipeline", *argv]),
        "returncode": proc.returncode,
        "process_seconds": round(time.time() - t0, 2),
        "peak_rss_mb": round(peak_mb, 1) if peak_mb is not None else None,
        "error": error,
    }


# -- the command ----------------------------------------------------------------------------------
def default_out(source: Path) -> Path:
    src = source.resolve()
    return Path(f"{src.stem if src.is_file() else src.name}_bench")


def bench_folder(out: Path | None, source: Path) -> Path:
    """The bench's output folder (`out`, else next to the input), outside the input and claimed."""
    out = Path(out) if out else default_out(source)
    if source.is_dir() and out.resolve().is_relative_to(source.resolve()):
        raise PipelineError(
            f"--out {out}: inside the input folder {source}",
            "write the bench outside the scene (its files are hashed as the input)",
        )
    runs.claim_output_folder(out)
    out.mkdir(parents=True, exist_ok=True)
    return out


def _prepare(source: Path, run_dir: Path, plan: dict, out: Path) -> dict:
    """Run the stages every preset shares (ingest, poses, frame, views) once, with `plan`'s settings."""
    print(f"prepare: the shared stages (ingest, poses, frame, views) with {plan['name']}'s settings", flush=True)
    prepare = run_child(_child_argv(source, run_dir, plan, ["views"], []), out / "prepare.log", "prepare")
    if prepare["returncode"] != 0:
        raise PipelineError(f"prepare failed: {prepare['error']}", f"see {out / 'prepare.log'}")
    return prepare


def _run_preset(plan: dict, source: Path, run_dir: Path, out: Path, stage_names: list[str]) -> dict:
    """Train and evaluate one preset in a child process; its bench.json record, printed in a line."""
    name = plan["name"]
    dest = out / "presets" / name
    dest.mkdir(parents=True, exist_ok=True)
    child = run_child(_child_argv(source, run_dir, plan, ["evaluate"], ["train", "evaluate"]), dest / "run.log", name)
    record = {
        "preset": name,
        "status": "ok" if child["returncode"] == 0 else "failed",
        **child,
        "bench_sets": plan["bench_sets"],
        "log": str((dest / "run.log").relative_to(out)),
    }
    if child["returncode"] == 0:
        record.update(collect(run_dir, dest, plan["config"], stage_names, child))
        fin = record["final"]
        print(
            f"  {name}: {record['steps']} steps in {record['train_seconds']} s, held-out PSNR "
            f"{fin['psnr'] if fin['psnr'] is None else round(fin['psnr'], 2)} dB, peak {record['peak_rss_mb']} MB",
            flush=True,
        )
    else:
        print(f"  {name}: failed ({child['error']}); see {dest / 'run.log'}", flush=True)
    return record


def _twin_record(plan: dict, twin: dict) -> dict:
    """The record of a preset that trains exactly as an earlier one on this bench (`plan_presets`'
    same_as): not trained again, the earlier preset's figures under its own name, marked same_as."""
    print(f"  {twin_note(plan)}", flush=True)
    return {**twin, "preset": plan["name"], "same_as": twin["preset"], "bench_sets": plan["bench_sets"]}


def _write_bench(out: Path, bench: dict) -> dict:
    """bench.json (non-finite numbers replaced and noted), bench.csv and bench.png; the summary
    table, the notes and the files printed; the bench as written."""
    nan_notes: list[str] = []
    bench = finite(bench, nan_notes)
    bench["notes"] += nan_notes
    (out / "bench.json").write_text(json.dumps(bench, indent=1, allow_nan=False))
    write_csv(out / "bench.csv", csv_rows(bench["results"]))
    write_plot(out / "bench.png", bench)
    print("\n" + summary_table(bench["results"]))
    for line in bench["notes"]:
        print(f"  note: {line}")
    for f in ("bench.json", "bench.csv", "bench.png"):
        print(f"  output: {out / f}")
    return bench


def plan_bench(spec: BenchSpec) -> BenchPlan:
    """Check a bench before anything runs: the budget, the input and every preset's configuration."""
    if not (math.isfinite(spec.budget) and spec.budget > 0):
        raise PipelineError(f"--budget {spec.budget}: must be a positive number of minutes", "e.g. --budget 5")
    kind = runs.input_kind(spec.source)
    plans, pinned = plan_presets(spec)
    return BenchPlan(spec, kind, plans, pinned)


def run_bench(plan: BenchPlan, out: Path, run_dir: Path | None = None) -> dict:
    """Prepare the shared stages once (structure from motion only), train and evaluate each preset
    for the budget, then write bench.json, bench.csv and bench.png into the claimed folder `out`;
    the pipeline folder is `run_dir` (default out/run). Returns the bench as written."""
    from .stages import SFM_KINDS, STAGE_NAMES

    spec, kind, plans = plan.spec, plan.kind, plan.plans
    sfm = kind in SFM_KINDS
    stage_names = [n for n in STAGE_NAMES[: STAGE_NAMES.index("evaluate") + 1] if sfm or n != "poses"]
    run_dir = run_dir or out / "run"
    source_arg = spec.source.resolve()
    machine = machine_info()
    names = [p["name"] for p in plans]
    print(
        f"bench: {', '.join(names)} on {spec.source} ({kind}), {spec.budget:g} min of training each; "
        f"{machine['cpu']}, {machine['torch_threads_default']} torch threads"
        + (f", GPU {machine['gpu']}" if machine["gpu"] else ""),
        flush=True,
    )
    prepare = _prepare(source_arg, run_dir, plans[0], out) if sfm else None
    results = []
    for k, p in enumerate(plans):
        print(f"preset {k + 1}/{len(plans)}: {p['name']}", flush=True)
        if p["same_as"]:
            results.append(_twin_record(p, next(r for r in results if r["preset"] == p["same_as"])))
            continue
        results.append(_run_preset(p, source_arg, run_dir, out, stage_names))
    notes = comparability_notes(results, plans)
    machine["load_average_end"] = load_average()
    opts = spec.options
    return _write_bench(
        out,
        {
            "format": FORMAT,
            "scene": str(source_arg),
            "input_kind": kind,
            "budget_minutes": float(spec.budget),
            "budget_s": float(spec.budget) * 60,
            "presets": names,
            "machine": machine,
            "common": {
                "views": opts.views,
                "view_strategy": opts.view_strategy,
                "view_indices": ",".join(map(str, opts.view_indices)) or None,
                "seed": opts.seed,
                "sets": list(opts.sets),
                "eval_every": spec.eval_every,
                "pinned": plan.pinned,
            },
            "definitions": DEFINITIONS,
            "prepare": prepare,
            "results": results,
            "notes": notes,
        },
    )


def failed_presets(bench: dict) -> list[str]:
    return [r["preset"] for r in bench["results"] if r["status"] != "ok"]
