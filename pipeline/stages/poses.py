"""poses: structure from motion on the ingested photos (skipped for posed datasets)."""
from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from rtrf.cameras import save_cameras_json

from ..cache import TIMINGS
from ..sfm import SfmOptions, run_sfm


def run_poses(ingest_entry: Path, out: Path, work: Path, options: SfmOptions, log) -> dict:
    ingest = json.loads((ingest_entry / "ingest.json").read_text())
    by_file = {Path(im["file"]).name: im["name"] for im in ingest["images"]}
    names = list(by_file)
    images_dir = out / "images"
    images_dir.mkdir()
    sources = {Path(im["file"]).name: im.get("source", im["file"]) for im in ingest["images"]}
    result = run_sfm(ingest_entry / "images", names, work / "sfm", images_dir, options, log, labels=sources)
    frame_names = [by_file[n] for n in result.names]
    save_cameras_json(out / "cameras.json", frame_names, result.cameras, [f"images/{n}" for n in result.names],
                      {"format": "photos", "background": "none", "split": [""] * len(frame_names)})
    np.save(out / "points.npy", result.points.astype(np.float64))
    np.save(out / "point_colors.npy", result.point_colors.astype(np.uint8))
    np.save(out / "observations.npy", result.observations)
    attempts = [{k: v for k, v in a.items() if k != "seconds"} for a in result.attempts]
    timings = {"steps": result.timings, "attempts": {a["name"]: a.get("seconds") for a in result.attempts}}
    (out / TIMINGS).write_text(json.dumps(timings, indent=1, default=float))
    report = {"registered": len(result.names), "total": len(names), "rung": result.rung,
              "unregistered": {by_file[k]: v for k, v in result.unregistered.items()},
              "mean_reprojection_error_px": result.mean_reprojection_error, "attempts": attempts,
              "warnings": result.warnings, "options": asdict(options),
              "points": int(len(result.points))}
    (out / "poses.json").write_text(json.dumps(report, indent=1, default=float))
    for w in result.warnings:
        log(f"warning: {w}")
    log(f"registered {len(result.names)} of {len(names)} photos ({result.rung} mapping, "
        f"reprojection error {result.mean_reprojection_error:.2f} px, {len(result.points)} points)")
    return {"registered": len(result.names), "total": len(names), "rung": result.rung,
            "mean_reprojection_error_px": result.mean_reprojection_error}
