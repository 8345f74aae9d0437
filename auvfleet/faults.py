"""Why an agent process stopped counting: the world's view merged with the launcher's (pure).

The world knows only that an agent's liveliness token vanished, at virtual time t
(fault ``vanished``; world.core.WorldCore.mark_fault). The launcher knows each
process's exit code and the wall time it saw it exit. Together:

* the process was still alive well after the world noticed its token go (more than
  ``LEASE_SLACK_S``, or never exited by itself): it was frozen or cut off, and its
  Zenoh lease expired: ``lease``;
* it exited by itself with :data:`LOST_WORLD_RC` (it saw the world's token vanish
  before it arrived: the world and it were cut apart, a partition between hosts,
  and each side's lease expired): ``lease`` too;
* it died by a signal: ``killed`` (``signal`` names it, e.g. SIGKILL);
* it exited with a code: ``exited`` (``returncode``).

A process that the world never saw go but that exited non-zero by itself (not
stopped by the launcher) during a run that ran to its end is ``exited`` too.
:func:`merge_process_faults` rewrites the record's per-agent ``fault`` and then
re-applies world.record.apply_outcome, so the outcome follows.
"""

from __future__ import annotations

import signal as _signal
from dataclasses import dataclass
from typing import Any, Mapping

from auvfleet.world.record import apply_outcome

__all__ = ["ProcessFacts", "LEASE_SLACK_S", "LOST_WORLD_RC", "classify", "merge_process_faults", "signal_name"]

#: how much later than the world's notice a process may be seen exiting and still be
#: the cause of the notice (the launcher polls every 0.05 s; the lease is 1 s)
LEASE_SLACK_S = 0.5

#: the exit code of an agent process that saw the world's liveliness token vanish
#: before it arrived and did not see it come back (agents.shell._loop)
LOST_WORLD_RC = 4


@dataclass(frozen=True)
class ProcessFacts:
    """What the launcher knows of one agent process."""

    returncode: int | None  # None: not known (still running, or not ours)
    exited_at: float | None  # wall clock (time.time()) when the launcher first saw it gone
    stopped_by_launcher: bool = False  # the launcher signalled it while cleaning up


def signal_name(returncode: int | None) -> str | None:
    """"SIGKILL" for -9 (Popen's convention for a death by signal); None otherwise."""
    if returncode is None or returncode >= 0:
        return None
    try:
        return _signal.Signals(-returncode).name
    except ValueError:
        return f"signal {-returncode}"


def _how(facts: ProcessFacts) -> str:
    sig = signal_name(facts.returncode)
    return f"killed by {sig}" if sig else f"exited with code {facts.returncode}"


def classify(world_fault: Mapping[str, Any] | None, facts: ProcessFacts, *, aborted: bool) -> dict[str, Any] | None:
    """The merged fault of one agent (None: no fault), from the world's fault and its process's facts."""
    rc = facts.returncode
    if world_fault is None:
        if aborted or rc is None or rc == 0 or facts.stopped_by_launcher:
            return None  # nothing went wrong that the run's own end does not explain
        return {"kind": "killed" if rc < 0 else "exited", "t": None, "signal": signal_name(rc), "returncode": rc,
                "why": f"{_how(facts)} without the world noticing"}
    fault = dict(world_fault)
    if world_fault.get("kind") != "vanished":
        return {**fault, "signal": signal_name(rc), "returncode": rc}  # the world knew better (timeout)
    noticed = world_fault.get("noticed_at")
    t = world_fault.get("t")
    at = f"t={t:.3f} s" if isinstance(t, (int, float)) else "?"
    late = facts.exited_at is None or (noticed is not None and facts.exited_at > noticed + LEASE_SLACK_S)
    cut_off = rc == LOST_WORLD_RC and not facts.stopped_by_launcher
    if rc is None or late or facts.stopped_by_launcher or cut_off:
        later = (f"; the process was still alive {facts.exited_at - noticed:.1f} s later"
                 if facts.exited_at is not None and noticed is not None else "")
        then = f", and then {_how(facts)}" if rc is not None else ""
        if cut_off:
            then += " (it had lost the world: cut off)"
        fault.update(kind="lease", signal=signal_name(rc), returncode=rc,
                     why=f"alive but silent (frozen or cut off): its lease expired at {at}{later}{then}")
        return fault
    fault.update(kind="killed" if rc < 0 else "exited", signal=signal_name(rc), returncode=rc,
                 why=f"{_how(facts)}; the world noticed at {at}")
    return fault


def merge_process_faults(record: dict[str, Any], facts: Mapping[int, ProcessFacts]) -> dict[str, Any]:
    """Rewrite each agent's ``fault`` with its process's facts, then the outcome; returns the record.

    Agents without facts (started by the user: ``--external-agent``) keep the world's fault.
    """
    aborted = bool(record.get("aborted"))
    for aid, agent in record.get("agents", {}).items():
        f = facts.get(int(aid))
        if f is not None:
            agent["fault"] = classify(agent.get("fault"), f, aborted=aborted)
    return apply_outcome(record)
