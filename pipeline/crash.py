"""An unexpected exception (a bug, or a fault no check foresaw) as a message instead of a traceback.

The engine marks an exception escaping a stage with `StageWhere` (`mark`); `describe` turns any
exception into a message that names the stage, the file or configuration key involved where they
are known, and what to do, after writing the full traceback to the run's log (OUT/log.txt, or a
file in the system's temporary folder when no output folder is known).
"""

from __future__ import annotations

import sys
import tempfile
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

LOG_FILE = "log.txt"
"""The output folder's log of unexpected errors (appended, one traceback per failed command)."""
REPO_ROOT = Path(__file__).resolve().parent.parent


@dataclass
class StageWhere:
    """Where an exception escaped a stage: its name, its input entries (dependency -> folder),
    its scratch folder and the run's output folder."""

    stage: str
    inputs: dict[str, Path]
    work: Path
    out: Path


def mark(e: BaseException, where: StageWhere) -> None:
    """Attach `where` to `e` (the first mark wins: the innermost stage)."""
    if getattr(e, "rtrf_where", None) is None:
        try:
            e.rtrf_where = where
        except AttributeError:  # an exception type without a __dict__: the message names no stage
            pass


def _origin(e: BaseException) -> str:
    """file:line (function) of the innermost frame in this repository's code, or of the last frame."""
    frames = traceback.extract_tb(e.__traceback__)
    ours = [f for f in frames if Path(f.filename).resolve().is_relative_to(REPO_ROOT)]
    f = (ours or frames or [None])[-1]
    if f is None:
        return "unknown place"
    path = Path(f.filename).resolve()
    shown = path.relative_to(REPO_ROOT) if path.is_relative_to(REPO_ROOT) else path
    return f"{shown}:{f.lineno} ({f.name})"


def _fix(e: BaseException, stage: str | None) -> str:
    """What a user can do about `e`, by its kind."""
    section = f" (the {stage}.* keys)" if stage else ""
    if isinstance(e, MemoryError) or type(e).__name__ == "OutOfMemoryError":
        return (
            f"the machine ran out of memory: lower the sizes of this stage{section}, e.g. "
            "train.batch_rays, train.max_side or ingest.max_side, or free memory, and run the same command again"
        )
    if isinstance(e, PermissionError):
        return "give this user permission to read the file named above (or write its folder), then run again"
    if isinstance(e, OSError) and e.filename:
        return "check that the file named above exists and is readable, then run the same command again"
    return (
        f"this is a bug or an input nothing checks yet: if you changed settings of this stage{section}, "
        "try the preset's values; otherwise report it with the traceback from the log. Finished stages "
        "are cached, so the same command resumes where this one stopped"
    )


def log_path(out: Path | None) -> Path:
    """OUT/log.txt where `out` is a folder, else a file in the system's temporary folder."""
    if out is not None and Path(out).is_dir():
        return Path(out) / LOG_FILE
    return Path(tempfile.gettempdir()) / f"rtrf-pipeline-error-{time.strftime('%Y%m%d-%H%M%S')}.txt"


def write_log(e: BaseException, path: Path, argv: list[str]) -> Path | None:
    """Append the command and the traceback of `e` to `path`; None when it cannot be written (a full
    disk, say): the message then points to --debug only."""
    text = f"=== {time.strftime('%Y-%m-%d %H:%M:%S')} rtrf-pipeline {' '.join(argv)}\n" + "".join(
        traceback.format_exception(e)
    )
    try:
        with open(path, "a") as f:
            f.write(text)
    except OSError:
        return None
    return path


def describe(e: BaseException, argv: list[str], out: Path | None) -> str:
    """The message for unexpected exception `e` of the command `argv`, whose output folder is `out`
    (None when the command has none); writes the traceback to the log first."""
    where: StageWhere | None = getattr(e, "rtrf_where", None)
    stage = where.stage if where else None
    log = write_log(e, log_path(where.out if where else out), argv)
    lines = [
        f"{'stage ' + stage if stage else 'rtrf-pipeline'} failed: unexpected {type(e).__name__}: {e}",
        f"  raised at {_origin(e)}",
    ]
    if isinstance(e, OSError) and e.filename:
        lines.append(f"  file: {e.filename}")
    if isinstance(e, KeyError) and e.args:
        lines.append(f"  missing key: {e.args[0]!r}")
    if where:
        inputs = ", ".join(f"{d} {p}" for d, p in where.inputs.items()) or "the input folder"
        lines.append(f"  stage input: {inputs}; its settings: the {stage}.* keys of {where.out / 'config.yaml'}")
    lines.append(
        "  traceback: "
        + (f"written to {log}" if log else "not written (the log could not be written)")
        + "; run again with --debug to print it here"
    )
    lines.append(f"  fix: {_fix(e, stage)}")
    return "\n".join(lines)


def print_traceback(e: BaseException) -> None:
    traceback.print_exception(e, file=sys.stderr)
