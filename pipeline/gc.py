"""`rtrf-pipeline gc OUT [--dry-run]`: remove the cache entries that nothing points to.

An entry OUT/cache/<stage>/<key> is kept while the link OUT/<stage> or state.json points to it;
every other entry (an earlier configuration's, an earlier code version's) and the leftovers of
interrupted runs (OUT/cache/.tmp, trash of replaced entries) are removed. OUT/cache/.work holds the
resumable state of interrupted stages (training checkpoints) and is kept.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from .errors import PipelineError


@dataclass
class Garbage:
    """What gc finds in one output folder: `remove` the unreferenced entries and leftovers,
    `kept` the referenced entries, `bytes` the size of `remove`."""

    remove: list[Path]
    kept: list[Path]
    bytes: int


def _size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file() and not f.is_symlink())


def referenced_entries(out: Path) -> set[Path]:
    """The entries (resolved paths) the stage links OUT/<stage> and state.json point to."""
    refs = set()
    cache_root = (out / "cache").resolve()
    for link in out.iterdir():
        if link.is_symlink():
            target = link.resolve()
            if target.parent.parent == cache_root:
                refs.add(target)
    state_path = out / "state.json"
    if state_path.exists():
        try:
            state = json.loads(state_path.read_text())
        except ValueError:
            raise PipelineError(
                f"{state_path}: not valid JSON, so the entries it points to are unknown",
                "run the pipeline on this folder once (it rewrites state.json), then gc",
            ) from None
        for record in state.values():
            if isinstance(record, dict) and isinstance(record.get("entry"), str):
                refs.add((out / record["entry"]).resolve())
    return refs


def find_garbage(out: Path) -> Garbage:
    """The unreferenced entries and leftovers of output folder `out` (nothing is removed)."""
    cache_root = out / "cache"
    refs = referenced_entries(out)
    remove, kept = [], []
    if cache_root.is_dir():
        leftovers = [cache_root / ".tmp"] if (cache_root / ".tmp").exists() else []
        for stage_dir in sorted(p for p in cache_root.iterdir() if p.is_dir() and not p.name.startswith(".")):
            for entry in sorted(stage_dir.iterdir()):
                if entry.name.startswith(".trash-"):
                    leftovers.append(entry)
                elif entry.is_dir():
                    (kept if entry.resolve() in refs else remove).append(entry)
        remove += leftovers
    return Garbage(remove, kept, sum(_size(p) for p in remove))


def collect(out: Path, dry_run: bool, echo=print) -> Garbage:
    """Find and (unless `dry_run`) remove the garbage of `out`, under the output folder's lock."""
    from .dag import OutputLock
    from .runs import OUTPUT_MARKER

    out = Path(out)
    if not (out / "state.json").exists() and not (out / OUTPUT_MARKER).exists():
        raise PipelineError(
            f"{out}: not an output folder of this tool (no state.json)", "pass the --out folder of an earlier run"
        )
    with OutputLock(out):
        garbage = find_garbage(out)
        verb = "would remove" if dry_run else "removing"
        for p in garbage.remove:
            echo(f"{verb} {os.path.relpath(p, out)}")
            if not dry_run:
                shutil.rmtree(p)
    echo(
        f"{'would free' if dry_run else 'freed'} {garbage.bytes / 1e6:.1f} MB in {len(garbage.remove)} "
        f"folder(s); kept {len(garbage.kept)} entries the stage links or state.json point to "
        "(and cache/.work, the resumable state of interrupted stages)"
    )
    return garbage


def cmd_gc(args) -> int:
    collect(Path(args.out), args.dry_run)
    return 0


def add_parser(sub) -> argparse.ArgumentParser:
    g = sub.add_parser(
        "gc",
        help="remove cache entries no stage link or state.json points to",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    g.add_argument("out", help="an output folder of an earlier run")
    g.add_argument("--dry-run", action="store_true", help="list what would be removed, remove nothing")
    g.set_defaults(func=cmd_gc)
    return g
