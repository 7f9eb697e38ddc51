"""Content-addressed cache entries committed atomically, with a manifest of file checksums."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import uuid
from pathlib import Path

MANIFEST = "manifest.json"
TIMINGS = "timings.json"
"""Run times a stage records: checksummed like every file, but left out of the content digest, so
a deterministic stage rebuilt at another speed does not re-run what depends on it."""


def file_digest(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def tree_files(root: Path) -> list[Path]:
    """Regular files under root, sorted, relative to root (the manifest itself excluded)."""
    out = []
    for dirpath, _, files in os.walk(root):
        for name in files:
            rel = Path(dirpath, name).relative_to(root)
            if rel.as_posix() != MANIFEST:
                out.append(rel)
    return sorted(out)


def json_digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def write_manifest(entry: Path, meta: dict) -> dict:
    """Checksum every file of the entry and write manifest.json (last)."""
    files = {
        rel.as_posix(): {"sha256": file_digest(entry / rel), "bytes": (entry / rel).stat().st_size}
        for rel in tree_files(entry)
    }
    manifest = dict(meta, files=files)
    content = {k: v["sha256"] for k, v in files.items() if Path(k).name != TIMINGS}
    manifest["digest"] = json_digest({"files": content, "key": meta.get("key")})
    tmp = entry / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1, default=str))
    tmp.replace(entry / MANIFEST)
    return manifest


def _well_formed(manifest) -> bool:
    """The structure write_manifest gives: a mapping whose "files" maps each relative path to
    {"sha256": str, "bytes": int} and whose "digest" is a str."""
    if not isinstance(manifest, dict) or not isinstance(manifest.get("digest"), str):
        return False
    files = manifest.get("files")
    return isinstance(files, dict) and all(
        isinstance(info, dict)
        and isinstance(info.get("sha256"), str)
        and isinstance(info.get("bytes"), int)
        and not isinstance(info.get("bytes"), bool)
        for info in files.values()
    )


def verify(entry: Path) -> tuple[dict | None, str]:
    """(manifest, "") when the entry is complete and unmodified, else (None, what is wrong)."""
    path = entry / MANIFEST
    if not entry.is_dir():
        return None, "no entry"
    if not path.exists():
        return None, "entry has no manifest (partial)"
    try:
        manifest = json.loads(path.read_text())
    except (ValueError, OSError):  # OSError: unreadable file; ValueError: not JSON, or not UTF-8
        return None, "manifest unreadable"
    if not _well_formed(manifest):
        return None, "manifest malformed"
    files = manifest["files"]
    present = {p.as_posix() for p in tree_files(entry)}
    for rel, info in files.items():
        f = entry / rel
        if rel not in present:
            return None, f"file {rel} missing"
        if f.stat().st_size != info["bytes"] or file_digest(f) != info["sha256"]:
            return None, f"file {rel} changed"
    extra = present - set(files)
    if extra:
        return None, f"unexpected file {sorted(extra)[0]}"
    return manifest, ""


def new_tmp_dir(cache_root: Path, stage: str) -> Path:
    tmp = cache_root / ".tmp" / f"{stage}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir(parents=True)
    return tmp


def commit(tmp: Path, entry: Path) -> None:
    """Move a finished tmp folder into place; an old (invalid) entry is moved aside first."""
    entry.parent.mkdir(parents=True, exist_ok=True)
    if entry.exists():
        trash = entry.parent / f".trash-{entry.name}-{uuid.uuid4().hex[:6]}"
        entry.rename(trash)
        shutil.rmtree(trash, ignore_errors=True)
    tmp.rename(entry)


def clean_tmp(cache_root: Path) -> None:
    """Remove leftovers of interrupted runs (temporary folders, trash)."""
    shutil.rmtree(cache_root / ".tmp", ignore_errors=True)
    for trash in cache_root.glob("*/.trash-*"):
        shutil.rmtree(trash, ignore_errors=True)
