"""A DAG of cached stages.

A stage's cache key hashes (name, version, effective parameters, the content digests of its
inputs' entries, the versions of libraries that change its result, the digests of the source files
that compute it (`pipeline.code_digest`), and for the first stage the content of the input files); the manifest's checksums catch an entry changed or cut short. Entries live in OUT/cache/<stage>/<key>;
OUT/<stage> links to the entry the last run used. Each run prints, per stage, `ran` (and why) or
`reused`. A lock keeps two runs from writing one output folder at once.
"""

from __future__ import annotations

import fcntl
import importlib.metadata
import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from . import cache
from .crash import StageWhere, mark
from .errors import PipelineError
from .safe_write import DISK_FULL, disk_full_error, write_text_atomic


@dataclass
class StageContext:
    """What a stage's run function gets.

    out: the (temporary) folder to write outputs into; inputs: dependency name -> its entry folder;
    work: a persistent scratch folder for this key (resumable state such as checkpoints);
    params: the stage's effective parameters; log: prints a line under the stage's name.
    """

    name: str
    out: Path
    inputs: dict[str, Path]
    work: Path
    params: dict
    source: Path | None
    log: Callable[[str], None]


@dataclass
class Stage:
    """name, version (bump when the stage's output changes for the same inputs), deps, and:
    params(plan) -> the effective parameters; run(ctx) -> a JSON-able summary dict."""

    name: str
    version: int
    deps: list[str]
    params: Callable[[object], dict]
    run: Callable[[StageContext], dict]
    libraries: list[str] = field(default_factory=list)
    hashes_source: bool = False  # the key includes a digest of the input folder's files
    code: dict[str, str] = field(default_factory=dict)  # module -> source digest of the code computing it


def library_versions(names: list[str]) -> dict[str, str]:
    out = {}
    for n in names:
        try:
            out[n] = importlib.metadata.version(n)
        except importlib.metadata.PackageNotFoundError:
            out[n] = "absent"
    return out


def source_digest(path: Path) -> str:
    """Digest of a file or folder: names, sizes and contents of every file (hidden files skipped)."""
    path = Path(path)
    if path.is_file():
        return cache.file_digest(path)
    items = []
    for rel in cache.tree_files(path):
        if any(part.startswith(".") for part in rel.parts):
            continue
        items.append((rel.as_posix(), cache.file_digest(path / rel)))
    return cache.json_digest(items)


class OutputLock:
    """An exclusive lock on OUT/.lock; a second run stops with a clear message."""

    def __init__(self, out: Path) -> None:
        self.path = out / ".lock"
        self.fd = None

    def __enter__(self):
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self.fd)
            holder = self.path.read_text().strip() or "another process"
            raise PipelineError(
                f"{self.path.parent}: another run is using this output folder ({holder})",
                "wait for it to finish, or pass a different --out",
            ) from None
        os.ftruncate(self.fd, 0)
        os.write(self.fd, f"pid {os.getpid()}".encode())
        return self

    def __exit__(self, *exc):
        os.ftruncate(self.fd, 0)
        fcntl.flock(self.fd, fcntl.LOCK_UN)
        os.close(self.fd)


def _diff(old: dict, new: dict, prefix: str = "") -> list[str]:
    changes = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k, "<absent>"), new.get(k, "<absent>")
        if isinstance(a, dict) and isinstance(b, dict):
            changes += _diff(a, b, f"{prefix}{k}.")
        elif a != b:
            changes.append(f"{prefix}{k}: {a} -> {b}")
    return changes


@dataclass
class StageResult:
    name: str
    action: str  # "ran" | "reused"
    reason: str
    key: str
    entry: Path
    seconds: float
    summary: dict


