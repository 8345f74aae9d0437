"""SIGTERM and SIGHUP handled as Ctrl-C by the commands that own other processes; ending one they started."""

from __future__ import annotations

import signal
import subprocess
import threading
from contextlib import contextmanager
from typing import Any, Iterator

__all__ = ["INTERRUPTING", "Interrupted", "end_process", "interrupted_by_signals"]


class Interrupted(KeyboardInterrupt):
    """SIGTERM or SIGHUP (``kill``, a closed terminal, a service manager, ``docker stop``), as Ctrl-C.

    A ``KeyboardInterrupt``, so that the code that stops a run on Ctrl-C stops it on these
    too: ``auvfleet run``'s launcher tells the world to stop (it writes a partial record),
    ends every process of the run and exits 4. Left to their default action these signals
    end the launcher alone and leave its children running with nobody to stop them.
    """

    def __init__(self, signum: int) -> None:
        self.signal_name = signal.Signals(signum).name
        super().__init__(self.signal_name)


#: the signals the launcher turns into :class:`Interrupted` while a run lasts
INTERRUPTING = (signal.SIGTERM, signal.SIGHUP)


@contextmanager
def interrupted_by_signals(*, once: bool = True) -> Iterator[None]:
    """While the block runs, SIGTERM and SIGHUP raise :class:`Interrupted` in the main thread.

    ``once``: after the first, further ones are ignored until the block ends (the cleanup
    that follows must not be cut short). Elsewhere than in the main thread (where Python
    runs signal handlers) a no-op.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_signal(signum: int, frame: Any) -> None:  # noqa: ARG001 - signal API
        if once:
            for s in INTERRUPTING:
                signal.signal(s, signal.SIG_IGN)
        raise Interrupted(signum)

    previous = {s: signal.signal(s, on_signal) for s in INTERRUPTING}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def end_process(proc: "subprocess.Popen | None", *, sig: int = signal.SIGTERM, grace: float = 10.0) -> None:
    """End ``proc`` (one this process started) if it still runs: ``sig``, then SIGKILL after ``grace`` s."""
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(sig)
    try:
        proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)
