"""The command budget's render rate against a real render: `python benchmarks/budget_probe.py RUN`.

RUN is a finished `rtrf-pipeline run` folder (its train, frame, views and image stage entries).
Prints the seconds per ray that `pipeline.stages.budget.Rates.measure` reads from the training
rays of the trained model (twice: the first run of this process also pays its kernels' first
calls), and the seconds per ray of three held-out views rendered at the training resolution
through `SceneModel.render_camera`, as the evaluate stage renders them."""

import sys
import time
from pathlib import Path

from finished_run import load_run

from pipeline.stages.budget import CommandClock, Rates
from rtrf.cameras import pixel_count, views_at


def main(run: Path) -> None:
    loaded = load_run(run)
    model, cams, views, side = loaded.model, loaded.cams, loaded.views, loaded.side
    probe = CommandClock(0.0, 0.0, {}, model, loaded.bank)
    for k in range(2):
        rates = Rates.measure(model, probe.rays, probe.points)
        print(f"probe {k + 1}: {rates.per_ray * 1e6:.1f} us per ray, {rates.per_point * 1e6:.2f} us per point")
    held = views.heldout_index[:3]
    shown = views_at(cams, held, side)
    t0 = time.perf_counter()
    for i in range(len(held)):
        model.render_camera(shown, i)
    rays = pixel_count(shown)
    print(f"{len(held)} held-out views: {(time.perf_counter() - t0) / rays * 1e6:.1f} us per ray")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
