"""Command line: `rtrf-pipeline run | demo | status | eval-poses | export-poses | bench`."""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

import yaml

from .errors import PipelineError
from .safe_write import write_text_atomic
from .stages import STAGE_NAMES

DEFAULT_OUT = "rtrf-out"


def _stage_list(text: str | None, what: str) -> list[str]:
    if not text:
        return []
    names = [s.strip() for s in text.split(",") if s.strip()]
    bad = [n for n in names if n not in STAGE_NAMES]
    if bad:
        raise PipelineError(f"{what}: unknown stage '{bad[0]}'", f"stages are: {', '.join(STAGE_NAMES)}")
    return names


def input_kind(source: Path) -> str:
    """"video" for a video file, a posed-dataset format name, or "photos" for any other folder."""
    from .formats import detect_format
    from .frames import VIDEO_EXTENSIONS, is_video_file
    if not source.exists():
        raise PipelineError(f"INPUT {source}: does not exist", "pass a folder of photos, a video file or a posed dataset")
    if source.is_file():
        if is_video_file(source):
            return "video"
        raise PipelineError(f"INPUT {source}: is a file, and not a video",
                            f"pass the folder that holds the photos, or a video file ({', '.join(VIDEO_EXTENSIONS)})")
    fmt = detect_format(source)
    return fmt or "photos"


def _describe_input(kind: str, cfg) -> str:
    if kind == "photos":
        return "photos: structure from motion will run"
    if kind == "video":
        return (f"video: the sharpest frame of every {1 / cfg.ingest.video_fps:.3g} s is kept "
                f"(ingest.video_fps = {cfg.ingest.video_fps:g}), then structure from motion runs")
    return kind + " dataset: poses given, no structure from motion"


def build_config(args):
    from .config import load_config, parse_set
    overrides = [parse_set(s) for s in (args.set or [])]
    if args.views is not None:
        overrides.append(("views.count", args.views))
    if args.view_strategy:
        overrides.append(("views.strategy", args.view_strategy))
    if args.view_indices:
        try:
            idx = [int(x) for x in args.view_indices.split(",") if x.strip()]
        except ValueError:
            raise PipelineError(f"--view-indices '{args.view_indices}' is not a list of integers",
                                "write it as 26,86,2,55") from None
        overrides.append(("views.indices", idx))
        if not args.view_strategy:
            overrides.append(("views.strategy", "indices"))
    if args.seed is not None:
        overrides.append(("seed", args.seed))
    if args.time_budget is not None:  # the clock alone ends training and sets its schedule
        overrides += [("train.time_budget_s", float(args.time_budget) * 60), ("train.iters", 0)]
    return load_config(args.preset, Path(args.config) if args.config else None, overrides)


def run_pipeline(source: Path, out: Path, cfg, targets: list[str], force: set[str], echo=print) -> list:
    from .dag import Engine, claim_output_folder
    from .stages import Plan, build_stages
    kind = input_kind(source)
    plan = Plan(cfg, source.resolve(), kind)
    stages = build_stages(plan)
    claim_output_folder(out)
    names = {s.name for s in stages}
    if "poses" in targets and "poses" not in names:
        echo("poses: the input carries its own poses, so structure from motion is not needed (ingest reads them)")
        targets = [plan.image_stage if t == "poses" else t for t in targets]
    echo(f"input: {source} ({_describe_input(kind, cfg)})")
    engine = Engine(stages, out, plan, plan.source, echo)
    results = engine.run(targets, force & names, on_locked=lambda: write_text_atomic(
        out / "config.yaml", yaml.safe_dump(asdict(cfg), sort_keys=False)))
    return results


def cmd_run(args) -> int:
    cfg = build_config(args)
    targets = _stage_list(args.outputs, "--outputs") or ["report"]
    force = set(_stage_list(args.force, "--force"))
    out = Path(args.out)
    results = run_pipeline(Path(args.input), out, cfg, targets, force)
    _print_summary(out, results)
    return 0


def _print_summary(out: Path, results) -> None:
    """Each stage's action and time, then the outputs of this run's stages (an earlier run's
    outputs of stages not in this one stay in the folder and are not listed)."""
    print("\nsummary:")
    for r in results:
        print(f"  {r.name:9s} {r.action:6s} {r.seconds:8.1f} s  {r.reason if r.action == 'ran' else ''}")
    planned = {r.name for r in results}
    for name, files in (("evaluate", ["metrics.json"]), ("mesh", ["mesh.ply", "mesh.glb"]),
                        ("video", ["turntable.mp4", "turntable_depth.mp4", "flythrough.mp4", "trajectory.mp4"]), ("report", ["report.html"])):
        if name not in planned:
            continue
        for f in files:
            p = out / name / f
            if p.exists():
                print(f"  output: {p}")
    metrics = out / "evaluate" / "metrics.json"
    if metrics.exists() and any(r.name == "evaluate" for r in results):
        m = json.loads(metrics.read_text())["mean"]
        if m["psnr"] is not None:
            print(f"  held-out PSNR {m['psnr']:.2f} dB, SSIM {m['ssim']:.3f}")


