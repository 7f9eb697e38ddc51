"""Writing the run's own small files (state.json, config.yaml) whole or not at all, and a full
disk reported as a message instead of a traceback."""

from __future__ import annotations

import errno
import os
from pathlib import Path

from .errors import PipelineError

DISK_FULL = (errno.ENOSPC, errno.EDQUOT)
"""OSError numbers reported as a full disk (clear message instead of a traceback)."""


def disk_full_error(e: OSError, what: str, out: Path) -> PipelineError:
    """The message for a full disk while `what` (a stage name or a file) was written under `out`."""
    where = f": {e.filename}" if e.filename else ""
    return PipelineError(
        f"{what}: the disk is full ({e.strerror}{where})",
        f"free space where {out} lives and run the same command again: "
        "finished stages and the previous entries are kept",
    )


def write_text_atomic(path: Path, text: str) -> None:
    """Write `text` to `path` through a temporary file in the same folder, flushed to the disk and
    renamed over `path`: a reader (or a run after a crash) sees the old file or the new one, never
    a part. A full disk raises a PipelineError (disk_full_error) and leaves the old file as it was."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        tmp.unlink(missing_ok=True)
        if isinstance(e, OSError) and e.errno in DISK_FULL:
            raise disk_full_error(e, str(path), path.parent) from None
        raise
