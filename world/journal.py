"""The world's journal: every fact of a run as it happens, and the record rebuilt from it (no I/O).

:class:`~world.core.WorldCore` appends one JSON-able entry per fact to ``core.journal``
(``WorldCore._journal(kind, **fields)``) as the run goes; the world's shell drains it
after every batch and appends it to ``events.jsonl``, one line per entry, flushed, so
a world killed mid-run leaves every instant up to the kill on disk. The in-process
engine keeps it in memory. :func:`rebuild_record` replays the entries onto a fresh
``WorldCore`` built from the header's scenario and calls
:func:`world.record.build_record`, the one place that shapes a record: a complete
run's rebuilt record equals the one the world wrote (``comparable``), and a cut-off
journal gives the record of the run so far.

Entries (``"kind"`` and the fields it carries; ``t`` is true time):

- ``header``: ``version``, ``scenario`` (the validated scenario, defaults left out),
  ``scenario_sha256`` (of that, canonical JSON), ``seed``, ``strategy``,
  ``dissemination``, ``transport``, ``schedule``. Always first.
- ``actions``: ``t``, ``agent``, ``out`` (the types of the actions of one ack; the event
  log events.jsonl always held).
- ``stop``: ``agent``, ``stop`` (the stop record, as in summary.json).
- ``depart``: ``agent``, ``t`` (the agent's last stop ended: its ``t_depart``).
- ``estimate``: ``estimate`` (one entry of ``estimate.history``, before its errors).
- ``connectivity``: ``snapshot`` (one entry of ``connectivity``).
- ``vehicle``: ``t``, ``agent`` and the vehicle's attributes that changed (``status``,
  ``pid``, ``saturations``, ``rejected_reported``, ...): set as they are on replay.
- ``rejection``: ``rejection`` (one entry of ``rejections``).
- ``leadership``: ``change`` (one entry of ``leadership``, after the scenario's own).
- ``totals``: ``t``, ``steps``, ``batches``, ``rejected_world``, ``radio`` (the radio
  counters that are not zero): the world's counters at the end of each instant.
- ``end``: ``aborted`` (None: the run is over and complete) and the totals' fields.

The world's shell also puts the same lines on ``auv/<fleet>/world/view`` while an
observer subscribes (world/observe.py): ``auvfleet view`` draws live and replay from
one reducer of these entries (auvfleet/view/static/view.js), and ``auvfleet export``
writes them as MCAP.

A new fact is one call in the core, ``self._journal("kind", **fields)``, and one
function here, registered with ``@_replays("kind")``, that applies it to the world
being rebuilt. A vehicle attribute needs neither: ``self._set_vehicle(v, attr=value)``.
"""

from __future__ import annotations

import hashlib
import json
from typing import TYPE_CHECKING, Any, Callable, Iterable

from pydantic import ValidationError

from protocol.scenario import Scenario

if TYPE_CHECKING:  # pragma: no cover
    from .core import WorldCore

__all__ = ["JOURNAL_VERSION", "JournalError", "header", "parse_lines", "replay", "rebuild_record", "scenario_sha256"]

JOURNAL_VERSION = 1

Entry = dict[str, Any]


class JournalError(ValueError):
    """A journal that cannot be replayed: says which entry (line) and why."""


def _canonical(scenario: Scenario) -> dict[str, Any]:
    # defaults left out: the default radio range is inf, which the model refuses as input
    return scenario.model_dump(exclude_defaults=True)


