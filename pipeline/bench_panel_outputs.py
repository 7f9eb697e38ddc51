"""What a bench panel writes into OUT: panel.json (every bench's per-preset figures and the
verdicts), panel.md (one table per scene and budget, then the summary) and panel.png (one
PSNR-against-time subplot per scene and budget).

The verdict of a (scene, budget): the best preset (highest final held-out PSNR; a tie goes to the
preset listed first), and for every other preset X whether the first preset (the default under
test) is at least as good as X, with the gap default - X in dB; a gap is not measured where either
preset failed or has no final PSNR. A preset that trains exactly as an earlier one on the bench
(`bench.trained_as`) carries that one's figures and says so in both tables.
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

from .bench import SECONDS_WHAT
from .bench_collect import FINAL_WHAT
from .bench_outputs import finite, number_cell, plot_curves
from .machine import machine_info

FORMAT = "rtrf-bench-panel-v1"
CELL_IN = (6.5, 4.0)
"""Width and height (inches) of one scene's subplot in panel.png; columns are budgets, rows scenes."""
TITLE_IN = 0.5
"""Height (inches) of panel.png's title band above the subplots."""
DPI = 96
PANEL_FILES = ("panel.json", "panel.md", "panel.png")
"""The panel's own files in OUT (no scene may take one of these names as its folder)."""


def preset_rows(bench: dict | None) -> list[dict]:
    """The figures of each preset of a bench.json, in the bench's preset order (empty: no bench)."""
    rows = []
    for r in (bench or {}).get("results", []):
        ok = r["status"] == "ok"
        rows.append(
            {
                "preset": r["preset"],
                "status": r["status"],
                "error": r.get("error"),
                "psnr": r["final"]["psnr"] if ok else None,
                "ssim": r["final"]["ssim"] if ok else None,
                "steps": r.get("steps") if ok else None,
                "samples_per_ray": r.get("samples_per_ray") if ok else None,
                "train_seconds": r.get("train_seconds") if ok else None,
                "same_as": r.get("same_as"),
            }
        )
    return rows


def verdict(rows: list[dict]) -> dict:
    """The best preset of `rows` (preset_rows; the first is the default) and, for every other preset,
    whether the default is at least as good (final PSNR default >= other) and by how much."""
    measured = [r for r in rows if r["status"] == "ok" and r["psnr"] is not None]
    best = max(measured, key=lambda r: r["psnr"])["preset"] if measured else None  # max keeps the first of a tie
    default = rows[0] if rows else None
    d = default["psnr"] if default and default["status"] == "ok" else None
    versus = []
    for r in rows[1:]:
        x = r["psnr"] if r["status"] == "ok" else None
        missing = [q["preset"] for q, v in ((default, d), (r, x)) if v is None]
        versus.append(
            {
                "preset": r["preset"],
                "psnr": x,
                "gap_db": None if missing else d - x,
                "at_least_as_good": None if missing else d >= x,
                "not_measured": missing,
                "same_as": r.get("same_as"),
            }
        )
    return {"best": best, "default": default["preset"] if default else None, "default_psnr": d, "versus": versus}


def _cell(text: str) -> str:
    """Text safe inside a markdown table cell (one line, no column bars)."""
    return " ".join(str(text).split()).replace("|", "\\|")


def _versus_cell(v: dict) -> str:
    if v["at_least_as_good"] is None:
        return f"not measured ({', '.join(v['not_measured'])} failed or has no PSNR)"
    if v["same_as"]:
        return f"the same configuration as {v['same_as']}"
    return f"{'yes' if v['at_least_as_good'] else '**no**'}, {v['gap_db']:+.2f} dB"


