"""events.jsonl on disk: the world's journal (world/journal.py), appended as the run goes.

One JSON object per line; :class:`EventsWriter` writes a batch of entries and flushes
once per batch (the OS has every line of every batch written before a SIGKILL of the
world: no fsync, so a power cut may still lose the last ones). :func:`read_events`
reads them back, tolerating a last line cut off by a kill mid-write, and
:func:`rebuild_run` rebuilds a run directory's record from them (``auvfleet record``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .journal import parse_lines
from .replay import rebuild_record

__all__ = ["EVENTS_FILE", "SUMMARY_FILE", "EventsWriter", "read_events", "json_default", "write_record",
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


#: one encoder for every line (json.dumps with options builds a new one each call)
_ENCODER = json.JSONEncoder(default=json_default, check_circular=False)


class EventsWriter:
    """Appends journal entries to ``out_dir/events.jsonl`` (a new run truncates it), a flush per batch.

    Measured on example 3 (130 stops, 600 lines, 120 KB): 3-4 ms of JSON and 0.3-0.7 ms
    of writes a run (the whole journal, appends included: 5.4 ms, 40 us a stop, against
    1.1-1.3 ms a stop over Zenoh); a thread of its own to write them saved nothing (the
    JSON holds the GIL either way).
    """

    def __init__(self, out_dir: Path) -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        self.path = out_dir / EVENTS_FILE
        self._fh = open(self.path, "w", encoding="utf-8")
        #: entries written so far (the index of the next one)
        self.count = 0

    def write(self, entries: list[dict[str, Any]]) -> str:
        """Append ``entries``; returns the lines written (for an observer: the same text, not encoded twice)."""
        if not entries:
            return ""
        encode = _ENCODER.encode
        text = "".join([encode(e) + "\n" for e in entries])
        self._fh.write(text)
        self._fh.flush()
        self.count += len(entries)
        return text

    def close(self) -> None:
        self._fh.close()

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
    """Write summary.json atomically into out_dir (and ``journal``, if given, as events.jsonl)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = out_dir / (SUMMARY_FILE + ".tmp")
    tmp.write_text(json.dumps(record, indent=1, allow_nan=False, default=json_default), encoding="utf-8")
    tmp.replace(out_dir / SUMMARY_FILE)
    if journal is not None:
        with EventsWriter(out_dir) as events:
            events.write(journal)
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
