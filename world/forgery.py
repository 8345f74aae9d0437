"""Forgeries the world could not stop, made visible: conflicting acks, forged steps, stalled agents (issue 24).

In plain mode (no ``--secure``) anyone who reaches the router can put an Ack on an
agent's key or a Step to it. The world cannot tell such a message from the agent's or
its own, so it may act; what it does here is make sure the run's record shows it:

* **A conflicting ack.** The world remembers the bytes of the last acks it applied. A
  second ack for one of those steps with *different* bytes (an agent answers a re-sent
  step with the very same bytes) means that one of the two was not the agent's: it is
  refused and counted (reason ``conflicting ack``), and the agent gets the fault
  ``diverged``. If the first was the forgery, the world flew a dive the agent did not
  command, and the agent's state (its schedule, its timers) and the world's no longer
  agree; if the second was, nothing changed, but the world cannot know which, so it
  says so. A fault, not a ``Resync``: a resync on an unauthenticated conflict would give
  any outsider a way to reset an agent at will, and it could not undo a dive already
  flown; the record's job is to say that the run was tampered with (docs/guide.md).
* **A forged step.** A Step on an agent's key that the world did not publish is refused
  and counted as before; if it is one the agent would take (its number is the step the
  agent is answering or the next), the agent cannot tell it from the world's and may
  act on it: it is ``diverged`` too, and the rejection says so (instead of claiming the
  agent refused it).
* **A stalled agent.** A running agent whose vehicle has stayed surfaced longer than
  its schedule allows (two stop intervals t_eps, the listening window and the hold, a
  second, and the worst clock error, eq. 2.21) is alive but stuck (a forged ack without
  its timers, or a bug): the record's agent gets ``stalled`` ``{t, since, why}`` (only
  then: an undisturbed run never comes near it, and its record has no such key) and,
  unless it has one already (``diverged``), the fault ``stalled``.

Every fault is journaled (world/journal.py) and makes the outcome ``degraded``
(world/record.py). A part of :class:`world.core.WorldCore`.
"""

from __future__ import annotations

from auvfleet.protocol.codec import DecodeError, decode_step

from .vehicle import Vehicle

__all__ = ["Forgery", "ACKS_REMEMBERED"]

#: how many applied acks (their bytes) the world remembers per agent, to recognise a second, different one
ACKS_REMEMBERED = 8


class Forgery:
    """WorldCore's record of what it could not stop: conflicting acks, forged steps, stalls."""

    _stall_limit_s: float | None = None  # (computed on first use)
    _stall_next: float = float("-inf")  # the next virtual time a stall is looked for

    # ---------------------------------------------------------------- acks
    def _remember_ack(self, v: Vehicle, step: int, data: bytes) -> None:
        """The ack ``data`` for ``step`` was taken: kept to compare a second ack for the same step with."""
        answered = v.answered
        answered[step] = data
        answered.pop(step - ACKS_REMEMBERED, None)  # (an agent's steps are numbered one after another)
        if len(answered) > ACKS_REMEMBERED:  # (a Resync starts its numbers anew: keep the last few all the same)
            del answered[min(answered)]

    def _second_ack(self, v: Vehicle, step: int, data: bytes) -> bool:
        """An ack for ``step``, which is already answered: True if handled here (same bytes, or a conflict)."""
        taken = v.answered.get(step)
        if taken is None:
            return False
        if taken == data:
            return True  # a duplicate (the agent answered a re-sent step again): nothing to do
        why = (f"agent {v.id}: a second, different ack for step {step}, already answered and applied: one of the "
               "two was not the agent's (a forgery; --secure keeps outsiders off its key)")
        self.reject_input(why, source=v.id, key=f"agent/{v.id}/ack", reason="conflicting ack")
        self._diverged(v, f"two different acks for step {step}: the world applied the first; if it was not the "
                          "agent's, the world flew what the agent did not command and their states disagree")
        return True

    def _diverged(self, v: Vehicle, why: str) -> None:
        if v.status != "dead":
            self.mark_fault(v.id, "diverged", why)

    # ---------------------------------------------------------------- steps
    def on_forged_step(self, agent_id: int | None, key: str, data: bytes) -> None:
        """A Step that the world did not publish appeared on ``key`` (below the fleet's prefix): count it, say what it did.

        ``agent_id``: whose step key it is (None if it names none of the fleet's agents).
        """
        v = self.vehicles.get(agent_id) if agent_id is not None else None
        taken = False
        if v is not None and v.status == "running":
            try:
                step = decode_step(data)
            except DecodeError:
                step = None
            if step is not None and step.agent == v.id and v.outstanding is not None:
                resync = step.events[0].type == "resync"
                taken = resync or step.step in (v.outstanding, v.outstanding + 1)
        if taken:
            assert v is not None
            self.reject_input(f"{key}: a step not published by the world, one agent {v.id} would take: in plain "
                              "mode it cannot tell it from the world's and may act on it (--secure keeps it out)",
                              source=None, key=key, reason="not from the world")
            self._diverged(v, f"a forged step {step.step} on its key at t={self.t:.3f} s, one it may have acted "
                              "on: its state and the world's may disagree from then on")
        else:
            self.reject_input(f"{key}: a step not published by the world (not one its agent takes: it refuses it too)",
                              source=None, key=key, reason="not from the world")

    # ---------------------------------------------------------------- stalls
    def _stall_limit(self) -> float:
        """How long a running agent may stay surfaced (s): 2 t_eps + listen window + hold + 1 s + clock slack."""
        limit = self._stall_limit_s
        if limit is None:
            comms = self.scn.comms
            slack = self.t_end - (self.scn.mission.t_target + 2 * self.schedule.t_eps + comms.listen_window
                                  + comms.hold + 1.0)  # (t_end's clock term)
            limit = 2 * self.schedule.t_eps + comms.listen_window + comms.hold + 1.0 + max(0.0, slack)
            self._stall_limit_s = limit
        return limit

    def _check_stalled(self) -> None:
        """Fault ``stalled`` for each running agent surfaced for longer than :meth:`_stall_limit` (at most once a t_eps)."""
        if self.t < self._stall_next:
            return
        limit = self._stall_limit()
        self._stall_next = self.t + self.schedule.t_eps
        for i in self.ids:
            v = self.vehicles[i]
            if v.status != "running" or not v.surfaced or v.departing or v.stalled is not None:
                continue
            if self.t - v.t_surfaced > limit:
                why = (f"alive but surfaced since t={v.t_surfaced:.3f} s without a dive, longer than its schedule "
                       f"allows ({limit:.1f} s): stuck (a forged ack without its timers, or a bug)")
                self._set_vehicle(v, stalled={"t": float(self.t), "since": float(v.t_surfaced), "why": why})
                self.mark_fault(i, "stalled", why)  # (unless it has a fault already: the first is kept)
