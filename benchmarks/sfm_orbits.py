"""Structure from motion on sparse procedural orbits, judged camera by camera against the truth.

    python benchmarks/sfm_orbits.py OUT_DIR [--only KEY ...]

For each orbit of `ORBITS` (10 photos; sizes, jitter seeds and spacings vary) renders the capture
once into OUT_DIR/captures/KEY (reused when present), runs `pipeline.sfm.run_sfm` on its photos,
aligns the kept cameras onto the true ones (Umeyama similarity on the camera centres) and writes
one JSON line per orbit to OUT_DIR/results.jsonl: registered count, every kept camera's rotation
error (degrees) and position error (fraction of the true camera extent), the kept attempt, the
cameras re-localised or left out, and the run's warnings. Runs the orbits one after the other.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from examples.procedural import make_capture
from pipeline.pose_eval import rotation_angle_deg, umeyama
from pipeline.sfm import PosesConfig, run_sfm
from rtrf.cameras import load_cameras_json

ORBITS = {
    # key: (width, height, jitter seed, arc in degrees): 10 photos, 36 degrees apart on a full circle
    "320x240-s0-360": (320, 240, 0, 360.0),
    "320x240-s1-360": (320, 240, 1, 360.0),
    "320x240-s3-360": (320, 240, 3, 360.0),
    "320x240-s7-360": (320, 240, 7, 360.0),
    "400x300-s2-360": (400, 300, 2, 360.0),
    "400x300-s4-360": (400, 300, 4, 360.0),
    "480x360-s5-360": (480, 360, 5, 360.0),
    "320x240-s2-300": (320, 240, 2, 300.0),
    "400x300-s6-270": (400, 300, 6, 270.0),
    "480x360-s1-324": (480, 360, 1, 324.0),
    **{f"{w}x{h}-s{seed}-360": (w, h, seed, 360.0) for w, h in ((320, 240), (400, 300), (480, 360), (640, 480))
       for seed in range(8, 14)},
}
N_VIEWS = 10


def per_camera_errors(names: list[str], cams, true_names: list[str], true_cams) -> dict[str, tuple[float, float]]:
    """Stem -> (rotation error deg, position error / true camera extent) after a similarity fit
    on all kept camera centres."""
    stems = [Path(n).stem for n in names]
    idx = np.array([true_names.index(s) for s in stems])
    s, rot, t = umeyama(cams.centers, true_cams.centers[idx])
    centres = s * cams.centers @ rot.T + t
    rot_err = rotation_angle_deg(rot @ cams.c2w[:, :3, :3], true_cams.c2w[idx, :3, :3])
    ref = true_cams.centers
    extent = float(np.max(np.linalg.norm(ref[:, None] - ref[None], axis=-1)))
    pos_err = np.linalg.norm(centres - true_cams.centers[idx], axis=1) / extent
    return {st: (float(r), float(p)) for st, r, p in zip(stems, rot_err, pos_err)}


def run_orbit(out: Path, key: str) -> dict:
    width, height, seed, arc = ORBITS[key]
    cap = out / "captures" / key
    if not (cap / "ground_truth" / "cameras.json").is_file():
        make_capture(cap, n_views=N_VIEWS, width=width, height=height, seed=seed, arc_deg=arc, layout="photos")
    true_names, true_cams, _ = load_cameras_json(cap / "ground_truth" / "cameras.json")
    images = cap / "images"
    names = sorted(p.name for p in images.iterdir())
    lines: list[str] = []
    t0 = time.perf_counter()
    row: dict = {"orbit": key, "of": len(names)}
    try:
        result = run_sfm(images, names, out / "work" / key, out / "undistorted" / key,
                         PosesConfig(matcher="exhaustive"), log=lines.append, seed=0)
    except Exception as e:  # a failed orbit is a row of the table, not the end of the sweep
        row.update(registered=0, error=f"{type(e).__name__}: {e}")
    else:
        errors = per_camera_errors(result.names, result.cameras, true_names, true_cams)
        row.update(registered=len(result.names), rung=result.rung,
                   max_rotation_deg=max(r for r, _ in errors.values()),
                   max_position_frac=max(p for _, p in errors.values()),
                   cameras={k: [round(r, 3), round(p, 4)] for k, (r, p) in errors.items()},
                   unregistered=result.unregistered, warnings=result.warnings)
    row["seconds"] = round(time.perf_counter() - t0, 1)
    row["log"] = lines
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--only", nargs="*", default=None, help="orbit keys to run (default: all)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for key in args.only or list(ORBITS):
        row = run_orbit(args.out, key)
        with open(args.out / "results.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")
        print(json.dumps({k: v for k, v in row.items() if k not in ("log", "cameras")}), flush=True)


if __name__ == "__main__":
    main()
