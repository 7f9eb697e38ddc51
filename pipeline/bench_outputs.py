"""What `rtrf-pipeline bench` writes besides bench.json: bench.csv, bench.png, the notes on how
comparable the presets' figures are, and the summary table it prints."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

CSV_COLUMNS = [
    "preset",
    "kind",
    "seconds",
    "step",
    "heldout_psnr",
    "heldout_ssim",
    "train_psnr",
    "rays_per_s",
    "samples_per_ray",
]


def finite(obj, notes: list[str], where: str = ""):
    """obj with every NaN or infinite float replaced by None, each replacement noted."""
    if isinstance(obj, float) and not math.isfinite(obj):
        notes.append(f"{where or 'value'}: {obj} written as null")
        return None
    if isinstance(obj, dict):
        return {k: finite(v, notes, f"{where}.{k}" if where else str(k)) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v, notes, f"{where}[{i}]") for i, v in enumerate(obj)]
    return obj


def csv_rows(results: list[dict]) -> list[dict]:
    rows = []
    for r in results:
        if r["status"] != "ok":
            continue
        last = 0.0
        for p in r["curve"]["points"]:
            rows.append(
                {
                    "preset": r["preset"],
                    "kind": "log",
                    "seconds": p["seconds"],
                    "step": p["step"],
                    "heldout_psnr": p["heldout_psnr"],
                    "heldout_ssim": None,
                    "train_psnr": p["train_psnr"],
                    "rays_per_s": p["rays_per_s"],
                    "samples_per_ray": p["samples_per_ray"],
                }
            )
            last = max(last, p["seconds"] or 0.0)
        seconds = r["train_seconds"]
        rows.append(
            {
                "preset": r["preset"],
                "kind": "final",
                "seconds": max(seconds, last) if seconds is not None else None,
                "step": r["steps"],
                "heldout_psnr": r["final"]["psnr"],
                "heldout_ssim": r["final"]["ssim"],
                "train_psnr": r["final_train_psnr"],
                "rays_per_s": r["rays_per_s"],
                "samples_per_ray": r["samples_per_ray"],
            }
        )
    return rows


def write_csv(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        w.writeheader()
        for row in rows:
            w.writerow({k: ("" if row.get(k) is None else row[k]) for k in CSV_COLUMNS})


def plot_curves(ax, bench: dict) -> tuple[str | None, str | None]:
    """Each finished preset's held-out curve (PSNR, dB, against training seconds) and its final
    evaluation (a star) on `ax`, coloured by its place in the preset list, with the budget as a
    dashed line and the axis labels; what the curve and the star measure (None: no preset finished)."""
    colors = [f"C{i}" for i in range(10)]
    curve_desc = final_desc = None
    for i, r in enumerate(bench["results"]):
        if r["status"] != "ok" or r.get("same_as"):  # a twin's curve is its earlier preset's
            continue
        c = colors[i % len(colors)]
        pts = [
            (p["seconds"], p["heldout_psnr"])
            for p in r["curve"]["points"]
            if p["seconds"] is not None and p["heldout_psnr"] is not None
        ]
        final = r["final"]["psnr"]
        twins = [q["preset"] for q in bench["results"] if q.get("same_as") == r["preset"]]
        label = " = ".join([r["preset"], *twins]) + (
            f" (final {final:.2f} dB)" if final is not None else " (final: not measured)"
        )
        if pts:
            ax.plot(*zip(*pts), "-o", color=c, ms=4, label=label)
            label = None
        if final is not None and r["train_seconds"] is not None:
            ax.plot([r["train_seconds"]], [final], "*", color=c, ms=15, mec="black", mew=0.6, label=label)
        curve_desc = f"{r['curve']['n_views']} held-out views at ≤{r['curve']['max_side']} px, during training"
        sizes = {tuple(q["final"]["image_size"] or ()) for q in bench["results"] if q["status"] == "ok"}
        size = "{}x{} px".format(*next(iter(sizes))) if len(sizes) == 1 and all(sizes) else "the training resolution"
        final_desc = f"final evaluation: {r['final']['n_views']} held-out views at {size}"
    ax.axvline(bench["budget_s"], color="grey", ls="--", lw=1)
    ax.set_xlabel("training wall time (s)")
    ax.set_ylabel("held-out PSNR (dB)")
    return curve_desc, final_desc


def write_plot(path: Path, bench: dict) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    fig = Figure(figsize=(11, 5), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    curve_desc, final_desc = plot_curves(ax, bench)
    m = bench["machine"]
    threads = sorted({r["torch_threads"] for r in bench["results"] if r["status"] == "ok"}) or [
        m["torch_threads_default"]
    ]
    hw = m["gpu"] or f"{m['cpu']}, torch threads {'/'.join(map(str, threads))}"
    ax.set_title(
        f"{Path(bench['scene']).name}: {bench['budget_minutes']:g} min per preset; {hw}\n"
        f"torch {m['torch']}, {m['date']}",
        fontsize=9,
    )
    handles, labels = ax.get_legend_handles_labels()
    if curve_desc:
        handles += [
            Line2D([], [], color="black", marker="o", ms=4, label=curve_desc),
            Line2D([], [], color="black", marker="*", ms=12, ls="", label=final_desc),
            Line2D([], [], color="grey", ls="--", label="budget"),
        ]
        ax.legend(handles=handles, fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)
    else:
        ax.text(0.5, 0.5, "no preset finished", transform=ax.transAxes, ha="center")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)


def comparability_notes(results: list[dict], plans: list[dict]) -> list[str]:
    notes = []
    ok = [r for r in results if r["status"] == "ok"]
    if len({json.dumps(r["views"]["train"]) for r in ok}) > 1:
        notes.append(
            "the presets trained on different views: " + "; ".join(f"{r['preset']}: {r['views']['train']}" for r in ok)
        )
    sides = {p["name"]: p["config"].train.max_side for p in plans}
    if len(set(sides.values())) > 1:
        notes.append(
            "the presets train, and are finally evaluated, at different resolutions (train.max_side "
            + ", ".join(f"{k} {v}" for k, v in sides.items())
            + "); pass --set train.max_side=N to compare at one resolution"
        )
    devices = {r["device"] for r in ok}
    if len(devices) > 1:
        notes.append(f"the presets ran on different devices: {sorted(map(str, devices))}")
    return notes + [twin_note(p) for p in plans if p["same_as"]]


def twin_note(plan: dict) -> str:
    """Why a preset of the bench's plan (bench.plan_presets) was not trained: it trains as `same_as`,
    whose channel curriculum the plan decided as `same_why` says."""
    return (
        f"{plan['name']} trains exactly as {plan['same_as']} on this bench ({plan['same_as']}'s channel "
        f"curriculum: {plan['same_why']}): not trained again, its figures are {plan['same_as']}'s"
    )


def number_cell(v, fmt: str) -> str:
    """`v` in format `fmt`, or "-" where it was not measured (None or not a number)."""
    return format(v, fmt) if isinstance(v, (int, float)) else "-"


def summary_table(results: list[dict]) -> str:
    head = (
        f"  {'preset':20s} {'steps':>6s} {'train s':>8s} {'PSNR dB':>8s} {'SSIM':>6s} {'rays/s':>8s} "
        f"{'smp/ray':>7s} {'params':>11s} {'peak MB':>8s}"
    )
    lines = [head]
    f = number_cell
    for r in results:
        if r["status"] != "ok":
            lines.append(f"  {r['preset']:20s} failed: {r['error']}")
            continue
        if r.get("same_as"):
            lines.append(f"  {r['preset']:20s} the same configuration as {r['same_as']}: its figures")
            continue
        lines.append(
            f"  {r['preset']:20s} {f(r['steps'], '6d')} {f(r['train_seconds'], '8.1f')} "
            f"{f(r['final']['psnr'], '8.2f')} {f(r['final']['ssim'], '6.3f')} {f(r['rays_per_s'], '8.0f')} "
            f"{f(r['samples_per_ray'], '7.1f')} {f(r['parameters']['final'], '11,d')} {f(r['peak_rss_mb'], '8.0f')}"
        )
    return "\n".join(lines)
