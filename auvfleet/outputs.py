"""Where a command writes: run directories that no other run shares, and files that replace nothing unasked.

A run directory is one run's (issue 24): a default name (``runs/<name>-<time>``) is
created exclusively (``os.mkdir`` fails if it exists), with ``-2``, ``-3``, ... appended
while another run, started in the same second or in parallel, holds it; a directory
named with ``--out`` is used when it is new or empty, refused when it holds anything
(:class:`OutputError`, exit 2) unless ``overwrite``, which empties it first so that
nothing of the old run is mixed into the new one. A file named for output (``compose
-o``, ``export --mcap``) is refused when it exists, unless ``overwrite``. Nothing here
creates a folder it was not asked for: the parent of a named output must exist, except
the default ``runs/`` folder itself.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

__all__ = ["OutputError", "claim_dir", "default_dir", "check_file", "check_port", "empty_dir", "RUNS"]

#: the folder default run directories go into (relative to the working directory)
RUNS = Path("runs")

#: how many suffixes a default name tries before giving up (a full folder, or a bug)
_TRIES = 1000


class OutputError(ValueError):
    """An output path that cannot be used as asked: it names the path and what is wrong with it."""


def empty_dir(path: Path) -> None:
    """Remove everything inside ``path`` (``--overwrite``), keeping the directory itself."""
    for child in path.iterdir():
        if child.is_dir() and not child.is_symlink():
            shutil.rmtree(child)
        else:
            child.unlink()


def _parent_exists(path: Path, option: str) -> None:
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(f"{option} {path}: its folder {parent} does not exist (create it first)")


def claim_dir(path: Path, *, overwrite: bool = False, option: str = "--out") -> Path:
    """Make ``path`` this run's directory: create it, or take it if it is an empty directory.

    Raises :class:`OutputError` if it holds anything (unless ``overwrite``: then it is
    emptied), if it is not a directory, or if its parent folder does not exist.
    """
    path = Path(path)
    _parent_exists(path, option)
    try:
        path.mkdir()
        return path
    except FileExistsError:
        pass
    except OSError as exc:
        raise OutputError(f"{option} {path}: cannot create it ({exc.strerror})") from None
    if not path.is_dir():
        raise OutputError(f"{option} {path}: exists and is not a directory")
    if any(path.iterdir()):
        if not overwrite:
            raise OutputError(f"{option} {path}: the directory is not empty (another run's?); choose a new one, "
                              "or --overwrite to empty it first")
        try:
            empty_dir(path)
        except OSError as exc:
            raise OutputError(f"{option} {path}: cannot empty it ({exc})") from None
    return path


def default_dir(stem: str, *, base: Path = RUNS, now: float | None = None) -> Path:
    """A new directory ``base/<stem>-<YYYYmmdd-HHMMSS>``, created exclusively (``-2``, ``-3``... if taken).

    ``base`` is created if missing (it is the documented default); two runs started in
    the same second, in parallel, each get a directory of their own.
    """
    base.mkdir(parents=True, exist_ok=True)
    name = f"{stem}-{time.strftime('%Y%m%d-%H%M%S', time.localtime(now))}"
    for n in range(1, _TRIES + 1):
        path = base / (name if n == 1 else f"{name}-{n}")
        try:
            os.mkdir(path)
            return path
        except FileExistsError:
            continue
    raise OutputError(f"{base}: {_TRIES} run directories named {name}* already exist")


def check_file(path: Path, *, overwrite: bool = False, option: str = "-o") -> Path:
    """A file about to be written: its folder must exist; an existing file is refused unless ``overwrite``."""
    path = Path(path)
    _parent_exists(path, option)
    if path.is_dir():
        raise OutputError(f"{option} {path}: is a directory, not a file")
    if path.exists() and not overwrite:
        raise OutputError(f"{option} {path}: the file exists; choose a new name, or --overwrite to replace it")
    return path


def check_port(port: int, *, host: str = "127.0.0.1", option: str = "--port") -> int:
    """A TCP port to serve on, checked before anything starts: 0 (a free one) or 1-65535 and free now on ``host``.

    Raises :class:`OutputError` naming the option, the port and why (out of range, in use).
    """
    import socket

    if not 0 <= port <= 65535:
        raise OutputError(f"{option} {port}: not a port (0 for a free one, or 1-65535)")
    if port == 0:
        return port
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server will: only a listener is in use
        try:
            s.bind((host, port))
        except OSError as exc:
            raise OutputError(f"{option} {port}: cannot serve on {host}:{port} ({exc.strerror or exc})") from None
    return port