def scenario_sha256(scenario: Scenario) -> str:
    """SHA-256 of the scenario's canonical JSON (sorted keys, defaults left out)."""
    text = json.dumps(_canonical(scenario), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def header(w: "WorldCore") -> Entry:
    """The journal's first entry: everything needed to build the same world again."""
    return {
        "kind": "header",
        "version": JOURNAL_VERSION,
        "scenario": _canonical(w.scn),
        "scenario_sha256": scenario_sha256(w.scn),
        "seed": w.seed,
        "strategy": w.strategy,
        "dissemination": w.dissemination,
        "transport": w.transport,
        "forced": list(w.forced),
        "schedule": w.schedule.to_dict(),
    }


def parse_lines(lines: Iterable[str]) -> tuple[list[Entry], str | None]:
    """Entries from events.jsonl lines, and a note if the last line was cut off (then left out).

    A world killed while writing leaves a last line without its end; that one line is
    ignored and said. A bad line anywhere else is an error (:class:`JournalError`).
    """
    entries: list[Entry] = []
    note = None
    items = list(lines)
    for n, line in enumerate(items, start=1):
        if not line.strip():
            continue
        try:
            entry = json.loads(line)
        except json.JSONDecodeError as exc:
            if n == len(items) and not line.endswith("\n"):
                note = f"line {n} is cut off ({len(line)} characters, {exc.msg}): ignored"
                break
            raise JournalError(f"line {n}: not JSON ({exc.msg})") from None
        if not isinstance(entry, dict) or not isinstance(entry.get("kind"), str):
            raise JournalError(f"line {n}: an entry is a JSON object with a 'kind'")
        entries.append(entry)
    return entries, note


_REPLAY: dict[str, Callable[["WorldCore", Entry], None]] = {}


def _replays(kind: str) -> Callable:
    def register(fn: Callable[["WorldCore", Entry], None]) -> Callable[["WorldCore", Entry], None]:
        _REPLAY[kind] = fn
        return fn

    return register


def _vehicle(w: "WorldCore", e: Entry) -> Any:
    v = w.vehicles.get(e.get("agent"))
    if v is None:
        raise JournalError(f"{e['kind']} of agent {e.get('agent')!r}, who is not in the scenario")
    return v


@_replays("actions")
def _actions(w: "WorldCore", e: Entry) -> None:
    pass  # the event log only: the record is built from the facts they caused


@_replays("stop")
def _stop(w: "WorldCore", e: Entry) -> None:
    _vehicle(w, e).stops.append(dict(e["stop"]))


@_replays("depart")
def _depart(w: "WorldCore", e: Entry) -> None:
    v = _vehicle(w, e)
    if not v.stops:
        raise JournalError(f"agent {v.id} departs at t={e['t']} before any stop")
    v.stops[-1]["t_depart"] = e["t"]


@_replays("estimate")
def _estimate(w: "WorldCore", e: Entry) -> None:
    w.estimates[e["estimate"]["k"]] = dict(e["estimate"])


@_replays("connectivity")
def _connectivity(w: "WorldCore", e: Entry) -> None:
    w.connectivity.append(e["snapshot"])


@_replays("vehicle")
def _vehicle_fact(w: "WorldCore", e: Entry) -> None:
    v = _vehicle(w, e)
    for name, value in e.items():
        if name in ("kind", "t", "agent"):
            continue
        if not hasattr(v, name):
            raise JournalError(f"vehicle fact about agent {v.id}: no attribute {name!r}")
        setattr(v, name, value)


@_replays("leadership")
def _leadership(w: "WorldCore", e: Entry) -> None:
    w.leadership.append(dict(e["change"]))


@_replays("rejection")
def _rejection(w: "WorldCore", e: Entry) -> None:
    w.rejections.append(e["rejection"])


@_replays("totals")
@_replays("end")  # (the run's last totals, and how it ended)
def _totals(w: "WorldCore", e: Entry) -> None:
    from .relay import RadioCounters

    w.t = e["t"]
    w.steps_sent = e["steps"]
    w.batches = e["batches"]
    w.rejected_world = e["rejected_world"]
    w.rejected_by = {k: dict(r) for k, r in e.get("rejected_by", {}).items()}
    w.relay.counters = RadioCounters(**e["radio"])
    if e["kind"] == "end":
        w.aborted = e["aborted"]
        w._finished = True


def replay(entries: Iterable[Entry]) -> "WorldCore":
    """A fresh ``WorldCore`` from the header's scenario with every later fact applied to it.

    Only the state the record is built from is restored; the result is for
    :func:`~world.record.build_record`, not to be run on.
    """
    from .core import WorldCore

    it = iter(entries)
    first = next(it, None)
    if first is None or first.get("kind") != "header":
        raise JournalError("the journal does not start with its header")
    if first.get("version") != JOURNAL_VERSION:
        raise JournalError(f"journal version {first.get('version')!r}; this auvfleet reads version {JOURNAL_VERSION}")
    try:
        scenario = Scenario.model_validate(first["scenario"])
        if scenario_sha256(scenario) != first["scenario_sha256"]:
            raise JournalError("the header's scenario does not match its scenario_sha256")
        w = WorldCore(
            scenario, seed=first["seed"], strategy=first["strategy"], dissemination=first["dissemination"],
            transport=first["transport"], forced=first.get("forced", ()),
        )
    except (KeyError, ValidationError) as exc:
        raise JournalError(f"the header: {type(exc).__name__}: {exc}") from None
    w.journal.clear()  # its own header: this world only replays
    for n, e in enumerate(it, start=2):
        fn = _REPLAY.get(e["kind"])
        if fn is None:
            raise JournalError(f"entry {n}: unknown kind {e['kind']!r}")
        try:
            fn(w, e)
        except (KeyError, TypeError) as exc:
            raise JournalError(f"entry {n} ({e['kind']}): {type(exc).__name__}: {exc}") from None
    return w


def rebuild_record(entries: Iterable[Entry]) -> dict[str, Any]:
    """The run record (build_record) of the run the journal tells, so far.

    A journal without its ``end`` (the world died) gives ``complete: false``,
    ``outcome: "aborted"`` and an ``aborted`` that says where the journal stops.
    """
    from .record import build_record

    w = replay(entries)
    if w.done:
        return build_record(w)
    w.aborted = f"the journal stops at t = {w.t:.3f} s, before the end of the run"
    record = build_record(w)
    record["outcome"] = "aborted"
    return record
