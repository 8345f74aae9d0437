"""The world's publishing for observers, from a thread of its own (world/observe.py hands it the lines).

Two things the world does for a viewer (``auvfleet view``), neither on the mission's
path nor on a Zenoh callback's thread:

- **the live view**: journal lines offered by the main loop (:meth:`ViewFeed.offer`, a
  list append under a lock) are put on ``auv/<fleet>/world/view`` at most every
  :data:`VIEW_EVERY_S`, coalesced, in payloads of at most :data:`PIECE_BYTES` (below
  Zenoh's 64 KB batch: never fragmented), with congestion control DROP, at priority DATA_LOW
  (protocol/zenoh_config.py VIEW_QUEUE_BATCHES: a round's pieces queue, not dropped). More than
  :data:`HELD_MAX_BYTES` not yet put (the thread starved) is dropped: the viewer sees
  the gap and asks the journal;
- **the journal** ``auv/<fleet>/world/journal?from=N``: the lines of events.jsonl from
  index N, at most :data:`REPLY_MAX_BYTES` a query, in replies of at most
  :data:`PIECE_BYTES` (the querier asks with consolidation NONE to get them all; the
  replies take the query's congestion control: the viewer asks with DROP and asks again
  for what it misses). Zenoh's callback only queues the query; it is answered here, so
  a querier that does not read can hold up this thread, never Zenoh's worker.

Why (bench/README.md "bench_view"): with the view put from the mission loop and the
journal answered in the queryable's callback (on Zenoh's only worker, with the query's
congestion control, BLOCK by default), 2 of 6 runs of example 3 with a viewer at nice
10 froze: the world's main thread spent 4.5 s in a view put, and every agent's 1 s
lease expired. Not reproduced with two processes alone (the exact mechanism is not
pinned down); none of 22 runs with a viewer froze since the view left the mission
loop and Zenoh's worker for this thread. And a put of the mission loop waits up to
1 ms before DROP drops it.

Every payload is ``"<index of its first line>\\n"`` followed by whole JSON lines
(:func:`parse_chunk`).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from pathlib import Path
from typing import Any, Iterator

from auvfleet.protocol.transport import Bus, Feed, Query, QueryGone

__all__ = ["HELD_MAX_BYTES", "PIECE_BYTES", "REPLY_MAX_BYTES", "VIEW_EVERY_S", "ViewFeed", "parse_chunk", "pieces"]

log = logging.getLogger("auvfleet.world")

#: lines are put at most this often (a put holds what came meanwhile): the page draws at 10 Hz anyway
VIEW_EVERY_S = 0.1

#: the largest payload put or replied: below Zenoh's batch (transport/link/tx/batch_size, 65535), so
#: never fragmented; a longer line (never seen: a journal line is under 2 KB at 100 agents) goes alone
PIECE_BYTES = 48 * 1024

#: lines held for the view beyond this (the feed's thread starved) are dropped: the viewer asks the journal
HELD_MAX_BYTES = 4 * 1024 * 1024

#: the most one journal query is answered with (the link refuses messages above 16 MiB); a viewer asks again
REPLY_MAX_BYTES = 4 * 1024 * 1024

#: queries waiting for the feed's thread beyond this are dropped unanswered (a viewer asks again)
QUERIES_MAX = 16

_STOP = object()
_WAKE = object()


def parse_chunk(payload: bytes) -> tuple[int, list[str]]:
    """A view or journal payload: (index of its first entry, its JSON lines). ValueError if malformed."""
    text = payload.decode("utf-8")
    first, _, rest = text.partition("\n")
    seq = int(first)
    if seq < 0:
        raise ValueError(f"negative entry index {seq}")
    return seq, [line for line in rest.split("\n") if line]


def pieces(first: int, data: bytes, *, max_bytes: int = PIECE_BYTES) -> Iterator[bytes]:
    """``data`` (whole lines, line ``first`` first) as payloads ``"<index>\\n<lines>"`` of at most ``max_bytes``.

    Cut at line ends only; a single line longer than ``max_bytes`` makes a payload of its own.
    """
    start, n = 0, first
    while start < len(data):
        head = f"{n}\n".encode("ascii")
        cut = data.rfind(b"\n", start, start + max_bytes - len(head)) + 1
        if cut <= start:  # one line longer than a piece
            cut = data.find(b"\n", start) + 1 or len(data)
        yield head + data[start:cut]
        n += data.count(b"\n", start, cut)
        start = cut


class ViewFeed:
    """Puts offered journal lines on the view key and answers the journal queryable, on its own thread."""

    def __init__(self, bus: Bus, *, view_key: str, journal_key: str, events_path: Path) -> None:
        self.feed: Feed = bus.declare_feed(view_key)
        self.events_path = events_path
        self.journal_key = journal_key
        self.published = 0  # payloads put on the view key
        self.published_lines = 0  # the lines in them (put with DROP: each may yet be lost on the way)
        self.put_s = 0.0  # wall time in those puts (on this thread)
        self.dropped = 0  # lines dropped before a put (more than HELD_MAX_BYTES held)
        self.answered = 0  # journal queries answered
        self.cpu_s = 0.0  # CPU time of the feed's thread (set when it stops)
        self._lock = threading.Lock()
        self._held: list[str] = []
        self._held_first = 0  # index of the first line held
        self._held_bytes = 0
        self._inbox: queue.Queue[Any] = queue.Queue()  # queries (at most QUERIES_MAX), wake-ups, the stop
        self._queryable = bus.declare_queryable(journal_key, self._on_query)
        self._thread = threading.Thread(target=self._run, name="view-feed", daemon=True)
        self._thread.start()

    @property
    def wanted(self) -> bool:
        """True while a subscriber matches the view key."""
        return self.feed.wanted

    def offer(self, first: int, text: str) -> None:
        """Lines ``first``, ``first + 1``, ... (``text``: whole lines) for the next put. Never waits for Zenoh."""
        if not text:
            return
        with self._lock:
            woke = not self._held
            if woke:
                self._held_first = first
            elif self._held_bytes + len(text) > HELD_MAX_BYTES:
                self.dropped += sum(t.count("\n") for t in self._held)
                self._held.clear()
                self._held_first, self._held_bytes = first, 0
            self._held.append(text)
            self._held_bytes += len(text)
        if woke:
            self._inbox.put(_WAKE)

    def close(self, timeout: float = 2.0) -> None:
        """Put what is held, stop the thread, undeclare the queryable. Idempotent."""
        if self._thread.is_alive():
            self._inbox.put(_STOP)
            self._thread.join(timeout)
            if self._thread.is_alive():
                log.warning("view: the feed's thread did not stop within %.0f s", timeout)
        self._queryable.undeclare()  # (a no-op if the session closed first)

    # ---- on Zenoh's thread: queue the query, nothing else (never block the worker)

    def _on_query(self, query: Query) -> None:
        if self._inbox.qsize() >= QUERIES_MAX:  # (dropped unanswered: the querier's get ends empty)
            log.warning("journal query dropped: %d already waiting", QUERIES_MAX)
            return
        self._inbox.put(query)

    # ---- the feed's thread

    def _run(self) -> None:
        next_put = 0.0
        try:
            while True:
                with self._lock:
                    held = bool(self._held)
                wait = max(0.0, next_put - time.monotonic()) if held else None
                try:
                    item = self._inbox.get(timeout=wait)
                except queue.Empty:
                    item = None
                if isinstance(item, Query):
                    try:
                        self._answer(item)
                    except QueryGone as exc:  # (the querier gone meanwhile: the next query is answered)
                        log.warning("journal query: %s", exc)
                    continue
                if item is _STOP:
                    self._put_held()
                    return
                if time.monotonic() >= next_put:
                    if self._put_held():
                        next_put = time.monotonic() + VIEW_EVERY_S
        except Exception:  # noqa: BLE001 - said, not swallowed: the mission goes on without a view
            log.exception("view: the feed's thread stopped")
        finally:
            self.cpu_s = time.thread_time()

    def _put_held(self) -> bool:
        with self._lock:
            if not self._held:
                return False
            first, held = self._held_first, self._held
            self._held, self._held_bytes = [], 0
        if not self.feed.wanted:
            return True
        t0 = time.monotonic()
        for payload in pieces(first, "".join(held).encode("utf-8")):
            self.feed.put(payload)
            self.published += 1
        self.published_lines += sum(t.count("\n") for t in held)
        self.put_s += time.monotonic() - t0
        return True

    def _answer(self, query: Query) -> None:
        """The lines of events.jsonl from index ``from`` (a query parameter, default 0)."""
        with query:  # (the final answer leaves when the query is dropped)
            start = 0
            for part in query.parameters.split(";"):
                name, _, value = part.partition("=")
                if name == "from" and value.isdigit():
                    start = int(value)
            try:
                data = self.events_path.read_bytes()
            except OSError as exc:
                log.warning("journal query: %s", exc)
                return
            data = data[: data.rfind(b"\n") + 1]  # whole lines only (the writer may be mid-line)
            offset = 0
            for _ in range(start):
                offset = data.find(b"\n", offset) + 1
                if offset == 0:
                    offset = len(data)
                    break
            end = offset + REPLY_MAX_BYTES
            if end < len(data):
                end = max(data.rfind(b"\n", offset, end) + 1, data.find(b"\n", offset) + 1)
            sent = False
            for payload in pieces(start, data[offset:end]):
                query.reply(self.journal_key, payload)
                sent = True
            if not sent:  # (nothing from there yet: say so, the viewer stops asking)
                query.reply(self.journal_key, f"{start}\n".encode("ascii"))
            self.answered += 1
