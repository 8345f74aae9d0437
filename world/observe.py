"""The journal for observers (``auvfleet view``): published as it is written, while anyone watches.

The world's shell writes the core's journal to events.jsonl after every batch
(:class:`~world.events.EventsWriter`). :class:`Observers` puts the same lines, as they
are written (not encoded twice), on ``auv/<fleet>/world/view`` (protocol/keys.py), but
only while a subscriber matches that key (a Zenoh matching listener: a run nobody
watches pays one attribute read per batch), with congestion control DROP: a slow or
frozen viewer loses lines, it never makes the world wait. A viewer that joins late or
missed lines asks the queryable ``auv/<fleet>/world/journal?from=N`` for the lines
from index N on (read back from events.jsonl, at most :data:`REPLY_MAX_BYTES` a reply).
"""

from __future__ import annotations

import logging
import time
from typing import Any

from protocol import keys
from protocol.transport import Bus

from .events import EventsWriter

__all__ = ["Observers", "REPLY_MAX_BYTES", "parse_chunk"]

log = logging.getLogger("auvfleet.world")

#: lines are put at most this often (a chunk holds what came meanwhile): the page draws at 10 Hz anyway,
#: and one put per batch cost the world 14 ms of CPU over example 3's 0.4 s mission (250 puts)
VIEW_EVERY_S = 0.1

#: the largest catch-up reply (the link refuses messages above 16 MiB); a viewer asks again for the rest
REPLY_MAX_BYTES = 4 * 1024 * 1024


def parse_chunk(payload: bytes) -> tuple[int, list[str]]:
    """A view or journal payload: (index of its first entry, its JSON lines). ValueError if malformed."""
    text = payload.decode("utf-8")
    first, _, rest = text.partition("\n")
    seq = int(first)
    if seq < 0:
        raise ValueError(f"negative entry index {seq}")
    return seq, [line for line in rest.split("\n") if line]


class Observers:
    """Writes the journal to events.jsonl and, while anyone subscribes, to the fleet's view key."""

    def __init__(self, bus: Bus, fleet: str, events: EventsWriter) -> None:
        self.events = events
        self.feed = bus.declare_feed(keys.view_key(fleet))
        self.published = 0  # chunks put on the view key (for the log)
        self.put_s = 0.0  # wall time spent putting them
        self._first = 0  # index of the first line not yet put
        self._held: list[str] = []  # lines written since the last put
        self._last = 0.0
        bus.declare_queryable(keys.journal_key(fleet), self._answer)

    def write(self, entries: list[dict[str, Any]], *, final: bool = False) -> None:
        """Append ``entries`` to events.jsonl; put what is new on the view every VIEW_EVERY_S (and at ``final``)."""
        text = self.events.write(entries)
        if not self.feed.wanted:
            self._held.clear()
            self._first = self.events.count
            return
        if text:
            self._held.append(text)
        now = time.monotonic()
        if self._held and (final or now - self._last >= VIEW_EVERY_S):
            self._last = now
            self.feed.put(f"{self._first}\n{''.join(self._held)}".encode("utf-8"))
            self._held.clear()
            self._first = self.events.count
            self.published += 1
            self.put_s += time.monotonic() - now

    def _answer(self, parameters: str) -> bytes | None:
        """The lines of events.jsonl from index ``from`` (a query parameter, default 0), on zenoh's thread."""
        start = 0
        for part in parameters.split(";"):
            name, _, value = part.partition("=")
            if name == "from" and value.isdigit():
                start = int(value)
        try:
            with open(self.events.path, "rb") as fh:
                data = fh.read()
        except OSError as exc:
            log.warning("journal query: %s", exc)
            return None
        data = data[: data.rfind(b"\n") + 1]  # whole lines only (the writer may be mid-line)
        lines = data.splitlines(keepends=True)[start:]
        out, size = [], 0
        for line in lines:
            if size + len(line) > REPLY_MAX_BYTES and out:
                break
            out.append(line)
            size += len(line)
        return f"{start}\n".encode("utf-8") + b"".join(out)
