"""A bench preset's record, read from what its finished run left in the shared run folder (train.json,
the training log, metrics.json, views.json, state.json), with copies of those files kept per preset."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from .handoffs import Metrics, TrainSummary, Views
from .machine import default_threads

CURVE_WHAT = (
    "held-out PSNR during training, from train_log.jsonl: mean over train.eval_views held-out "
    "views rendered at train.eval_max_side pixels (longest side; 0: train.max_side), at every train.eval_stride-th "
    "pixel of each row and column, every train.eval_every steps and at the last step"
)
FINAL_WHAT = (
    "evaluate stage (evaluate/metrics.json): mean PSNR and SSIM over every evaluate.every-th "
    "held-out view at the training resolution (train.max_side)"
)


def _read_json(path: Path):
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def _read(handoff, path: Path):
    """A handoff file read as a dataclass, or None where the run did not write it (or wrote it unreadable)."""
    try:
        return handoff.load(path)
    except (OSError, ValueError, TypeError):
        return None


def _log_records(path: Path) -> list[dict]:
    out = []
    try:
        lines = Path(path).read_text().splitlines()
    except OSError:
        return out
    for line in lines:
        try:
            out.append(json.loads(line))
        except ValueError:
            continue
    return out


def _final_parameters(model_path: Path) -> int | None:
    """Parameter count of the trained model (after the grid upsamples; train.json counts them at the start)."""
    try:
        from rtrf.model import load_model

        model, _ = load_model(model_path, "cpu")
    except Exception:  # a missing or foreign file: reported as not measured
        return None
    return int(sum(p.numel() for p in model.parameters()))


def _attr(handoff, name: str):
    """A field of a handoff read by `_read`, None where the file was missing."""
    return None if handoff is None else getattr(handoff, name)


def collect(run_dir: Path, dest: Path, cfg, stage_names: list[str], child: dict) -> dict:
    """A preset's record from the run folder right after its run (before the next preset relinks it)."""
    dest.mkdir(parents=True, exist_ok=True)
    copies = {
        f"train/{TrainSummary.FILE}": TrainSummary.FILE,
        "train/train_log.jsonl": "train_log.jsonl",
        f"evaluate/{Metrics.FILE}": Metrics.FILE,
        f"views/{Views.FILE}": Views.FILE,
        "state.json": "state.json",
        "config.yaml": "config.yaml",
    }
    for src, name in copies.items():
        if (run_dir / src).is_file():
            shutil.copyfile(run_dir / src, dest / name)
    train = _read(TrainSummary, dest / TrainSummary.FILE)
    metrics = _read(Metrics, dest / Metrics.FILE)
    views = _read(Views, dest / Views.FILE)
    state = _read_json(dest / "state.json") or {}
    records = _log_records(dest / "train_log.jsonl")
    steps = [r for r in records if "loss" in r]
    points = [
        {
            "seconds": r.get("wall_s"),
            "step": r.get("step"),
            "progress": r.get("progress"),
            "heldout_psnr": r.get("heldout_psnr"),
            "train_psnr": r.get("psnr"),
            "rays_per_s": r.get("rays_per_s"),
            "samples_per_ray": r.get("samples_per_ray"),
        }
        for r in steps
    ]
    events = [{"seconds": r.get("wall_s"), "step": r.get("step"), "event": r["event"]} for r in records if "event" in r]
    notes = []
    if any(str(e["event"]).startswith("resumed") for e in events):
        notes.append(
            "training resumed from the checkpoint of an interrupted run: peak memory and process "
            "time cover the resumed part only"
        )
    mean = (metrics.mean if metrics else None) or {}
    threads = cfg.train.threads
    return {
        "train_seconds": _attr(train, "train_seconds"),
        "steps": _attr(train, "steps"),
        "rays_per_s": _attr(train, "rays_per_s"),
        "samples_per_ray": _attr(train, "samples_per_ray"),
        "parameters": {
            "initial": _attr(train, "parameters"),
            "final": _final_parameters(run_dir / "train" / "model.pt"),
        },
        "peak_rss_mb": child["peak_rss_mb"],
        "device": _attr(train, "device"),
        "torch_threads": threads if threads > 0 else default_threads(),
        "image_size": _attr(train, "image_size"),
        "final_train_psnr": _attr(train, "final_train_psnr"),
        "curve": {
            "what": CURVE_WHAT,
            "n_views": cfg.train.eval_views,
            "max_side": cfg.train.eval_max_side or cfg.train.max_side,
            "pixel_stride": cfg.train.eval_stride,
            "eval_every": cfg.train.eval_every,
            "points": points,
        },
        "final": {
            "what": FINAL_WHAT,
            "psnr": mean.get("psnr"),
            "ssim": mean.get("ssim"),
            "n_views": _attr(metrics, "n_views"),
            "image_size": _attr(metrics, "image_size"),
            "heldout_source": _attr(metrics, "heldout_source"),
        },
        "events": events,
        "views": {"train": _attr(views, "train"), "heldout": _attr(views, "heldout")},
        "stages": {
            n: {"seconds": state[n].get("seconds"), "action": state[n].get("action")} for n in stage_names if n in state
        },
        "notes": notes,
    }
