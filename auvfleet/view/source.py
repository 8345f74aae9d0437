"""The journal a viewer draws: lines in order, from a live fleet or a run directory.

:class:`JournalLines` holds the journal's lines (world/journal.py entries, one JSON text
each) in order, thread-safe: the live source appends from its Zenoh thread, every
websocket reads from the server's event loop. A live chunk (world/observe.py) that
starts past the lines held means lines were dropped on the way (a slow viewer: the
world never waits for it): they are asked of the world's journal queryable.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from pathlib import Path
from typing import Any

from auvfleet.protocol import keys

__all__ = ["JournalLines", "ViewSourceError", "find_fleets", "load_run", "observer_profile", "run_live"]

log = logging.getLogger("auvfleet.view")

#: the largest view chunk taken (a chunk holds 0.1 s of journal: tens of KB at 100 agents)
VIEW_MAX_BYTES = 8 * 1024 * 1024

#: catch-up queries at most this often (each makes the world read its events.jsonl)
CATCH_UP_EVERY_S = 0.5
#: with nothing arriving, the follower looks at its stop event and catch-up this often (a timed wake-up costs
#: about 0.1 ms of CPU on a virtual machine: 4 a second rather than 10)
IDLE_S = 0.25


class ViewSourceError(RuntimeError):
    """A fleet or run directory that cannot be watched (which, and why)."""


class JournalLines:
    """The journal's lines in order, and what the viewer knows of its source (thread-safe)."""

    def __init__(self, *, mode: str) -> None:
        self.mode = mode  # "live" or "replay"
        self.status = "waiting for the world" if mode == "live" else "replay"
        self._lines: list[str] = []
        self._pending: dict[int, list[str]] = {}  # chunks that came ahead of a gap, by first index
        self._lock = threading.Lock()
        self._grew = threading.Condition(self._lock)  # (lines added, or a reader poked)
        self.dropped_chunks = 0  # chunks that arrived after a gap (lines lost on the way, fetched again)

    def __len__(self) -> int:
        return len(self._lines)

    def merge(self, seq: int, lines: list[str]) -> bool:
        """Add the lines ``seq``, ``seq + 1``, ... (those already held are skipped). True if a gap is left."""
        with self._lock:
            if seq > len(self._lines):
                self._pending[seq] = lines
                self.dropped_chunks += 1
                return True
            self._extend(seq, lines)
            while self._pending:
                ready = [s for s in self._pending if s <= len(self._lines)]
                if not ready:
                    return True
                for s in sorted(ready):
                    self._extend(s, self._pending.pop(s))
            return False

    def _extend(self, seq: int, lines: list[str]) -> None:
        skip = len(self._lines) - seq
        if skip < len(lines):
            self._lines.extend(lines[skip:])
            self._grew.notify_all()

    def wait_beyond(self, n: int, timeout: float) -> bool:
        """Wait at most ``timeout`` s for more than ``n`` lines (or a :meth:`poke`); whether there are.

        A reader that sleeps on the journal rather than looking at it on a timer wakes only
        when there is something to do (on a virtual machine every timed wake-up costs about
        0.1 ms of CPU)."""
        with self._grew:
            if len(self._lines) <= n:
                self._grew.wait(timeout)
            return len(self._lines) > n

    def poke(self) -> None:
        """Wake whoever waits in :meth:`wait_beyond` (it has other work: a client subscribed)."""
        with self._grew:
            self._grew.notify_all()

    def since(self, cursor: int, limit: int = 20_000) -> list[str]:
        """The lines from index ``cursor`` on (at most ``limit``)."""
        with self._lock:
            return self._lines[cursor:cursor + limit]

    def gap(self) -> bool:
        with self._lock:
            return bool(self._pending)


def parse_line(line: str | bytes) -> Any:
    """One journal line's JSON, strictly (no NaN or Infinity): ValueError if it is not JSON.

    orjson (the world writes its lines with it); the stdlib where orjson refuses a line it
    would read (an integer beyond 64 bits).
    """
    try:
        from orjson import loads
    except ImportError:  # pragma: no cover - a dependency
        return json.loads(line, parse_constant=_no_constant)
    try:
        return loads(line)
    except ValueError:
        return json.loads(line, parse_constant=_no_constant)