class Engine:
    """Runs the stages a target set needs, in dependency order, against OUT/cache."""

    def __init__(
        self, stages: list[Stage], out: Path, plan, source: Path | None, echo: Callable[[str], None] = print
    ) -> None:
        self.stages = {s.name: s for s in stages}
        self.out = Path(out)
        self.cache_root = self.out / "cache"
        self.plan = plan
        self.source = source
        self.echo = echo

    def needed(self, targets: list[str]) -> list[str]:
        order, seen = [], set()

        def visit(name: str) -> None:
            if name in seen:
                return
            seen.add(name)
            for d in self.stages[name].deps:
                visit(d)
            order.append(name)

        for t in targets:
            visit(t)
        return order

    def key_material(self, stage: Stage, dep_digests: dict[str, str]) -> dict:
        material = {
            "stage": stage.name,
            "version": stage.version,
            "params": stage.params(self.plan),
            "inputs": dep_digests,
            "libraries": library_versions(stage.libraries),
            "code": stage.code,
        }
        if stage.hashes_source and self.source is not None:
            material["source"] = source_digest(self.source)
        return material

    def state(self) -> dict:
        path = self.out / "state.json"
        if path.exists():
            try:
                return json.loads(path.read_text())
            except ValueError:
                return {}
        return {}

    def _save_state(self, state: dict) -> None:
        write_text_atomic(self.out / "state.json", json.dumps(state, indent=1, default=str))

    def _why(self, name: str, material: dict, problem: str, previous: dict | None, forced: bool) -> str:
        if forced:
            return "forced"
        if previous and previous.get("key") and previous["key"] != cache.json_digest(material):
            changes = _diff(previous.get("material", {}), material)
            if changes:
                return "changed " + "; ".join(changes[:4]) + (" ..." if len(changes) > 4 else "")
        if problem and problem != "no entry":
            return f"cache entry invalid: {problem}"
        return "no cache entry"

    def _check_links(self, names: list[str]) -> None:
        """Stop before any stage runs where OUT/<name> is a file or folder and not this tool's link."""
        for name in names:
            link = self.out / name
            if link.exists() and not link.is_symlink():
                raise PipelineError(
                    f"{link}: is a {'folder' if link.is_dir() else 'file'}, not this tool's link "
                    f"to the {name} stage's output, so it is left as it is",
                    f"move it out of {self.out} and run the same command again",
                )

    def _link(self, name: str, entry: Path) -> None:
        """Point OUT/<name> at `entry`; only a link is ever replaced (see `_check_links`)."""
        link = self.out / name
        if link.is_symlink():
            link.unlink()
        link.symlink_to(os.path.relpath(entry, self.out))

    def run(
        self, targets: list[str], force: set[str] = frozenset(), on_locked: Callable[[], None] | None = None
    ) -> list[StageResult]:
        """Run what `targets` need; `on_locked` runs first, once the output folder is locked."""
        self.cache_root.mkdir(parents=True, exist_ok=True)
        with OutputLock(self.out):
            if on_locked is not None:
                on_locked()
            cache.clean_tmp(self.cache_root)
            self._check_links(self.needed(targets))
            state = self.state()
            results, digests, entries = [], {}, {}
            for name in self.needed(targets):
                stage = self.stages[name]
                material = self.key_material(stage, {d: digests[d] for d in stage.deps})
                key = cache.json_digest(material)
                entry = self.cache_root / name / key[:16]
                manifest, problem = cache.verify(entry)
                previous = state.get(name)
                forced = name in force
                t0 = time.time()
                if manifest is not None and not forced:
                    action, reason = "reused", "cache entry valid"
                    self.echo(f"[{name}] reused ({key[:12]})")
                else:
                    reason = self._why(name, material, problem, previous, forced)
                    self.echo(f"[{name}] running: {reason}")
                    manifest = self._execute(stage, material, key, entry, entries)
                    action = "ran"
                # Downstream keys chain this entry's content digest: a rebuilt entry re-runs its
                # dependents exactly when its outputs changed (run times in timings.json excluded).
                digests[name] = manifest["digest"]
                entries[name] = entry
                self._link(name, entry)
                seconds = round(time.time() - t0, 3)
                results.append(StageResult(name, action, reason, key, entry, seconds, manifest.get("summary", {})))
                state[name] = {
                    "key": key,
                    "material": material,
                    "entry": str(entry.relative_to(self.out)),
                    "action": action,
                    "reason": reason,
                    "seconds": manifest.get("seconds"),
                    "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
                }
                self._save_state(state)
                if action == "ran":
                    self.echo(f"[{name}] done in {seconds:.1f} s")
            return results

    def _execute(self, stage: Stage, material: dict, key: str, entry: Path, entries: dict[str, Path]) -> dict:
        tmp = cache.new_tmp_dir(self.cache_root, stage.name)
        work = self.cache_root / ".work" / f"{stage.name}-{key[:16]}"
        work.mkdir(parents=True, exist_ok=True)
        ctx = StageContext(
            stage.name,
            tmp,
            {d: entries[d] for d in stage.deps},
            work,
            material["params"],
            self.source,
            lambda msg: self.echo(f"[{stage.name}] {msg}"),
        )
        t0 = time.time()
        try:
            summary = stage.run(ctx) or {}
            meta = {
                "stage": stage.name,
                "key": key,
                "material": material,
                "summary": summary,
                "seconds": round(time.time() - t0, 3),
                "created": time.strftime("%Y-%m-%d %H:%M:%S"),
            }
            manifest = cache.write_manifest(tmp, meta)
            cache.commit(tmp, entry)
        except BaseException as e:
            shutil.rmtree(tmp, ignore_errors=True)
            if isinstance(e, OSError) and e.errno in DISK_FULL:
                raise disk_full_error(e, stage.name, self.out) from None
            mark(e, StageWhere(stage.name, ctx.inputs, work, self.out))  # the message names the stage
            raise
        shutil.rmtree(work, ignore_errors=True)
        return manifest
