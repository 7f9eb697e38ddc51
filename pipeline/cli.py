"""Command line: `rtrf-pipeline run | demo | status | eval-poses | export-poses | bench | batch | gc`."""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import asdict
from pathlib import Path

from . import runs
from .errors import PipelineError
from .handoffs import CamerasFile, Metrics
from .stages import STAGE_NAMES

DEFAULT_OUT = "rtrf-out"


def cmd_run(args) -> int:
    opts = runs.RunOptions.from_args(args)
    from rtrf.distributed import under_torchrun

    nproc = int(os.environ["WORLD_SIZE"]) if under_torchrun() else args.nproc
    if nproc is not None:  # one scene on N processes: the train stage's train.nproc
        opts.sets.append(f"train.nproc={nproc}")
    result = runs.execute(Path(args.input), Path(args.out), opts)
    _print_summary(result.out, result.results)
    return 0


def _print_summary(out: Path, results) -> None:
    """Each stage's action and time, then the outputs of this run's stages (an earlier run's
    outputs of stages not in this one stay in the folder and are not listed)."""
    print("\nsummary:")
    for r in results:
        print(f"  {r.name:9s} {r.action:6s} {r.seconds:8.1f} s  {r.reason if r.action == 'ran' else ''}")
    for p in runs.shown_outputs(out, results):
        print(f"  output: {p}")
    metrics = out / "evaluate" / Metrics.FILE
    if metrics.exists() and any(r.name == "evaluate" for r in results):
        m = Metrics.load(metrics).mean
        if m["psnr"] is not None:
            print(f"  held-out PSNR {m['psnr']:.2f} dB, SSIM {m['ssim']:.3f}")


DYNAMIC_DEMO_SETS = [
    "train.time_budget_s=420",
    "train.max_side=100",
    "video.frames=48",
    "video.max_side=128",
    "mesh.resolution=128",
]
"""What `demo --dynamic` sets over the rtrf-dynamic preset (the user's --set apply after these): 7
minutes of training at 100 pixels, two 48-frame videos at 128 pixels and a 128^3 mesh. Estimated
from the static default's rates on 2 CPU cores (BENCHMARKS.md: about 5,000 training rays/s, so
some 1,000 steps of 2048 rays in the budget), capture, training, the 20 test frames, the videos,
the mesh and the report take about 11 of the 15 minutes the issue allows; to be measured on an
idle machine."""


def cmd_demo_dynamic(args) -> int:
    """`demo --dynamic`: examples/dynamic.py's animated capture (D-NeRF layout), then the chain with
    the rtrf-dynamic preset sized by DYNAMIC_DEMO_SETS."""
    from examples.dynamic import make_dynamic_capture

    from .dag import OutputLock

    out = Path(args.out)
    runs.claim_output_folder(out)
    capture = out / "capture"
    with OutputLock(out):
        if not (capture / "transforms_test.json").exists():
            print(f"rendering the animated capture ({args.frames} training frames, {args.size} px) into {capture} ...")
            make_dynamic_capture(
                capture, n_train=args.frames, n_test=args.test_frames, n_val=0, width=args.size, height=args.size
            )
    opts = runs.RunOptions.from_args(args)
    if opts.preset is None and opts.config is None:
        opts.preset = runs.DYNAMIC_PRESET
    opts.sets = DYNAMIC_DEMO_SETS + opts.sets
    result = runs.execute(capture, out / "run", opts)
    _print_summary(result.out, result.results)
    return 0


def cmd_demo(args) -> int:
    if args.dynamic:
        return cmd_demo_dynamic(args)
    from examples.procedural import make_capture

    from .dag import OutputLock

    out = Path(args.out)
    runs.claim_output_folder(out)
    capture = out / "capture"
    with OutputLock(out):  # a second demo on the same folder stops instead of rendering over this one
        if not (capture / "images").exists() or len(list((capture / "images").glob("*.jpg"))) < args.photos:
            print(f"rendering the embedded capture ({args.photos} photos) into {capture} ...")
            make_capture(capture, n_views=args.photos)
    opts = runs.RunOptions.from_args(args)
    if opts.views is None:
        opts.views = 10
    if opts.preset is None and opts.config is None:
        opts.preset = "demo"
    result = runs.execute(capture / "images", out / "run", opts)
    _print_summary(result.out, result.results)
    return 0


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
        files = (
            ", ".join(sorted(manifest["files"])[:6]) + (" ..." if manifest and len(manifest["files"]) > 6 else "")
            if manifest
            else problem
        )
        print(f"{name:9s} {status:8s} {s['key'][:12]:14s} {s.get('seconds') or 0:8.1f}  {files}")
    return 0