def _check_lines(lines: list[str]) -> None:
    """Each line is one JSON object with a ``kind`` (the page is sent them as they are): ValueError if not."""
    for n, line in enumerate(lines):
        entry = parse_line(line)
        if not isinstance(entry, dict) or not isinstance(entry.get("kind"), str):
            raise ValueError(f"line {n}: not a journal entry")


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


def load_run(run_dir: Path) -> JournalLines:
    """The journal of a finished (or aborted) run, from its events.jsonl (checked as ``auvfleet record`` does)."""
    from auvfleet.world.events import EVENTS_FILE, SUMMARY_FILE, read_events

    path = run_dir / EVENTS_FILE
    if not path.exists():
        raise ViewSourceError(f"{run_dir}: no {EVENTS_FILE} (a run directory written by auvfleet run or world)")
    entries, cut = read_events(path)  # JournalError (a ValueError) if a line is bad
    if not entries or entries[0].get("kind") != "header":
        raise ViewSourceError(f"{path}: does not start with the journal's header")
    journal = JournalLines(mode="replay")
    journal.merge(0, [json.dumps(e, allow_nan=False) for e in entries])
    summary = run_dir / SUMMARY_FILE
    outcome = None
    if summary.exists():
        try:
            outcome = json.loads(summary.read_text(encoding="utf-8")).get("outcome")
        except ValueError as exc:
            log.warning("%s: not read: %s", summary, exc)
    journal.status = f"replay of {run_dir}" + (f" ({outcome})" if outcome else "") + (f"; {cut}" if cut else "")
    return journal


def find_fleets(session: Any, *, timeout: float = 2.0) -> list[str]:
    """The fleets whose world's liveliness token the router at the session's end knows."""
    fleets = []
    for reply in session.liveliness().get("auv/*/alive/world", timeout=timeout):
        if reply.ok is not None:
            parts = str(reply.ok.key_expr).split("/")
            if len(parts) == 4:
                fleets.append(parts[1])
    return sorted(set(fleets))


def observer_profile(secure_dir: Path) -> Any:
    """The fleet's observer identity from credentials directory ``secure_dir`` (auvfleet.protocol.security).

    Under the fleet's access control the observer may subscribe to everything of the
    fleet, query the world's journal (``world/journal``) and receive its answers, and
    nothing else: it puts nothing, holds no token and answers no query. ViewSourceError
    if the material is missing or unreadable.
    """
    from auvfleet.protocol.security import OBSERVER, Security, SecurityError

    try:
        return Security.load(secure_dir, OBSERVER)
    except SecurityError as exc:
        raise ViewSourceError(f"--secure {secure_dir}: {exc}") from None


def _from_file(journal: JournalLines, run_dir: Path | None) -> bool:
    """Whatever the journal lacks, from ``run_dir``'s events.jsonl (a run that ended, or the world gone); True if read.

    The journal is then a replay's (``mode``): nothing more will come.
    """
    from auvfleet.world.events import EVENTS_FILE

    if run_dir is None or not (run_dir / EVENTS_FILE).exists():
        return False
    text = (run_dir / EVENTS_FILE).read_text(encoding="utf-8", errors="replace")
    lines = text[: text.rfind("\n") + 1].splitlines()
    journal.merge(0, [line for line in lines if line.strip()])
    journal.mode = "replay"  # (the run is over: the page shows it as a replay, without its live-only controls)
    return True


