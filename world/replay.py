"""The record rebuilt from the world's journal (world/journal.py), by replaying it (no I/O).

:func:`rebuild_record` replays the entries onto a fresh ``WorldCore`` built from the
header's scenario and calls :func:`auvfleet.world.record.build_record`, the one place that
shapes a record: a complete run's rebuilt record equals the one the world wrote
(``comparable``), and a cut-off journal gives the record of the run so far. Each kind
of entry has one function here, registered with ``@_replays("kind")``, that applies it
to the world being rebuilt.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable

from pydantic import ValidationError

from auvfleet.protocol.scenario import Scenario

from .core import WorldCore
from .journal import JOURNAL_VERSION, Entry, JournalError, scenario_sha256
from .record import build_record

__all__ = ["replay", "rebuild_record"]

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
    w.t = max(w.t, e["stop"]["t"])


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
    w.t = max(w.t, e["snapshot"]["t"])  # the journal saw this instant (its totals come at its end)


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


@_replays("freeze")
def _freeze(w: "WorldCore", e: Entry) -> None:
    w.freezes.append(e["freeze"])


@_replays("link")
def _link(w: "WorldCore", e: Entry) -> None:
    w.link_outages.append(e["outage"])


@_replays("totals")
@_replays("end")  # (the run's last totals, and how it ended)
def _totals(w: "WorldCore", e: Entry) -> None:
    from .relay import RadioCounters

    w.t = max(w.t, e["t"])
    w.steps_sent = e["steps"]
    w.batches = e["batches"]
    w.rejected_world = e["rejected_world"]
    w.rejected_by = {k: dict(r) for k, r in e.get("rejected_by", {}).items()}
    w.relay.counters = RadioCounters(**e["radio"])
    if e["kind"] == "end":
        if "field" in e:  # the current field's summary (world/ocean.py)
            w.field_summary = e["field"]
        w.aborted = e["aborted"]
        w._finished = True


def replay(entries: Iterable[Entry]) -> "WorldCore":
    """A fresh ``WorldCore`` from the header's scenario with every later fact applied to it.

    Only the state the record is built from is restored; the result is for
    :func:`~world.record.build_record`, not to be run on.
    """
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
    w = replay(entries)
    if w.done:
        return build_record(w)
    w.aborted = f"the journal stops at t = {w.t:.3f} s, before the end of the run"
    record = build_record(w)
    record["outcome"] = "aborted"
    return record
