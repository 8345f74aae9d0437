"""Timestamps of every put, delivery and wait of a process, for the critical path of a stop.

Off unless ``AUVFLEET_TRACE`` names a directory when the process starts: then
:class:`protocol.transport.Bus` and :class:`protocol.transport.Inbox` note, with
``time.monotonic_ns`` (one clock for every process of the machine),

- ``("put", key, start, end)``: a publication, from the call to its return;
- ``("cb", key, t)``: a sample handed to the process by zenoh (its callback ran);
- ``("get", key, start, end)``: the main loop waited for its inbox and got ``key``
  (``""``: nothing came in time);

and the Bus writes them to ``DIR/trace-<pid>.json`` when it closes. ``bench/bench_stop.py``
matches the world's puts of steps with each agent's deliveries and acks and prints where
a stop's time goes. Disabled, each hook costs one global read.
"""

from __future__ import annotations

import json
import os
import time

__all__ = ["ENV", "TRACE", "dump", "note"]

ENV = "AUVFLEET_TRACE"

#: the events noted so far, or None when tracing is off
TRACE: list[tuple] | None = [] if os.environ.get(ENV) else None

now = time.monotonic_ns


def note(*event: object) -> None:
    """Append one event (only call it when :data:`TRACE` is not None)."""
    TRACE.append(event)  # type: ignore[union-attr]


def dump() -> str | None:
    """Write the events to ``$AUVFLEET_TRACE/trace-<pid>.json``; return the path (None when off)."""
    if TRACE is None:
        return None
    out = os.environ[ENV]
    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, f"trace-{os.getpid()}.json")
    with open(path, "w", encoding="utf-8") as f:
        json.dump(TRACE, f)
    return path
