"""The journal for observers (``auvfleet view``): published as it is written, while anyone watches.

The world's shell writes the core's journal to events.jsonl after every batch
(:class:`~world.events.EventsWriter`). :class:`Observers` hands the same lines, as they
are written (not encoded twice), to :class:`~world.view_feed.ViewFeed`, which puts them
on ``auv/<fleet>/world/view`` (protocol/keys.py) from a thread of its own, but only while
a subscriber matches that key (a Zenoh matching listener: a run nobody watches pays one
attribute read per batch), with congestion control DROP: a slow or frozen viewer loses
lines, it never makes the world wait. A viewer that joins late or missed lines asks the
queryable ``auv/<fleet>/world/journal?from=N`` for the lines from index N on (read back
from events.jsonl, at most :data:`REPLY_MAX_BYTES` a query), answered on that thread too.
"""

from __future__ import annotations

from typing import Any

from auvfleet.protocol import keys
from auvfleet.protocol.transport import Bus

from .events import EventsWriter
from .view_feed import REPLY_MAX_BYTES, VIEW_EVERY_S, ViewFeed, parse_chunk

__all__ = ["Observers", "REPLY_MAX_BYTES", "VIEW_EVERY_S", "parse_chunk"]


class Observers:
    """Writes the journal to events.jsonl and, while anyone subscribes, to the fleet's view key."""

    def __init__(self, bus: Bus, fleet: str, events: EventsWriter) -> None:
        self.events = events
        self.view = ViewFeed(bus, view_key=keys.view_key(fleet), journal_key=keys.journal_key(fleet),
                             events_path=events.path)
        events.on_written = self._written  # (from the writer's thread: ViewFeed.offer takes its lock)

    def _written(self, first: int, text: str) -> None:
        if self.view.wanted:
            self.view.offer(first, text)

    @property
    def published(self) -> int:
        """Payloads put on the view key so far (for the log)."""
        return self.view.published

    @property
    def put_s(self) -> float:
        """Wall time the feed's thread spent putting them."""
        return self.view.put_s

    def summary(self) -> str:
        """For the world's log: what the view cost (after the final write)."""
        v = self.view
        return (f"{v.published} chunks published ({v.put_s * 1e3:.1f} ms putting them; {v.answered} journal queries "
                f"answered; the feed's thread {v.cpu_s * 1e3:.1f} ms of CPU"
                + (f"; {v.dropped} lines dropped, never put: the thread fell behind)" if v.dropped else ")"))

    def write(self, entries: list[dict[str, Any]], *, final: bool = False) -> None:
        """Append ``entries`` to events.jsonl and, while anyone watches, offer them to the view.

        ``final``: the run's last lines; what is held is put, and the feed's thread stops.
        """
        self.events.write(entries)  # (the lines go to the view as they are written: _written)
        if final:
            self.events.sync()
            self.view.close()
