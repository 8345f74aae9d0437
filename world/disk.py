"""A full disk or an I/O error while a run writes, said in one line (issue 24, item 2).

The world's journal (events.jsonl), the logs and the record (summary.json) are written
as the run goes; when the file system refuses (ENOSPC, EDQUOT, EIO, EROFS, or any other
``OSError``), the run does not die with a traceback: its outcome is ``aborted`` with
:func:`aborted_by`'s sentence, which names the file, the instant, what is whole (the
journal up to stop k) and that ``auvfleet record RUN_DIR`` rebuilds the record from it
once there is space.
"""

from __future__ import annotations

import errno
from pathlib import Path

__all__ = ["DiskError", "what_failed", "aborted_by"]

_NAMES = {
    errno.ENOSPC: "disk full",
    errno.EDQUOT: "disk quota exceeded",
    errno.EIO: "I/O error",
    errno.EROFS: "read-only file system",
}


class DiskError(OSError):
    """Writing a run's file failed: ``str()`` is the one line to tell the user (errno kept)."""


def what_failed(exc: OSError) -> str:
    """``disk full``, ``I/O error``, ``read-only file system``, ... (or the OS's own words)."""
    return _NAMES.get(exc.errno or 0) or (exc.strerror or str(exc)).lower()


def aborted_by(exc: OSError, path: Path, *, t: float | None, whole: str, run_dir: Path) -> str:
    """The record's ``aborted`` for a write to ``path`` that failed with ``exc`` at virtual time ``t``.

    ``whole``: what is on disk and whole, e.g. "events.jsonl is whole up to stop 12".
    """
    at = f" at t = {t:.3f} s" if t is not None else ""
    return (f"{what_failed(exc)} writing {path}{at}: {whole}; `auvfleet record {run_dir}` rebuilds the record "
            "once there is space")
