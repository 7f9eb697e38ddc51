"""`rtrf-pipeline batch`: many scenes, each scene's whole DAG one Ray task (or, `--serial`, one
after another in this process), every scene through `runs.execute` into OUT/<scene name>.

The scenes come from a YAML file (a `scenes:` list, each with its input and optionally its name,
views, view strategy, preset and `set` overrides; an optional `batch:` section of BatchConfig) or
from a folder of scene folders (one scene per subfolder). The batch-wide run options apply to every
scene first, a scene's own after. A scene that fails is recorded with its message; the others go on.
"""

from __future__ import annotations

import dataclasses
import os
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import yaml

from . import runs
from .config import _apply
from .errors import PipelineError
from .handoffs import Metrics
from .safe_write import write_text_atomic

INSTALL_HINT = (
    "install the cluster extra: pip install 'rtrf-pipeline[cluster]' (or pip install 'ray>=2.9'), "
    "or pass --serial to run the scenes one after another without Ray"
)
SHARED_MARKER = ".rtrf-batch-driver"
"""A file the driver writes into the batch folder; a worker that cannot read it cannot see the folder."""


@dataclass
class BatchConfig:
    """How the scenes are scheduled: each scene's task asks Ray for `num_cpus` CPUs and `num_gpus`
    GPUs (fractions allowed); `address`: the Ray cluster ("" = RAY_ADDRESS, or a local instance)."""

    num_cpus: float = 1.0
    num_gpus: float = 0.0
    address: str = ""

    def check(self) -> None:
        if not self.num_cpus > 0:
            raise PipelineError(f"batch.num_cpus is {self.num_cpus}", "ask for more than 0 CPUs per scene")
        if not self.num_gpus >= 0:
            raise PipelineError(f"batch.num_gpus is {self.num_gpus}", "use 0 or more GPUs per scene")


@dataclass
class Scene:
    """One scene of a batch: its name (the folder OUT/<name>), its input and its run options."""

    name: str
    input: Path
    opts: runs.RunOptions


SCENE_KEYS = {"input", "name", "views", "view_strategy", "preset", "set"}


def _scene_of(entry: dict, base: Path, common: runs.RunOptions, k: int) -> Scene:
    if not isinstance(entry, dict) or "input" not in entry:
        raise PipelineError(f"scenes[{k}]: needs an 'input' (a path)", "write each scene as - input: PATH")
    bad = sorted(set(entry) - SCENE_KEYS)
    if bad:
        raise PipelineError(f"scenes[{k}]: unknown key '{bad[0]}'", f"a scene takes: {', '.join(sorted(SCENE_KEYS))}")
    source = Path(str(entry["input"]))
    source = source if source.is_absolute() else base / source
    opts = dataclasses.replace(common, sets=list(common.sets) + [str(s) for s in entry.get("set") or []])
    if entry.get("views") is not None:
        if not isinstance(entry["views"], int) or isinstance(entry["views"], bool):
            raise PipelineError(f"scenes[{k}].views is {entry['views']!r}", "give a whole number of views")
        opts.views = entry["views"]
    if entry.get("view_strategy"):
        if entry["view_strategy"] not in runs.VIEW_STRATEGIES:
            raise PipelineError(
                f"scenes[{k}].view_strategy is {entry['view_strategy']!r}",
                f"use one of: {', '.join(runs.VIEW_STRATEGIES)}",
            )
        opts.view_strategy = entry["view_strategy"]
    if entry.get("preset"):
        opts.preset, opts.config = str(entry["preset"]), None
    return Scene(str(entry.get("name") or source.name), source.resolve(), opts)


