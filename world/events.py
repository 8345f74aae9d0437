"""events.jsonl on disk: the world's journal (world/journal.py), appended as the run goes.

One JSON object per line; :class:`EventsWriter` writes a batch of entries with one
``write`` (the OS has every line written before a SIGKILL of the world: no fsync, so a
power cut may still lose the last ones). :func:`read_events`
reads them back, tolerating a last line cut off by a kill mid-write, and
:func:`rebuild_run` rebuilds a run directory's record from them (``auvfleet record``).
"""

from __future__ import annotations

import errno
import json
import os
import threading
import time
from pathlib import Path
from typing import Any, Callable

from .journal import parse_lines
from .replay import rebuild_record

__all__ = ["EVENTS_FILE", "SUMMARY_FILE", "EventsWriter", "read_events", "json_default", "encode_lines", "write_record",
           "rebuild_run", "PROCESS_KEYS"]

EVENTS_FILE = "events.jsonl"
SUMMARY_FILE = "summary.json"

#: what only the processes knew (wall clock, pids, names): kept from the summary.json a rebuild replaces
PROCESS_KEYS = ("wall_s", "startup_s", "mission_s", "world_cpu_s", "started_at", "processes", "fleet", "agent_logs",
                "out_dir")


def json_default(obj: Any) -> Any:
    """JSON for what the record and journal may hold beyond plain types (bytes, numpy)."""
    if isinstance(obj, (bytes, bytearray)):
        return obj.hex()
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"cannot serialise {type(obj).__name__}")


#: one encoder for every line (json.dumps with options builds a new one each call); the fallback of
#: :func:`encode_lines`, with orjson's separators so that the lines read the same
_ENCODER = json.JSONEncoder(default=json_default, check_circular=False, separators=(",", ":"))

try:
    import orjson
except ImportError:  # pragma: no cover - a dependency (pyproject.toml); the stdlib writes the same entries
    orjson = None  # type: ignore[assignment]

_ORJSON_OPTIONS = (orjson.OPT_APPEND_NEWLINE | orjson.OPT_NON_STR_KEYS) if orjson is not None else 0


def encode_lines(entries: list[dict[str, Any]]) -> bytes:
    """The journal lines of ``entries``: one compact JSON object each, UTF-8, each ended by a newline.

    Encoded with orjson (issue 24, item 7: the stdlib's encoder was ~85 % of the journal's
    cost on the world's loop, docs/performance.md). What a line parses back to is what the
    stdlib's ``json`` writes: the same keys in the same order (non-string keys as strings),
    the same values (floats round-trip; numpy and bytes through :func:`json_default`). An
    entry orjson refuses (an integer beyond 64 bits, a string with lone surrogates) is written
    by the stdlib's encoder (non-ASCII then escaped).
    Non-finite floats are not journal values (the record is written with
    ``allow_nan=False``).
    """
    if orjson is not None:
        dumps = orjson.dumps
        try:
            return b"".join([dumps(e, default=json_default, option=_ORJSON_OPTIONS) for e in entries])
        except TypeError:
            pass
    encode = _ENCODER.encode
    return "".join([encode(e) + "\n" for e in entries]).encode("utf-8")


