"""Held-out PSNR against training time for finished runs, on one figure:
`python benchmarks/run_curves.py OUT.png LABEL=RUN [LABEL=RUN ...]`.

RUN is a `rtrf-pipeline run` output folder with train/ and evaluate/, or a preset folder of a
bench (`OUT/presets/PRESET`, which holds the same files side by side): the curve is the training
log's held-out PSNR (train.eval_views views at train.eval_max_side, against the training clock,
log evaluations excluded), the star the final evaluation of evaluate/metrics.json at the end of
training. Prints each run's points as CSV lines (label, seconds, PSNR) for BENCHMARKS.md.
"""

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from pipeline.handoffs import Metrics, TrainSummary  # noqa: E402


def _file(run: Path, stage: str, name: str) -> Path:
    """run/stage/name for a run folder, run/name for a bench's preset folder."""
    return run / stage / name if (run / stage / name).is_file() else run / name


def main(out: Path, runs: list[tuple[str, Path]]) -> None:
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for label, run in runs:
        records = [json.loads(line) for line in _file(run, "train", "train_log.jsonl").read_text().splitlines()]
        pts = [(r["wall_s"], r["heldout_psnr"]) for r in records if r.get("heldout_psnr") is not None]
        metrics = Metrics.load(_file(run, "evaluate", Metrics.FILE))
        train = TrainSummary.load(_file(run, "train", TrainSummary.FILE))
        psnr = metrics.mean["psnr"]
        (line,) = ax.plot(*zip(*pts), "-o", ms=4, label=f"{label}: log subset")
        ax.plot(
            [train.train_seconds],
            [psnr],
            "*",
            ms=14,
            color=line.get_color(),
            mec="black",
            mew=0.6,
            label=f"{label}: {metrics.n_views} test views, {psnr:.2f} dB",
        )
        for s, p in pts:
            print(f"{label},{s:.0f},{p:.2f}")
        print(f"{label},final {train.train_seconds:.0f},{psnr:.2f}")
    ax.set_xlabel("training time (s)")
    ax.set_ylabel("held-out PSNR (dB)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    main(Path(sys.argv[1]), [(a.split("=", 1)[0], Path(a.split("=", 1)[1])) for a in sys.argv[2:]])
