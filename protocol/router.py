"""A Zenoh router inside a Python process (the pip package ships no ``zenohd``), and client sessions.

:func:`run_router` is ``auvfleet router``; :func:`open_router` hosts one in another
process (the launcher, a test); :func:`open_client` a client session to one.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from types import FrameType
from typing import Any

from .security import Security
from .transport import BusOpenError, zenoh
from .zenoh_config import DEFAULT_CONNECT_TIMEOUT_MS, make_config

__all__ = ["open_client", "open_router", "run_router"]


@contextmanager
def open_router(listen: Sequence[str], *, lease_ms: int | None = 1000,
                security: Security | None = None, connect: Sequence[str] = ()) -> Iterator[zenoh.Session]:
    """Open a router-mode session listening on `listen`, closed on exit.

    For hosting the router inside another process (the launcher, a test).

    Parameters
    ----------
    listen : sequence of str
        ``tcp/HOST:PORT`` endpoints, at least one.
    lease_ms : int or None
        Link lease, see :func:`make_config`.
    security : Security or None
        A router's profile (loaded with ``hub=True``), see :func:`make_config`.
    connect : sequence of str
        Other routers to link to (see :func:`run_router`).

    Yields
    ------
    zenoh.Session
    """
    if not listen:
        raise ValueError("a router needs at least one listen endpoint")
    with _session(make_config(mode="router", listen=listen, connect=connect, lease_ms=lease_ms, security=security),
                  f"could not open a router listening on {list(listen)}") as session:
        yield session


@contextmanager
def open_client(connect: Sequence[str], *, lease_ms: int | None = 1000,
                connect_timeout_ms: int = DEFAULT_CONNECT_TIMEOUT_MS,
                security: Security | None = None) -> Iterator[zenoh.Session]:
    """Open a client session to the router at ``connect``, closed on exit.

    ``open`` keeps retrying for ``connect_timeout_ms`` (a router that is still
    starting, such as a world process that is its fleet's router).

    Raises
    ------
    BusOpenError
        If no router answered in time.
    """
    with _session(make_config(mode="client", connect=connect, lease_ms=lease_ms, connect_timeout_ms=connect_timeout_ms,
                              security=security),
                  f"could not connect to a router at {list(connect)}") as session:
        yield session


@contextmanager
def _session(config: zenoh.Config, failed: str) -> Iterator[zenoh.Session]:
    """A session opened from config and always closed; BusOpenError(failed: why) if it cannot open."""
    try:
        session = zenoh.open(config)
    except zenoh.ZError as err:
        raise BusOpenError(f"{failed}: {err}") from err
    try:
        yield session
    finally:
        session.close()


def run_router(
    *,
    listen: Sequence[str],
    stop: threading.Event | None = None,
    lease_ms: int | None = 1000,
    poll_s: float = 0.1,
    security: Security | None = None,
    connect: Sequence[str] = (),
) -> None:
    """Run a router listening on `listen` until `stop` is set or SIGINT/SIGTERM.

    With `connect` it also links to other routers (one per host, meshed: Zenoh's own
    router-to-router routing carries data and liveliness tokens between their clients;
    a lost link is retried for as long as the router runs).

    Signal handlers are installed only when called from the main thread, and
    the previous handlers are restored on return. From another thread, pass
    `stop`.

    Parameters
    ----------
    listen : sequence of str
        ``tcp/HOST:PORT`` endpoints, at least one.
    stop : threading.Event, optional
        Set it to make the router close and return.
    lease_ms : int or None
        Link lease, see :func:`make_config`.
    poll_s : float
        How often `stop` is checked, in seconds.
    security : Security or None
        The router's profile (its access-control list), see :func:`open_router`.
    connect : sequence of str
        ``tcp/HOST:PORT`` endpoints of other routers to link to.
    """
    signalled = threading.Event()
    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():

        def on_signal(signum: int, frame: FrameType | None) -> None:
            signalled.set()

        for signum in (signal.SIGINT, signal.SIGTERM):
            previous[signum] = signal.signal(signum, on_signal)
    try:
        with open_router(listen, lease_ms=lease_ms, security=security, connect=connect):
            while not signalled.wait(poll_s):
                if stop is not None and stop.is_set():
                    break
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