class EventsWriter:
    """Appends journal entries to ``out_dir/events.jsonl`` (a new run truncates it), each batch one ``write``.

    Every batch handed over is encoded and written with one ``os.write`` of whole lines
    (no buffer in this process: what is written is the kernel's, and a SIGKILL of the
    world loses nothing written). With ``background`` the encoding and the write are a
    thread's of its own (issue 24, item 7): :meth:`write` only hands the entries over and
    the thread writes whatever has gathered in one go, waking as soon as there is
    something to write; :meth:`sync` waits for it (and :meth:`close` does). Measured, the
    thread takes about 65 us a stop off the world's loop but the mission is no faster and
    the world spends 10-18 % more CPU, so the world does not use it (world/shell.py
    ``JOURNAL_THREAD``; docs/performance.md, "The journal off the mission loop").

    A write the file system refuses (ENOSPC, EIO, EROFS...: world/disk.py) is undone
    (the file is cut back to its last whole batch) and stops the writing: :attr:`failed`
    then says in one line what failed, where, what is whole and how to rebuild the
    record; the world aborts the run with it. ``on_written(first, text)`` is called with
    each write's lines (the view, world/observe.py), from the thread that wrote them.
    """

    def __init__(self, out_dir: Path, *, background: bool = False,
                 on_written: Callable[[int, str], None] | None = None) -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        self.path = out_dir / EVENTS_FILE
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644)
        #: entries handed over so far (the index of the next one)
        self.count = 0
        #: entries on disk, whole
        self.written = 0
        #: writes made (one per batch, or per gathered batches in the background)
        self.writes = 0
        #: None while writing works; else the one line that says why it stopped (world/disk.py)
        self.failed: str | None = None
        self.failed_errno: int | None = None
        self.failed_what = ""  # e.g. "disk full writing RUN/events.jsonl"
        self.on_written = on_written
        self._size = 0  # bytes on disk, whole lines
        self._last_stop: int | None = None  # the last stop k on disk
        self._last_t: float | None = None  # the latest virtual time on disk
        self._pending: list[dict[str, Any]] = []
        self._cond = threading.Condition()
        self._stop = False
        self._thread: threading.Thread | None = None
        if background:
            self._thread = threading.Thread(target=self._run, name="events.jsonl", daemon=True)
            self._thread.start()

    def write(self, entries: list[dict[str, Any]]) -> str:
        """Append ``entries``; returns the lines written (in the background: "", the thread writes them)."""
        if not entries:
            return ""
        self.count += len(entries)
        if self._thread is None:
            return self._put(entries)
        with self._cond:
            self._pending.extend(entries)
            self._cond.notify()
        return ""

    def whole(self) -> str:
        """What of the journal is on disk and whole, in words (for world/disk.py's sentence)."""
        if self.failed is None and self.written == self.count:
            return f"{EVENTS_FILE} is whole"
        if self._last_stop is None:
            return f"{EVENTS_FILE} holds no stop yet"
        return f"{EVENTS_FILE} is whole up to stop {self._last_stop} (t = {self._last_t:.3f} s)"

    def sync(self, timeout: float = 30.0) -> bool:
        """Wait until everything handed over is written (or writing failed); False on timeout."""
        if self._thread is None:
            return True
        deadline = time.monotonic() + timeout
        with self._cond:
            while (self._pending or self._busy) and self.failed is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    _busy = False

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._pending and not self._stop:
                    self._cond.wait()
                if not self._pending:
                    return
                batch, self._pending = self._pending, []
                self._busy = True
            try:
                self._put(batch)
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()

    def _put(self, entries: list[dict[str, Any]]) -> str:
        if self.failed is not None or self._fd is None:
            return ""
        data = encode_lines(entries)
        try:
            view = memoryview(data)
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
        except OSError as exc:
            self._fail(exc, entries)
            return ""
        self._size += len(data)
        self.written += len(entries)
        self.writes += 1
        for e in reversed(entries):
            if e.get("kind") == "stop":
                self._last_stop = e["stop"]["k"]
                self._last_t = float(e["stop"]["t"])
                break
        text = data.decode("utf-8")
        if self.on_written is not None:
            self.on_written(self.written - len(entries), text)
        return text

    def _fail(self, exc: OSError, entries: list[dict[str, Any]]) -> None:
        from .disk import aborted_by, what_failed

        try:
            os.ftruncate(self._fd, self._size)  # the batch's part written is undone: whole lines only
        except OSError:
            pass
        t = next((float(e["t"]) for e in entries if isinstance(e.get("t"), (int, float))), self._last_t)
        self.failed_errno = exc.errno
        self.failed_what = f"{what_failed(exc)} writing {self.path}"
        self.failed = aborted_by(exc, self.path, t=t, whole=self.whole(), run_dir=self.path.parent)

    def close(self) -> None:
        if self._thread is not None:
            with self._cond:
                self._stop = True
                self._cond.notify_all()
            self._thread.join(timeout=30)
            self._thread = None
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None

    def __enter__(self) -> "EventsWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_events(path: Path) -> tuple[list[dict[str, Any]], str | None]:
    """The entries of an events.jsonl, and a note if its last line was cut off (left out)."""
    with open(path, encoding="utf-8", errors="replace") as fh:  # (bad bytes: a line that is not JSON)
        entries, note = parse_lines(fh)
    return entries, (f"{path}: {note}" if note else None)


def write_record(record: dict[str, Any], out_dir: Path, journal: list[dict[str, Any]] | None = None) -> Path:
    """Write summary.json atomically into out_dir (and first ``journal``, if given, as events.jsonl).

    Raises :class:`~world.disk.DiskError` (an ``OSError``) naming the file if the file
    system refuses (a full disk): no partial summary.json.tmp is left behind, and a
    journal written whole before it still rebuilds the record (``auvfleet record``).
    """
    from .disk import DiskError, what_failed

    out_dir.mkdir(parents=True, exist_ok=True)
    if journal is not None:
        with EventsWriter(out_dir) as events:
            for at in range(0, len(journal), 256):  # (in pieces: on a full disk, what fitted is whole)
                events.write(journal[at:at + 256])
        if events.failed:
            raise DiskError(events.failed_errno or errno.EIO, events.failed)
    tmp = out_dir / (SUMMARY_FILE + ".tmp")
    text = json.dumps(record, indent=1, allow_nan=False, default=json_default)
    try:
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(out_dir / SUMMARY_FILE)
    except OSError as exc:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise DiskError(exc.errno, f"{what_failed(exc)} writing {out_dir / SUMMARY_FILE}") from None
    return out_dir / SUMMARY_FILE


def rebuild_run(run_dir: Path) -> tuple[dict[str, Any], list[str]]:
    """The record of the run in ``run_dir`` rebuilt from its events.jsonl, and notes on how.

    Wall-clock and process fields (:data:`PROCESS_KEYS`) cannot be in the journal: they
    are kept from the summary.json already there, if any, and so is its ``aborted``
    (why the run stopped, which the launcher may know better) when the journal ends
    before the run did. Raises ``FileNotFoundError`` without events.jsonl and
    :class:`~world.journal.JournalError` if it cannot be replayed.
    """
    entries, cut = read_events(run_dir / EVENTS_FILE)
    notes = [cut] if cut else []
    record = rebuild_record(entries)
    old = run_dir / SUMMARY_FILE
    if old.exists():
        try:
            prev = json.loads(old.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            notes.append(f"{old}: not read ({exc}): wall-clock fields left out")
            prev = {}
        for key in PROCESS_KEYS:
            if key in prev:
                record[key] = prev[key]
        if not record["complete"] and prev.get("aborted"):
            record["aborted"] = prev["aborted"]
        # what the launcher added to the world's faults from the processes (auvfleet.faults)
        for aid, agent in record["agents"].items():
            was = (prev.get("agents") or {}).get(aid) or {}
            if was.get("fault") and (agent.get("fault") is None or agent["fault"].get("t") == was["fault"].get("t")):
                agent["fault"] = was["fault"]
        from .record import apply_outcome

        apply_outcome(record)
    return record, notes