def load_scenes(spec: Path, common: runs.RunOptions) -> tuple[list[Scene], BatchConfig]:
    """The scenes of a SCENES.yaml or of a folder of scene folders, and the file's `batch:` section."""
    spec = Path(spec)
    cfg = BatchConfig()
    if spec.is_dir():
        folders = sorted(p for p in spec.iterdir() if p.is_dir() and not p.name.startswith("."))
        if not folders:
            raise PipelineError(
                f"{spec}: holds no scene folders", "pass a folder with one subfolder per scene, or a SCENES.yaml"
            )
        scenes = [Scene(p.name, p.resolve(), dataclasses.replace(common, sets=list(common.sets))) for p in folders]
    elif spec.is_file():
        try:
            data = yaml.safe_load(spec.read_text()) or {}
        except yaml.YAMLError as e:
            raise PipelineError(f"{spec}: not valid YAML ({e})", "fix the file") from None
        if not isinstance(data, dict) or not isinstance(data.get("scenes"), list) or not data["scenes"]:
            raise PipelineError(f"{spec}: needs a non-empty 'scenes:' list", "write scenes: [{input: PATH}, ...]")
        bad = sorted(set(data) - {"scenes", "batch"})
        if bad:
            raise PipelineError(f"{spec}: unknown top-level key '{bad[0]}'", "the file takes scenes: and batch:")
        _apply(cfg, data.get("batch") or {}, "batch.")
        scenes = [_scene_of(e, spec.parent, common, k) for k, e in enumerate(data["scenes"])]
    else:
        raise PipelineError(f"{spec}: does not exist", "pass a SCENES.yaml or a folder of scene folders")
    names = [s.name for s in scenes]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise PipelineError(f"{spec}: two scenes are named '{dup[0]}'", "give each scene its own name:")
    return scenes, cfg


# -- one scene -----------------------------------------------------------------------------------------
def run_scene(scene: Scene, batch_out: Path, marker_text: str) -> dict:
    """Run one scene's DAG into batch_out/<name>; its record for batch.json. Never raises: a failure
    is recorded with its message. Fails first when batch_out's driver marker is not what the driver
    wrote (this process cannot see the driver's folder: it must be shared storage)."""
    t0 = time.time()
    rec = {
        "name": scene.name,
        "input": str(scene.input),
        "out": scene.name,
        "status": "ok",
        "error": None,
        "seconds": None,
        "heldout_psnr": None,
        "stages": {},
        "files": {},
    }
    marker = Path(batch_out) / SHARED_MARKER
    try:
        if not marker.exists() or marker.read_text() != marker_text:
            raise PipelineError(
                f"{batch_out}: this worker ({os.uname().nodename}) does not see the batch folder the driver wrote",
                "the output folder must be shared storage that every Ray worker mounts at the same path",
            )
        out = Path(batch_out) / scene.name
        result = runs.execute(
            scene.input, out, scene.opts, echo=lambda line: print(f"[{scene.name}] {line}", flush=True)
        )
        rec["stages"] = {r.name: r.action for r in result.results}
        rec["files"] = _links(out, result.results)
        metrics = out / "evaluate" / Metrics.FILE
        if metrics.exists():
            rec["heldout_psnr"] = Metrics.load(metrics).mean.get("psnr")
    except Exception as e:  # noqa: BLE001 - one scene's failure, whatever it is, must not stop the batch
        rec["status"] = "failed"
        rec["error"] = (
            str(e) if isinstance(e, PipelineError) else f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=4)}"
        )
    rec["seconds"] = round(time.time() - t0, 2)
    return rec


def _links(out: Path, results: list) -> dict[str, list[str]]:
    """The scene's report, mesh and video files, paths relative to the batch folder."""
    files: dict[str, list[str]] = {}
    for p in runs.shown_outputs(out, results):
        stage = p.parent.name
        if stage in ("report", "mesh", "video"):
            files.setdefault(stage, []).append(str(Path(out.name) / stage / p.name))
    return files


