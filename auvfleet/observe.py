"""``auvfleet observe``: a running fleet's live progress, seen from outside.

An outside client of the fleet's router subscribes to ``world/progress`` and watches
the world's liveliness token; with a security profile it is the ``observer``, which
the router's access-control list lets subscribe to everything and publish nothing
(protocol.security). One line per change of the progress, at most one a second
while nothing changes; it returns when the world says the mission is done or its
token vanishes.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from auvfleet.protocol import keys
from auvfleet.protocol.codec import DecodeError, decode_progress
from auvfleet.protocol.limits import PROGRESS_MAX_BYTES
from auvfleet.protocol.security import Security
from auvfleet.protocol.transport import Bus, BusOpenError
from auvfleet.protocol.zenoh_config import make_config

__all__ = ["ObserveError", "observe"]


class ObserveError(ConnectionError):
    """The router could not be reached, or refused this client."""


def observe(
    endpoint: str, *, fleet: str, security: Security | None = None, timeout: float = 10.0,
    say: Callable[[str], None] = print, max_s: float | None = None,
) -> int:
    """Print the fleet's progress until the mission is done or the world goes; returns 0 (or 1: no world seen).

    ``max_s``: give up after this many seconds (None: wait as long as the world lives).
    """
    keys.validate_fleet(fleet)
    config = make_config(mode="client", connect=[endpoint], connect_timeout_ms=int(timeout * 1000), security=security)
    try:
        bus = Bus(config).__enter__()
    except BusOpenError as exc:
        raise ObserveError(f"{endpoint}: {exc}") from None
    try:
        bus.subscribe(keys.progress_key(fleet), "progress", max_bytes=PROGRESS_MAX_BYTES)
        bus.watch_liveliness(keys.world_token(fleet), "world")
        say(f"observing fleet {fleet} at {endpoint}" + (f" as {security.identity} ({security.scheme})" if security else ""))
        seen_world = False
        last: tuple | None = None
        t_start = time.monotonic()
        t_line = 0.0
        while max_s is None or time.monotonic() - t_start < max_s:
            item = bus.inbox.get(timeout=0.5)
            if item is None:
                if not seen_world and time.monotonic() - t_start > timeout:
                    say(f"no world on fleet {fleet} after {timeout:g} s")
                    return 1
                continue
            if item.tag == "world":
                if item.kind == "put":
                    seen_world = True
                    continue
                say("the world is gone")
                return 0
            if item.refused is not None:
                continue
            try:
                p = decode_progress(item.payload)
            except DecodeError:
                continue  # (only the world may publish here under the ACL; without one, anyone)
            seen_world = True
            state = (p.starting, p.live, p.stops, p.done)
            if state != last or time.monotonic() - t_line >= 1.0:
                last, t_line = state, time.monotonic()
                if p.starting:
                    say(f"starting: {p.live} of {p.agents} agents up")
                else:
                    say(f"t = {p.t:.1f} / {p.t_end:.0f} s, {p.stops} stops, {p.live} live" + (", done" if p.done else ""))
            if p.done:
                return 0
        return 0
    finally:
        bus.close()
