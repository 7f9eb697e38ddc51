"""Structure from motion on sparse procedural orbits, judged camera by camera against the truth.

    python benchmarks/sfm_orbits.py OUT_DIR [--only KEY ...]

For each orbit of `ORBITS` (10 photos; sizes, jitter seeds and spacings vary) renders the capture
once into OUT_DIR/captures/KEY (reused when present), runs `pipeline.sfm.run_sfm` on its photos,
aligns the kept cameras onto the true ones (Umeyama similarity on the camera centres) and writes
one JSON line per orbit to OUT_DIR/results.jsonl: registered count, every kept camera's rotation
error (degrees) and position error (fraction of the true camera extent), the kept attempt, the
cameras re-localised or left out, and the run's warnings. Runs the orbits one after the other.
`--table` instead prints OUT_DIR/results.jsonl as a Markdown table (the last row of each orbit).

`--misplace N` instead takes the kept models of the first N orbits in results.jsonl and, for each
camera in turn, turns it MISPLACE_DEG about the vertical through the points' median (as a wrongly
registered camera would be), re-localises it (`pipeline.sfm.relocalise`) and prints its error
against the truth before and after, and the worst camera's error after.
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
    **{
        f"{w}x{h}-s{seed}-360": (w, h, seed, 360.0)
        for w, h in ((320, 240), (400, 300), (480, 360), (640, 480))
        for seed in range(8, 14)
    },
}
N_VIEWS = 10
MISPLACE_DEG = 15.0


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
        result = run_sfm(
            images,
            names,
            out / "work" / key,
            out / "undistorted" / key,
            PosesConfig(matcher="exhaustive"),
            log=lines.append,
            seed=0,
        )
    except Exception as e:  # a failed orbit is a row of the table, not the end of the sweep
        row.update(registered=0, error=f"{type(e).__name__}: {e}")
    else:
        errors = per_camera_errors(result.names, result.cameras, true_names, true_cams)
        row.update(
            registered=len(result.names),
            rung=result.rung,
            max_rotation_deg=max(r for r, _ in errors.values()),
            max_position_frac=max(p for _, p in errors.values()),
            cameras={k: [round(r, 3), round(p, 4)] for k, (r, p) in errors.items()},
            unregistered=result.unregistered,
            warnings=result.warnings,
        )
    row["seconds"] = round(time.perf_counter() - t0, 1)
    row["log"] = lines
    return row


def table(rows: list[dict]) -> str:
    """Markdown: one line per orbit with the registered count, the worst kept camera's rotation and
    position errors, the kept attempt and what re-localisation did."""
    out = [
        "| orbit (WxH-seed-arc) | registered | max rotation error (deg) | max position error (% of extent) "
        "| kept attempt | re-localised | left out | within target |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in {r["orbit"]: r for r in rows}.values():
        if "error" in r:
            out.append(f"| {r['orbit']} | 0/{r['of']} | - | - | failed: {r['error'][:80]} | - | - | no |")
            continue
        relocal = [ln.split(":")[1].strip() for ln in r["log"] if "no other attempt confirmed its pose" in ln]
        left = [n for n, why in r["unregistered"].items() if why.startswith("left out")]
        good = r["registered"] >= r["of"] - 1 and r["max_rotation_deg"] <= 2.0
        out.append(
            f"| {r['orbit']} | {r['registered']}/{r['of']} | {r['max_rotation_deg']:.2f} | "
            f"{100 * r['max_position_frac']:.2f} | {r['rung']} | {', '.join(relocal) or '-'} | "
            f"{', '.join(left) or '-'} | {'yes' if good else 'no'} |"
        )
    return "\n".join(out)


def misplace(out: Path, row: dict) -> list[tuple]:
    """(camera, error before, error after re-localisation, worst camera after, outcome) per camera
    of one orbit's kept model (`--misplace`)."""
    import pycolmap

    from pipeline.pose_eval import cameras_from_reconstruction
    from pipeline.sfm.relocalise import relocalise

    key = row["orbit"]
    feature_set = "default" if row["rung"] in ("incremental", "global-default") else "sparse"
    true_names, true_cams, _ = load_cameras_json(out / "captures" / key / "ground_truth" / "cameras.json")
    a = np.radians(MISPLACE_DEG)
    turn = np.eye(4)
    turn[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    found = []
    for name in sorted(row["cameras"]):
        rec = pycolmap.Reconstruction(str(out / "work" / key / "kept_model"))
        image = next(rec.image(i) for i in rec.reg_image_ids() if Path(rec.image(i).name).stem == name)
        shift = np.eye(4)
        shift[:3, 3] = np.median(np.array([p.xyz for p in rec.points3D.values()]), axis=0)
        w2c = np.eye(4)
        w2c[:3] = image.cam_from_world().matrix()
        wrong = np.linalg.inv(shift @ turn @ np.linalg.inv(shift) @ np.linalg.inv(w2c))
        rec.frame(image.frame_id).set_cam_from_world(
            image.camera_id, pycolmap.Rigid3d(pycolmap.Rotation3d(wrong[:3, :3]), wrong[:3, 3])
        )
        before = per_camera_errors(*cameras_from_reconstruction(rec), true_names, true_cams)[name][0]
        done = relocalise(pycolmap, rec, out / "work" / key / f"{feature_set}.db", [image.name], 2.0, seed=0)
        after = per_camera_errors(*cameras_from_reconstruction(rec), true_names, true_cams)
        found.append(
            (
                name,
                round(before, 2),
                round(after[name][0], 2) if name in after else None,
                round(max(r for r, _ in after.values()), 2),
                "kept" if done.kept else done.left_out[image.name],
            )
        )
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--only", nargs="*", default=None, help="orbit keys to run (default: all)")
    parser.add_argument("--table", action="store_true", help="print the results as a Markdown table")
    parser.add_argument("--misplace", type=int, default=0, help="misplace-and-re-localise the first N orbits")
    args = parser.parse_args()
    if args.misplace:
        import pycolmap

        pycolmap.logging.minloglevel = 2
        for row in [json.loads(line) for line in open(args.out / "results.jsonl")][: args.misplace]:
            print(json.dumps({"orbit": row["orbit"], "cameras": misplace(args.out, row)}), flush=True)
        return
    if args.table:
        print(table([json.loads(line) for line in open(args.out / "results.jsonl")]))
        return
    args.out.mkdir(parents=True, exist_ok=True)
    for key in args.only or list(ORBITS):
        row = run_orbit(args.out, key)
        with open(args.out / "results.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")
        print(json.dumps({k: v for k, v in row.items() if k not in ("log", "cameras")}), flush=True)


if __name__ == "__main__":
    main()