def scene_table(run: dict) -> list[str]:
    """The markdown lines of one (scene, budget): its bench's presets, or its error."""
    lines = [f"## {run['scene']}, {run['budget_minutes']:g} min", ""]
    if run["status"] != "ok":
        return lines + [f"failed: {_cell(run['error'])}", ""]
    lines += [
        f"[bench.json]({run['out']}/bench.json), [bench.png]({run['out']}/bench.png)",
        "",
        "| preset | held-out PSNR (dB) | SSIM | steps | samples per ray | seconds |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in run["presets"]:
        if r["status"] != "ok":
            lines.append(f"| {r['preset']} | failed: {_cell(r['error'])} | | | | |")
            continue
        name = r["preset"] + (f" (the same configuration as {r['same_as']}: its figures)" if r.get("same_as") else "")
        lines.append(
            f"| {name} | {number_cell(r['psnr'], '.2f')} | {number_cell(r['ssim'], '.3f')} | {number_cell(r['steps'], 'd')} "
            f"| {number_cell(r['samples_per_ray'], '.1f')} | {number_cell(r['train_seconds'], '.1f')} |"
        )
    return lines + [""]


def summary_table(panel: dict) -> list[str]:
    """The markdown lines of the summary: per scene and budget, the best preset and the default
    against each other preset."""
    default, others = panel["presets"][0], panel["presets"][1:]
    lines = [
        "| scene | budget (min) | best | "
        + " | ".join([f"{default} PSNR (dB)"] + [f"{default} ≥ {o}" for o in others])
        + " |",
        "| --- | --- | --- | " + " | ".join(["---"] * (1 + len(others))) + " |",
    ]
    for run in panel["runs"]:
        head = f"| {run['scene']} | {run['budget_minutes']:g} | "
        if run["status"] != "ok":
            lines.append(head + f"failed: {_cell(run['error'])} | " + " | ".join([""] * (1 + len(others))) + " |")
            continue
        v = run["verdict"]
        cells = [number_cell(v["default_psnr"], ".2f")] + [_versus_cell(x) for x in v["versus"]]
        lines.append(head + f"{v['best'] or '-'} | " + " | ".join(cells) + " |")
    return lines


def panel_markdown(panel: dict) -> str:
    m = panel["machine"]
    presets = panel["presets"]
    lines = [
        "# Bench panel",
        "",
        f"Presets {', '.join(presets)} (the first, {presets[0]}, is the default under test); budgets "
        f"{', '.join(f'{b:g}' for b in panel['budgets_minutes'])} min of training each; "
        f"{m['gpu'] or m['cpu']}, torch {m['torch']}, {m['date']}.",
        "",
        f"Held-out PSNR and SSIM: {FINAL_WHAT}. Seconds: {SECONDS_WHAT}. "
        "A default at least as good as X: its final PSNR is not below X's; the gap is default - X.",
        "",
        "## Summary",
        "",
        *summary_table(panel),
        "",
    ]
    for run in panel["runs"]:
        lines += scene_table(run)
    return "\n".join(lines)


def write_panel_plot(path: Path, panel: dict, benches: dict) -> None:
    """panel.png: rows scenes, columns budgets; each subplot a bench's curves (bench_outputs.plot_curves).
    `benches`: (scene, budget) -> the bench as written (absent where it failed)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names, budgets = [s["name"] for s in panel["scenes"]], panel["budgets_minutes"]
    fig = Figure(figsize=(CELL_IN[0] * len(budgets), CELL_IN[1] * len(names) + TITLE_IN), dpi=DPI)
    FigureCanvasAgg(fig)
    verdicts = {(r["scene"], r["budget_minutes"]): r for r in panel["runs"]}
    for i, name in enumerate(names):
        for j, budget in enumerate(budgets):
            ax = fig.add_subplot(len(names), len(budgets), i * len(budgets) + j + 1)
            run, bench = verdicts[(name, budget)], benches.get((name, budget))
            if bench is None:
                ax.set_axis_off()
                error = textwrap.fill(str(run["error"]).splitlines()[0], 60)
                ax.text(0.5, 0.5, f"failed:\n{error}", transform=ax.transAxes, ha="center", va="center", fontsize=8)
                ax.set_title(f"{name}, {budget:g} min: failed", fontsize=9)
                continue
            if plot_curves(ax, bench)[0]:
                ax.legend(fontsize=7, loc="lower right")
            else:
                ax.text(0.5, 0.5, "no preset finished", transform=ax.transAxes, ha="center")
            ax.set_title(f"{name}, {budget:g} min; best: {run['verdict']['best'] or '-'}", fontsize=9)
            ax.grid(alpha=0.3)
    m = panel["machine"]
    fig.suptitle(f"held-out PSNR against training time; {m['gpu'] or m['cpu']}, {m['date']}", fontsize=10)
    top = 1 - TITLE_IN / (CELL_IN[1] * len(names) + TITLE_IN)
    fig.tight_layout(rect=(0, 0, 1, top))
    fig.savefig(path)


def write_panel(
    out: Path, panel_file: Path | None, scenes: list, presets: list[str], budgets: list[float], records: list[dict]
) -> dict:
    """panel.json, panel.md and panel.png from the benches' records (bench_panel.run_item); the
    markdown printed, the files listed; the panel as written to panel.json."""
    runs_out, benches = [], {}
    for rec in records:
        rows = preset_rows(rec["bench"])
        runs_out.append(
            {
                **{k: rec[k] for k in ("scene", "budget_minutes", "out", "status", "error")},
                "bench_json": f"{rec['out']}/bench.json" if rec["bench"] else None,
                "presets": rows,
                "verdict": verdict(rows) if rec["status"] == "ok" else None,
            }
        )
        if rec["bench"] is not None:
            benches[(rec["scene"], rec["budget_minutes"])] = rec["bench"]
    notes: list[str] = []
    panel = {
        "format": FORMAT,
        "panel_file": str(panel_file) if panel_file else None,
        "presets": list(presets),
        "default": presets[0],
        "budgets_minutes": [float(b) for b in budgets],
        "machine": machine_info(),
        "scenes": [
            {
                "name": s.name,
                "input": str(s.input.resolve()),
                "views": s.options.views,
                "view_strategy": s.options.view_strategy,
                "view_indices": list(s.options.view_indices),
                "sets": list(s.options.sets),
            }
            for s in scenes
        ],
        "runs": runs_out,
    }
    panel = finite(panel, notes)
    panel["notes"] = notes
    (out / "panel.json").write_text(json.dumps(panel, indent=1, allow_nan=False))
    text = panel_markdown(panel)
    (out / "panel.md").write_text(text + "\n")
    write_panel_plot(out / "panel.png", panel, benches)
    print("\n" + "\n".join(summary_table(panel)))
    for f in PANEL_FILES:
        print(f"  output: {out / f}")
    return panel
