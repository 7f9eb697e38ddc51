"""A trained run's held-out figures with its occupancy grid as trained and refined for rendering:
`python benchmarks/refined_occupancy.py RUN EVERY MAX_SIDE OUT`.

RUN: a run's output folder whose model.pt holds the training grid (one trained before the train
stage refined its grid; refining a refined grid doubles its cells once more).
Copies RUN/train to OUT/as-trained and OUT/refined, refines the latter (at alpha 1e-2, the default
`train.occupancy_threshold`), and runs the evaluate stage's own function on every EVERY-th held-out
view at MAX_SIDE pixels for both: their PSNR / SSIM and seconds per view, printed and in
OUT/*/evaluate/metrics.json."""

import shutil
import sys
import time
from pathlib import Path

from pipeline.config import EvaluateConfig
from pipeline.stages.evaluate import EvaluateStageConfig, run_evaluate
from rtrf.model import load_model, save_model


def main(run: Path, every: int, side: int, out: Path) -> None:
    shutil.rmtree(out, ignore_errors=True)
    cfg = EvaluateStageConfig(EvaluateConfig(every=every, save_renders=False), "cpu", side)
    images = run / "poses" if (run / "poses").exists() else run / "ingest"  # the stage's image entry
    for name in ("as-trained", "refined"):
        entry = out / name / "train"
        entry.mkdir(parents=True)
        for f in (run / "train").iterdir():
            if f.is_file():
                shutil.copy(f, entry / f.name)
        if name == "refined":
            model, extra = load_model(entry / "model.pt")
            t0 = time.perf_counter()
            print(f"{model.refine_occupancy(1e-2)} in {time.perf_counter() - t0:.1f} s")
            save_model(entry / "model.pt", model, extra)
        (out / name / "evaluate").mkdir()
        print(name, run_evaluate(entry, run / "frame", run / "views", images, out / name / "evaluate", cfg, print))


if __name__ == "__main__":
    main(Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), Path(sys.argv[4]))