def _posed_cameras(path: Path):
    """(names, cameras, image files or None) of an output folder, a cameras.json, a COLMAP model or a
    transforms.json. An output folder gives the capture-frame cameras of its poses (or ingest) stage."""
    from .pose_eval import load_reference

    path = Path(path)
    if not path.exists():
        raise PipelineError(
            f"{path}: does not exist", "pass an output folder, a cameras.json, a COLMAP model or a transforms.json"
        )
    for cand in (path / "poses" / CamerasFile.FILE, path / "ingest" / CamerasFile.FILE, path):
        if CamerasFile.recognises(cand):
            cams = CamerasFile.load(cand)
            files = [cand.parent / f for f in cams.files] if cams.files is not None else None
            return cams.names, cams.cameras, files
    try:
        names, cams = load_reference(path)
    except (FileNotFoundError, ValueError, RuntimeError) as e:
        raise PipelineError(
            f"{path}: cannot read poses ({e})",
            "pass an output folder, a cameras.json, a COLMAP model or a transforms.json",
        ) from None
    return names, cams, None


def cmd_eval_poses(args) -> int:
    from .pose_eval import compare_poses

    names_a, cams_a, _ = _posed_cameras(Path(args.model))
    names_b, cams_b, _ = _posed_cameras(Path(args.reference))
    try:
        err = compare_poses(names_a, cams_a, names_b, cams_b)
    except ValueError as e:
        raise PipelineError(
            f"cannot compare {args.model} with {args.reference}: {e}",
            "the two must share at least 3 images (matched by file stem)",
        ) from None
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


