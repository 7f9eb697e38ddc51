"""Where a trained model's training samples sit along its rays: `python benchmarks/sample_split.py RUN [TERMINATION]`.

RUN is a finished `rtrf-pipeline run` folder (its train, frame, views and image stage entries).
Draws 8192 of its training rays (seed 0), samples them as training does (per-ray jitter, the
occupancy grid, early termination at TERMINATION, default the trainer's), and prints the samples
per ray split by the transmittance T in front of each: in front of the surface (T > 0.99), in it
(0.01 <= T <= 0.99) and behind it (T < 0.01). The model's grid is the one refined after training,
so the counts are those of the last steps, a little under the training log's."""

import sys
from dataclasses import replace
from pathlib import Path

import torch
from finished_run import load_run

from rtrf.render import ray_weights
from rtrf.trainer import TrainConfig


def main(run: Path, termination: float) -> None:
    loaded = load_run(run)
    model, bank = loaded.model, loaded.bank
    idx = torch.randint(0, bank.origins.shape[0], (8192,), generator=torch.Generator().manual_seed(0))
    sampler = replace(model.sampler.jittered(torch.Generator().manual_seed(0)), termination=termination)
    with torch.no_grad():
        w, _, delta = ray_weights(model.field, bank.batch(idx), sampler)
    held = delta > 0
    front_t = 1 - w.cumsum(1) + w  # the transmittance in front of each slot
    split = {
        "in front (T > 0.99)": held & (front_t > 0.99),
        "in the surface": held & (front_t <= 0.99) & (front_t >= 0.01),
        "behind (T < 0.01)": held & (front_t < 0.01),
    }
    print(f"termination {termination:g}: {held.sum(1).float().mean():.2f} samples per ray")
    for name, mask in split.items():
        print(f"  {name}: {mask.sum(1).float().mean():.2f}")


if __name__ == "__main__":
    main(Path(sys.argv[1]), float(sys.argv[2]) if len(sys.argv) > 2 else TrainConfig().termination)
