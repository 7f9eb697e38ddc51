"""Poses and up vector on a sparse procedural orbit: `python benchmarks/sparse_orbit.py W H SEED [N]`.

Renders N (default 10) photos on a full orbit (seed 0: the exact orbit; others jitter each pose),
runs `rtrf-pipeline run ... --outputs frame` in a temporary folder, and prints the registered
count, the kept attempt, the rotation and position errors against the ground truth, and the angle
between the frame's up vector (mapped into the true frame by the camera-centre similarity) and +z.
"""

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from examples.procedural import make_capture
from pipeline.cli import main
from pipeline.handoffs import CamerasFile, Poses, Scene
from pipeline.pose_eval import compare_poses, umeyama
from rtrf.cameras import load_cameras_json


def run(width: int, height: int, seed: int, n_views: int = 10) -> dict:
    root = Path(tempfile.mkdtemp())
    cap = make_capture(root / "capture", n_views=n_views, width=width, height=height, seed=seed)
    t0 = time.perf_counter()
    code = main(["run", str(cap / "images"), "--out", str(root / "out"), "--outputs", "frame"])
    seconds = time.perf_counter() - t0
    if code != 0:
        return {"code": code, "seconds": seconds}
    posed = CamerasFile.load(root / "out" / "poses")
    names, cams = posed.names, posed.cameras
    true_names, true_cams, _ = load_cameras_json(cap / "ground_truth" / "cameras.json")
    err = compare_poses(names, cams, true_names, true_cams)
    poses = Poses.load(root / "out" / "poses")
    t = np.array(Scene.load(root / "out" / "frame").normalized_from_capture)
    up = t[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    _, rot, _ = umeyama(cams.centers, true_cams.centers[[true_names.index(Path(n).stem) for n in names]])
    up_true = rot @ up / np.linalg.norm(up)
    kept = next(a for a in poses.attempts if a["name"] == poses.rung)
    return {
        "code": code,
        "registered": len(names),
        "of": n_views,
        "kept": poses.rung,
        "unconfirmed": kept.get("unconfirmed", []),
        "rotation_median_deg": err.rotation_median_deg,
        "rotation_max_deg": err.rotation_max_deg,
        "position_median_pct": 100 * err.position_median_frac,
        "up_error_deg": float(np.degrees(np.arccos(np.clip(up_true[2], -1, 1)))),
        "seconds": seconds,
    }


if __name__ == "__main__":
    args = [int(a) for a in sys.argv[1:]]
    print(json.dumps(run(*args), indent=1))
