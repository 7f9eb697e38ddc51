"""The `rtrf-pipeline bench` verb: its options, and the choice between one scene's bench
(pipeline/bench.py) and a panel of scenes and budgets (pipeline/bench_panel.py)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from . import runs
from .bench import DEFAULT_EVAL_EVERY, DEFAULT_PRESETS, BenchSpec, bench_folder, failed_presets, plan_bench, run_bench
from .errors import PipelineError


# -- the options -----------------------------------------------------------------------------------
def add_parser(sub) -> argparse.ArgumentParser:
    b = sub.add_parser(
        "bench",
        help="train several presets for one wall-clock budget each on the same views; "
        "held-out error against time, speed, memory (bench.json, bench.csv, bench.png); "
        "--panel: several scenes at once (panel.json, panel.md, panel.png)",
        description="Writes OUT/bench.json, bench.csv and bench.png (with --panel or several budgets: one such "
        "bench per scene and budget, then OUT/panel.json, panel.md and panel.png); see pipeline/bench.py, "
        "pipeline/bench_panel.py and the README.",
    )
    b.add_argument(
        "input",
        nargs="?",
        default=None,
        help="the scene: a posed dataset, a folder of photos or a video file (as for `run`); or --panel",
    )
    b.add_argument(
        "--panel",
        default=None,
        metavar="PANEL.yaml",
        help="bench every scene of this file instead of one INPUT (a `scenes:` list; see pipeline/bench_panel.py)",
    )
    b.add_argument(
        "--presets",
        default=DEFAULT_PRESETS,
        help=f"comma-separated presets from configs/, in the order they run (default: {DEFAULT_PRESETS})",
    )
    b.add_argument(
        "--budget",
        required=True,
        metavar="MINUTES",
        help="wall-clock training budget of every preset (train.time_budget_s, steps unlimited); schedules "
        "follow it; comma-separated for several (5,20: each scene benched once per budget, as a panel)",
    )
    # the views, --set and the seed apply to every preset (every preset gets the first one's views)
    runs.add_run_options(b, config_file=False, targets=False, time_budget=False)
    b.add_argument(
        "--eval-every",
        type=int,
        default=DEFAULT_EVAL_EVERY,
        metavar="STEPS",
        help="steps between the curve's held-out points (train.eval_every of every preset; "
        "train.log_every is lowered to divide it where needed; default: %(default)s)",
    )
    b.add_argument(
        "--out", default=None, help="output folder (default: ./<SCENE name>_bench, with --panel ./<PANEL name>_bench)"
    )
    b.set_defaults(func=cmd_bench)
    return b


def parse_budgets(text) -> list[float]:
    """--budget's minutes: one number or several, comma-separated, each positive and given once."""
    items = [t.strip() for t in str(text).split(",") if t.strip()]
    budgets = []
    for item in items:
        try:
            value = float(item)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and value > 0):
            raise PipelineError(f"--budget {text}: '{item}' must be a positive number of minutes", "e.g. --budget 5")
        if value in budgets:
            raise PipelineError(f"--budget {text}: {item} minutes twice", "give each budget once")
        budgets.append(value)
    if not budgets:
        raise PipelineError(f"--budget {text!r}: no budget given", "e.g. --budget 5 or --budget 5,20")
    return budgets


def cmd_bench(args) -> int:
    """One scene and one budget: that bench (1 when a preset failed); --panel or several budgets:
    the panel (pipeline/bench_panel.py)."""
    budgets = parse_budgets(args.budget)
    if args.panel or len(budgets) > 1:
        from .bench_panel import cmd_panel  # the panel's modules load only for a panel

        return cmd_panel(args, budgets)
    if args.input is None:
        raise PipelineError("bench: no scene given", "pass INPUT (a scene) or --panel PANEL.yaml")
    spec = BenchSpec.from_args(args, Path(args.input), budgets[0])
    plan = plan_bench(spec)
    bench = run_bench(plan, bench_folder(args.out, spec.source))
    failed = failed_presets(bench)
    if failed:
        print(f"error: preset(s) failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0