def _verb(sub, name: str, help: str, func) -> argparse.ArgumentParser:
    """A verb's subparser (defaults shown in its --help) that runs `func(args)`."""
    v = sub.add_parser(name, help=help, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    v.set_defaults(func=func)
    return v


def _add_run(sub) -> None:
    r = _verb(sub, "run", "run the pipeline on photos, a video or a posed dataset", cmd_run)
    r.add_argument(
        "input",
        help="a folder of photos or a video file (.mp4 .mov .avi .mkv .m4v .webm; the "
        "sharpest frame of every 1/ingest.video_fps s is kept), both run structure from motion, "
        "or a posed dataset (Blender/NeRF-synthetic, nerfstudio/instant-ngp transforms.json, "
        "COLMAP, LLFF, NSVF)",
    )
    runs.add_run_options(r)
    r.add_argument("--out", default=DEFAULT_OUT, help="output folder (cache, stage links, state)")
    r.add_argument(
        "--nproc",
        type=int,
        default=None,
        help="train on N processes, data-parallel over the ray "
        "batch (gloo on CPU, NCCL on CUDA; default: train.nproc, 1)",
    )


def _add_demo(sub) -> None:
    d = _verb(sub, "demo", "render the embedded example capture and run the pipeline on it", cmd_demo)
    runs.add_run_options(d)
    d.add_argument("--out", default="rtrf-demo", help="output folder (capture/ and run/ go inside)")
    d.add_argument("--photos", type=int, default=30, help="photos rendered on the orbit")
    d.add_argument(
        "--dynamic",
        action="store_true",
        help="the animated capture of examples/dynamic.py (D-NeRF "
        "layout) and the rtrf-dynamic preset: time-sweep and orbit videos, per-frame metrics, a mesh at t=0.5",
    )
    d.add_argument("--frames", type=int, default=50, help="--dynamic: training frames rendered")
    d.add_argument(
        "--test-frames", type=int, default=20, help="--dynamic: test frames rendered (between training times)"
    )
    d.add_argument("--size", type=int, default=200, help="--dynamic: width and height of the frames, pixels")


def _add_status(sub) -> None:
    s = _verb(sub, "status", "each stage's state, cache key, run time and files", cmd_status)
    s.add_argument("out", help="an output folder of an earlier run")


def _add_eval_poses(sub) -> None:
    e = _verb(sub, "eval-poses", "pose error of a model against a reference after similarity alignment", cmd_eval_poses)
    e.add_argument("model", help="an output folder, a cameras.json, a COLMAP model folder or a transforms.json")
    e.add_argument("reference", help="the ground truth, in any of the same forms")
    e.add_argument("--json", default=None, help="also write the errors to this JSON file")


def _add_export_poses(sub) -> None:
    x = _verb(
        sub,
        "export-poses",
        "write a run's posed capture as nerfstudio transforms.json or a COLMAP text model",
        cmd_export_poses,
    )
    x.add_argument("out", help="an output folder of an earlier run")
    x.add_argument("--format", choices=["nerfstudio", "colmap"], default="nerfstudio", help="what to write")
    x.add_argument("--dest", default=None, help="destination folder (default: OUT/export-FORMAT)")


def _add_batch(sub) -> None:
    from .batch import cmd_batch

    b = _verb(sub, "batch", "run many scenes, each its own DAG, as Ray tasks (or one after another)", cmd_batch)
    b.add_argument(
        "scenes",
        help="a SCENES.yaml (scenes: [{input, name, views, view_strategy, preset, set}], "
        "batch: {num_cpus, num_gpus, address}) or a folder with one scene folder per subfolder",
    )
    runs.add_run_options(b)
    b.add_argument(
        "--out",
        default="rtrf-batch",
        help="the batch's folder: OUT/<scene>, batch.json, batch.csv, "
        "index.html (on a cluster: shared storage every worker mounts at the same path)",
    )
    b.add_argument(
        "--serial", action="store_true", help="run the scenes one after another in this process, without Ray"
    )
    b.add_argument("--num-cpus", type=float, default=None, help="CPUs per scene task (default: batch.num_cpus, 1)")
    b.add_argument("--num-gpus", type=float, default=None, help="GPUs per scene task (default: batch.num_gpus, 0)")
    b.add_argument(
        "--address", default=None, help="the Ray cluster to join (default: RAY_ADDRESS, else a local instance)"
    )


def parser() -> argparse.ArgumentParser:
    """Every verb's subparser in `--help` order; --debug before or after the verb."""
    from .bench_cli import add_parser as add_bench_parser
    from .gc import add_parser as add_gc_parser

    p = argparse.ArgumentParser(
        prog="rtrf-pipeline",
        description="Photos -> poses -> sparse-view radiance field -> mesh, videos, report.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    sub = p.add_subparsers(dest="verb", required=True)
    verbs = [_add_run, _add_demo, _add_status, _add_eval_poses, _add_export_poses, add_bench_parser, add_gc_parser]
    for add_verb in verbs + [_add_batch]:
        add_verb(sub)
    p.add_argument("--debug", action="store_true", help="print the full traceback of an unexpected error")
    for verb in sub.choices.values():  # also accepted after the verb
        verb.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run one verb; every exception ends as a message and a non-zero exit (2: a problem with the
    input or configuration, 1: an unexpected error, its traceback in the run's log, 130: Ctrl-C)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    from rtrf import distributed

    if distributed.under_torchrun() and int(os.environ["RANK"]) > 0:
        return distributed.serve()  # torchrun's ranks 1..: train what rank 0 (the pipeline) sends
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except PipelineError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            "\ninterrupted: finished stages are cached, the interrupted stage left no output "
            "(training resumes from its last checkpoint)",
            file=sys.stderr,
        )
        return 130
    except Exception as e:
        from . import crash

        if args.debug:
            crash.print_traceback(e)
        out = getattr(args, "out", None)
        print("error: " + crash.describe(e, argv, Path(out) if out else None), file=sys.stderr)
        return 1
    finally:
        distributed.release()


if __name__ == "__main__":
    sys.exit(main())