def run_live(
    journal: JournalLines, *, endpoint: str, fleet: str | None, stop: threading.Event,
    secure: Path | None = None, ready: threading.Event | None = None, run_dir: Path | None = None,
) -> None:
    """Follow a running fleet until ``stop``: subscribe to its view, fetch what came before, merge.

    ``fleet`` None: the one fleet whose world the router knows (ViewSourceError if none or several).
    ``run_dir``: the run's directory on this host (``auvfleet run --view``): once the world
    is gone (a short run can be over before the viewer is up), what is missing is read
    from its events.jsonl.
    """
    from auvfleet.protocol.transport import Bus, BusOpenError
    from auvfleet.protocol.zenoh_config import make_config
    from auvfleet.world.observe import parse_chunk

    security = observer_profile(secure) if secure is not None else None
    if fleet is None and secure is not None:
        from auvfleet.protocol.security import read_manifest

        fleet = read_manifest(secure).get("fleet")  # (the credentials are one fleet's)
    config = make_config(mode="client", connect=[endpoint], security=security)
    try:
        bus = Bus(config).__enter__()
    except BusOpenError:
        if _from_file(journal, run_dir):
            journal.status = f"fleet {fleet}: the world is gone; the run as written to {run_dir}"
            return
        raise
    try:
        if fleet is None:
            found = find_fleets(bus.session)
            if not found:
                raise ViewSourceError(f"{endpoint}: no fleet's world is running there")
            if len(found) > 1:
                raise ViewSourceError(f"{endpoint}: fleets {', '.join(found)} run there: say which with --fleet")
            fleet = found[0]
        keys.validate_fleet(fleet)
        journal.status = f"live: fleet {fleet} at {endpoint}"
        bus.subscribe(keys.view_key(fleet), "view", remote_only=True, max_bytes=VIEW_MAX_BYTES)
        bus.watch_liveliness(keys.world_token(fleet), "world")
        if ready is not None:
            ready.set()
        asked = 0.0
        opened = time.monotonic()
        need = True  # the journal so far (the header first)
        while not stop.is_set():
            now = time.monotonic()
            if need and now - asked >= CATCH_UP_EVERY_S:
                asked = now
                need = _catch_up(bus, fleet, journal, parse_chunk)
                if need and not len(journal) and now - opened > 2.0 and _from_file(journal, run_dir):
                    journal.status = f"fleet {fleet}: no world answers; the run as written to {run_dir}"
            item = bus.inbox.get(timeout=IDLE_S)
            if item is None:
                continue
            if item.tag == "world":
                if item.kind == "delete":
                    journal.status = f"fleet {fleet}: the world is gone (the run is over or died)"
                    time.sleep(0.2)  # (its last lines are flushed before its token goes)
                    if _from_file(journal, run_dir):
                        journal.status += f"; the run as written to {run_dir}"
                    need = journal.gap()
                else:
                    journal.status = f"live: fleet {fleet} at {endpoint}"
                continue
            if item.refused is not None:
                log.warning("%s: %s", item.key, item.refused)
                continue
            try:
                seq, lines = parse_chunk(item.payload)
                _check_lines(lines)
            except ValueError as exc:  # (not the world's: anyone may put on the key without --secure)
                log.warning("%s: not a journal chunk: %s", item.key, exc)
                continue
            if journal.merge(seq, lines):
                need = True
    finally:
        bus.close()


def _catch_up(bus: Any, fleet: str, journal: JournalLines, parse_chunk: Any) -> bool:
    """Ask the world's journal queryable for the lines from ``len(journal)``; True while some are missing."""
    import zenoh

    for _ in range(64):  # (each answer is at most world.view_feed.REPLY_MAX_BYTES)
        start = len(journal)
        got = False
        # every piece of the answer (world/view_feed.py), each dropped rather than waited for if we read slowly
        for reply in bus.session.get(f"{keys.journal_key(fleet)}?from={start}", timeout=5.0,
                                     consolidation=zenoh.ConsolidationMode.NONE,
                                     congestion_control=zenoh.CongestionControl.DROP):
            if reply.ok is None:
                continue
            try:
                seq, lines = parse_chunk(reply.ok.payload.to_bytes())
                _check_lines(lines)
            except ValueError as exc:
                log.warning("journal reply: %s", exc)
                continue
            got = bool(lines)
            journal.merge(seq, lines)
        if not got or not journal.gap():
            break
    return start == 0 and len(journal) == 0 or journal.gap()