def cmd_demo(args) -> int:
    from examples.procedural import make_capture
    from .dag import OutputLock, claim_output_folder
    out = Path(args.out)
    claim_output_folder(out)
    capture = out / "capture"
    with OutputLock(out):  # a second demo on the same folder stops instead of rendering over this one
        if not (capture / "images").exists() or len(list((capture / "images").glob("*.jpg"))) < args.photos:
            print(f"rendering the embedded capture ({args.photos} photos) into {capture} ...")
            make_capture(capture, n_views=args.photos)
    args.input = str(capture / "images")
    args.out = str(out / "run")
    if args.views is None:
        args.views = 10
    if args.preset is None and args.config is None:
        args.preset = "demo"

    return cmd_run(args)


def cmd_status(args) -> int:
    out = Path(args.out)
    state_path = out / "state.json"
    if not state_path.exists():
        raise PipelineError(f"{out}: no run has written here (state.json missing)", "run `rtrf-pipeline run` first")
    from . import cache
    state = json.loads(state_path.read_text())
    print(f"{'stage':9s} {'state':8s} {'key':14s} {'seconds':>8s}  files")
    for name in STAGE_NAMES:
        if name not in state:
            print(f"{name:9s} missing")
            continue
        s = state[name]
        entry = out / s["entry"]
        manifest, problem = cache.verify(entry)
        status = "done" if manifest else "stale"
        files = ", ".join(sorted(manifest["files"])[:6]) + (" ..." if manifest and len(manifest["files"]) > 6 else "") if manifest else problem
        print(f"{name:9s} {status:8s} {s['key'][:12]:14s} {s.get('seconds') or 0:8.1f}  {files}")
    return 0


def _is_cameras_file(path: Path) -> bool:
    """True for a camera file this project wrote (rtrf.cameras.save_cameras_json), whatever its name."""
    if not (path.is_file() and path.suffix == ".json"):
        return False
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise PipelineError(f"{path}: not readable JSON ({e})", "pass a cameras.json or transforms.json") from None
    return isinstance(data, dict) and str(data.get("convention", "")).startswith("c2w 4x4, OpenCV")


def _posed_cameras(path: Path):
    """(names, cameras, image files or None) of an output folder, a cameras.json, a COLMAP model or a
    transforms.json. An output folder gives the capture-frame cameras of its poses (or ingest) stage."""
    from rtrf.cameras import load_cameras_json

    from .pose_eval import load_reference
    path = Path(path)
    if not path.exists():
        raise PipelineError(f"{path}: does not exist", "pass an output folder, a cameras.json, a COLMAP model or a transforms.json")
    for cand in (path / "poses" / "cameras.json", path / "ingest" / "cameras.json", path):
        if _is_cameras_file(cand):
            names, cams, data = load_cameras_json(cand)
            files = [cand.parent / f["file"] for f in data["frames"]] if all("file" in f for f in data["frames"]) else None
            return names, cams, files
    try:
        names, cams = load_reference(path)
    except (FileNotFoundError, ValueError, RuntimeError) as e:
        raise PipelineError(f"{path}: cannot read poses ({e})",
                            "pass an output folder, a cameras.json, a COLMAP model or a transforms.json") from None
    return names, cams, None


def cmd_eval_poses(args) -> int:
    from .pose_eval import compare_poses
    names_a, cams_a, _ = _posed_cameras(Path(args.model))
    names_b, cams_b, _ = _posed_cameras(Path(args.reference))
    try:
        err = compare_poses(names_a, cams_a, names_b, cams_b)
    except ValueError as e:
        raise PipelineError(f"cannot compare {args.model} with {args.reference}: {e}",
                            "the two must share at least 3 images (matched by file stem)") from None
    print(f"shared images: {err.n_shared} of {err.n_reference} reference images")
    print(f"rotation error: median {err.rotation_median_deg:.3f} deg, max {err.rotation_max_deg:.3f} deg")
    print(f"position error: median {100 * err.position_median_frac:.3f} % of the camera extent")
    if args.json:
        Path(args.json).write_text(json.dumps(asdict(err), indent=1))
    return 0


