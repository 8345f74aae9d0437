"""The world's journal: every fact of a run as it happens, one JSON-able entry each (no I/O).

:class:`~world.core.WorldCore` appends one JSON-able entry per fact to ``core.journal``
(``WorldCore._journal(kind, **fields)``) as the run goes; the world's shell drains it
after every batch and appends it to ``events.jsonl``, one line per entry, flushed, so
a world killed mid-run leaves every instant up to the kill on disk. The in-process
engine keeps it in memory. :mod:`world.replay` rebuilds the record from it.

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
- ``freeze``: ``freeze`` (one entry of ``world_freezes``: the world's own process stopped).
- ``link``: ``outage`` (one entry of ``world_link_outages``: the world's own link to its router down).
- ``leadership``: ``change`` (one entry of ``leadership``, after the scenario's own).
- ``totals``: ``t``, ``steps``, ``batches``, ``rejected_world``, ``radio`` (the radio
  counters that are not zero): the world's counters at the end of each instant.
- ``end``: ``aborted`` (None: the run is over and complete) and the totals' fields.

The world's shell also puts the same lines on ``auv/<fleet>/world/view`` while an
observer subscribes (world/observe.py): ``auvfleet view`` draws live and replay from
one reducer of these entries (auvfleet/view/static/view.js), and ``auvfleet export``
writes them as MCAP.

A new fact is one call in the core, ``self._journal("kind", **fields)``, and one
function in :mod:`auvfleet.world.replay`, registered with ``@_replays("kind")``, that applies it to the world
being rebuilt. A vehicle attribute needs neither: ``self._set_vehicle(v, attr=value)``.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any, Iterable

from auvfleet.protocol.scenario import Scenario

__all__ = ["JOURNAL_VERSION", "Entry", "JournalError", "header", "parse_lines", "scenario_sha256"]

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


def header(
    *, scenario: Scenario, seed: int, strategy: str, dissemination: str, transport: str, forced: Iterable[str],
    schedule: dict[str, Any],
) -> Entry:
    """The journal's first entry: everything needed to build the same world again (a WorldCore's own arguments)."""
    return {
        "kind": "header",
        "version": JOURNAL_VERSION,
        "scenario": _canonical(scenario),
        "scenario_sha256": scenario_sha256(scenario),
        "seed": seed,
        "strategy": strategy,
        "dissemination": dissemination,
        "transport": transport,
        "forced": list(forced),
        "schedule": schedule,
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