# -- the batch -----------------------------------------------------------------------------------------
def run_batch(
    scenes: list[Scene], out: Path, cfg: BatchConfig, serial: bool, echo: Callable[[str], None] = print
) -> list[dict]:
    """Every scene into out/<name>, on Ray (or serially); the scenes' records, in the input's order."""
    runs.claim_output_folder(out)
    marker_text = f"{os.uname().nodename} {time.time_ns()}\n"
    write_text_atomic(out / SHARED_MARKER, marker_text)
    records: dict[str, dict] = {}

    def finished(rec: dict) -> None:
        records[rec["name"]] = rec
        psnr = f", held-out PSNR {rec['heldout_psnr']:.2f} dB" if rec["heldout_psnr"] is not None else ""
        what = "done" if rec["status"] == "ok" else f"FAILED: {rec['error'].splitlines()[0]}"
        echo(f"scene {rec['name']} ({len(records)}/{len(scenes)}) {what} in {rec['seconds']:.0f} s{psnr}")

    if serial:
        for s in scenes:
            echo(f"scene {s.name}: starting ({s.input})")
            finished(run_scene(s, out, marker_text))
    else:
        _run_on_ray(scenes, out, cfg, marker_text, echo, finished)
    return [records[s.name] for s in scenes]


def _run_on_ray(scenes: list[Scene], out: Path, cfg: BatchConfig, marker_text: str, echo, finished) -> None:
    try:
        import ray
    except ImportError:
        raise PipelineError("batch: Ray is not installed", INSTALL_HINT) from None
    address = cfg.address or os.environ.get("RAY_ADDRESS") or None
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=True)
    have = ray.cluster_resources()
    for what, asked in (("CPU", cfg.num_cpus), ("GPU", cfg.num_gpus)):
        if asked > have.get(what, 0):
            raise PipelineError(
                f"batch: each scene asks for {asked:g} {what}(s), the Ray cluster has {have.get(what, 0):g}",
                f"lower batch.num_{what.lower()}s (--num-{what.lower()}s)",
            )
    echo(
        f"ray: {'cluster ' + address if address else 'a local instance'}, "
        f"{cfg.num_cpus:g} CPU(s) and {cfg.num_gpus:g} GPU(s) per scene"
    )
    task = ray.remote(run_scene).options(num_cpus=cfg.num_cpus, num_gpus=cfg.num_gpus, max_retries=0)
    pending = {task.remote(s, out.resolve(), marker_text): s for s in scenes}
    for s in scenes:
        echo(f"scene {s.name}: queued ({s.input})")
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        scene = pending.pop(done[0])
        try:
            finished(ray.get(done[0]))
        except Exception as e:  # noqa: BLE001 - the task itself died (worker lost): that scene failed
            finished(
                {
                    "name": scene.name,
                    "input": str(scene.input),
                    "out": scene.name,
                    "status": "failed",
                    "error": f"the Ray task failed: {type(e).__name__}: {e}",
                    "seconds": 0.0,
                    "heldout_psnr": None,
                    "stages": {},
                    "files": {},
                }
            )


# -- the verb ------------------------------------------------------------------------------------------
def cmd_batch(args) -> int:
    """`rtrf-pipeline batch SCENES`: the scenes, the BatchConfig (the file's section, then the flags),
    the run, the summary files; exit status 1 when a scene failed."""
    from .batch_report import write_batch_report

    common = runs.RunOptions.from_args(args)
    if common.config:
        common.config = str(Path(common.config).resolve())
    scenes, cfg = load_scenes(Path(args.scenes), common)
    for flag, name in (("num_cpus", "num_cpus"), ("num_gpus", "num_gpus"), ("address", "address")):
        if getattr(args, flag) is not None:
            setattr(cfg, name, getattr(args, flag))
    cfg.check()
    out = Path(args.out)
    records = run_batch(scenes, out, cfg, args.serial)
    failed = [r for r in records if r["status"] != "ok"]
    print(f"\n{len(records) - len(failed)} of {len(records)} scenes finished")
    for r in failed:
        print(f"  failed: {r['name']}: {r['error'].splitlines()[0]}")
    for p in write_batch_report(out, records):
        print(f"  output: {p}")
    return 1 if failed else 0