def cmd_export_poses(args) -> int:
    from .formats import PosedDataset, export_colmap, export_nerfstudio
    out = Path(args.out)
    names, cams, files = _posed_cameras(out)
    if files is None:
        raise PipelineError(f"{out}: no cameras.json with image files", "pass the output folder of a run")
    dataset = PosedDataset("export", names, files, cams, [""] * len(names))
    dest = Path(args.dest) if args.dest else out / f"export-{args.format}"
    dest.mkdir(parents=True, exist_ok=True)
    path = (export_nerfstudio if args.format == "nerfstudio" else export_colmap)(dataset, dest)
    print(f"wrote {len(names)} cameras in the capture frame to {path}")
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rtrf-pipeline", description="Photos -> poses -> sparse-view radiance field -> mesh, videos, report.",
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sub = p.add_subparsers(dest="verb", required=True)

    def run_options(sp, with_input: bool = True) -> None:
        if with_input:
            sp.add_argument("input", help="a folder of photos or a video file (.mp4 .mov .avi .mkv .m4v .webm; the "
                            "sharpest frame of every 1/ingest.video_fps s is kept), both run structure from motion, "
                            "or a posed dataset (Blender/NeRF-synthetic, nerfstudio/instant-ngp transforms.json, "
                            "COLMAP, LLFF, NSVF)")
        sp.add_argument("--views", type=int, default=None, help="training views (default: views.count of the preset, 10)")
        sp.add_argument("--view-strategy", choices=["spread", "even", "indices", "random"], default=None,
                        help="how to choose the training views (default spread: farthest-point over positions and directions)")
        sp.add_argument("--view-indices", default=None, help="comma-separated indices into the training candidates (implies --view-strategy indices)")
        sp.add_argument("--preset", default=None, help="a preset from configs/ (rtrf, rtrf-paper, coord-mlp, rtrf-no-curriculum, fast, demo, ...); default: rtrf (demo: demo)")
        sp.add_argument("--config", default=None, help="a YAML config file instead of a preset")
        sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="override any config key, e.g. train.iters=2000 (repeatable)")
        sp.add_argument("--outputs", default=None, help=f"comma-separated stages to produce (and what they need); default: all ({','.join(STAGE_NAMES)})")
        sp.add_argument("--force", default=None, help="comma-separated stages to re-run even when cached")
        sp.add_argument("--seed", type=int, default=None, help="random seed (default 0)")
        sp.add_argument("--time-budget", type=float, default=None, metavar="MINUTES",
                        help="train for this wall-clock budget, steps unlimited; schedules follow it (default: "
                             "train.iters steps or train.time_budget_s seconds, whichever comes first)")

    r = sub.add_parser("run", help="run the pipeline on photos, a video or a posed dataset", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    run_options(r)
    r.add_argument("--out", default=DEFAULT_OUT, help="output folder (cache, stage links, state)")
    r.set_defaults(func=cmd_run)

    d = sub.add_parser("demo", help="render the embedded example capture and run the pipeline on it",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    run_options(d, with_input=False)
    d.add_argument("--out", default="rtrf-demo", help="output folder (capture/ and run/ go inside)")
    d.add_argument("--photos", type=int, default=30, help="photos rendered on the orbit")
    d.set_defaults(func=cmd_demo)

    s = sub.add_parser("status", help="each stage's state, cache key, run time and files",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    s.add_argument("out", help="an output folder of an earlier run")
    s.set_defaults(func=cmd_status)
    e = sub.add_parser("eval-poses", help="pose error of a model against a reference after similarity alignment",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    e.add_argument("model", help="an output folder, a cameras.json, a COLMAP model folder or a transforms.json")
    e.add_argument("reference", help="the ground truth, in any of the same forms")
    e.add_argument("--json", default=None, help="also write the errors to this JSON file")
    e.set_defaults(func=cmd_eval_poses)

    x = sub.add_parser("export-poses", help="write a run's posed capture as nerfstudio transforms.json or a COLMAP text model",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    x.add_argument("out", help="an output folder of an earlier run")
    x.add_argument("--format", choices=["nerfstudio", "colmap"], default="nerfstudio", help="what to write")
    x.add_argument("--dest", default=None, help="destination folder (default: OUT/export-FORMAT)")
    x.set_defaults(func=cmd_export_poses)

    from .bench import add_parser as add_bench_parser
    add_bench_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except PipelineError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ninterrupted: finished stages are cached, the interrupted stage left no output "
              "(training resumes from its last checkpoint)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
