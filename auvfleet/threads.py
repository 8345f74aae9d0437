"""Python threads under their own names in the OS too (``top -H``, ``ps -L``, /proc/<pid>/task/*/comm).

CPython names a thread only for itself: the OS sees every thread of a process as
``python``. Where one thread's share of the CPU is the question (a watcher's encoding
against its relay, bench/bench_view.py), :func:`os_name` gives the calling thread the
name Linux keeps for it (at most 15 bytes). Elsewhere it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

__all__ = ["os_name"]

_PR_SET_NAME = 15
_libc = None


def os_name(name: str) -> None:
    """The calling thread's OS name: ``name`` cut to 15 bytes (best effort; Linux only)."""
    global _libc
    if not sys.platform.startswith("linux"):
        return
    try:
        if _libc is None:
            _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        _libc.prctl(_PR_SET_NAME, ctypes.c_char_p(name.encode("utf-8")[:15]), 0, 0, 0)
    except (OSError, AttributeError):
        pass
