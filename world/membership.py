"""Who counts in a run: an agent refused (protocol version), dead (its liveliness token gone),
back (re-admitted with a Resync, issue 12), its fault, and a stall. A part of
:class:`world.core.WorldCore` (it holds the state; this is how it counts agents in and out).
"""

from __future__ import annotations

import numpy as np

from auvfleet.protocol.codec import encode
from auvfleet.protocol.messages import Resync, Shutdown, Step

from .queue import PRIO_RADIO as _PRIO_RADIO
from .vehicle import Vehicle

__all__ = ["Membership"]


class Membership:
    """WorldCore's agents in and out: refusal, death, re-admission, faults."""

    def _refuse_agent(self, v: Vehicle, why: str) -> None:
        """Refuse agent v for good (its protocol version is not the world's): counted out like a dead one.

        Its fault (kind ``protocol``) and the refusal (reason ``protocol version``) say
        why; a Shutdown step with the same reason waits in :attr:`refused` for the shell
        to send, so the agent can exit with the message.
        """
        self.reject_input(why, source=v.id, key=f"agent/{v.id}/ack", reason="protocol version")
        self.mark_fault(v.id, "protocol", why)
        step = Step(step=v.step_seq, agent=v.id, events=[Shutdown(reason=why[:200])])
        v.outstanding = v.step_seq  # (not waited for: its answer is taken as a duplicate, not refused)
        v.step_seq += 1
        self.refused.append((v.id, encode(step)))
        self.on_agent_dead(v.id)

    def on_agent_dead(self, agent_id: int, *, noticed_at: float | None = None) -> None:
        """The agent's process is gone (liveliness token vanished): nobody waits for it.

        Its fault is recorded as ``vanished`` at virtual time ``self.t``: the world knows
        only that the token went, not why (a launcher that knows the process refines it).
        ``noticed_at`` is the shell's wall clock at that moment (volatile; for that merge).
        """
        v = self.vehicles.get(agent_id)
        if v is None or v.status == "dead":
            return
        prev = v.status
        self._set_vehicle(v, status="dead")
        v.was = prev
        self.mark_fault(
            agent_id, "vanished", f"its liveliness token vanished at t={self.t:.3f} s (was {prev})",
            noticed_at=noticed_at,
        )
        self._moved()
        if agent_id in self._leading:
            self._leading.discard(agent_id)
            k = v.stops[-1]["k"] if v.stops else 0
            self._lead_change({"k": k, "t": float(self.t), "agent": agent_id, "leader": None, "reason": "dead"})
        if v.held is not None:
            v.held = None
            self._held.discard(agent_id)
        if agent_id in self._waiting:
            self._waiting.discard(agent_id)
            v.acked = None
            if not self._waiting:
                self._apply_batch()
        elif self._started and not self._waiting and not self._finished:
            self._check_finished()

    def on_agent_back(self, agent_id: int) -> bool:
        """The process of a dead agent is back (its liveliness token reappeared): re-admit it.

        A process that froze past its lease and resumed, or one started again with
        ``--rejoin``, joins the running mission (issue 12): while it was gone its vehicle
        finished the dive it was on and stayed surfaced, drifting with the current of
        that dive; now the world hands it a :class:`~protocol.messages.Resync` (a fix,
        its clock, the fleet's round) at once, or when it surfaces if it is still diving.
        Its ``fault`` stays (the run is ``degraded``); ``restarts`` and ``rejoins`` say
        it came back. Returns False when there is nothing to rejoin (the agent was not
        dead, had finished before it died, or the run is over).
        """
        v = self.vehicles.get(agent_id)
        if v is None or v.status != "dead" or v.was != "running" or self._finished or not self._started:
            return False
        self._moved()
        v.timers_void_before = self._seq  # whatever its old process set is void
        v.hear_waypoints, v.hear_reports, v.report_srcs, v.gather = True, True, None, frozenset()
        self._set_vehicle(v, status="running", restarts=v.restarts + 1)
        if not v.surfaced and not v.departing and v.dive_end > self.t:
            v.resync_pending = True  # its surface event, still queued, resynchronises it
            return True
        if not v.surfaced or v.departing:  # its dive ended while it was gone: it surfaced then
            assert v.dive_x1 is not None
            v.departing = False
            v.x = v.dive_x1.copy()
            v.surfaced = True
            v.t_surfaced = v.dive_end
        self._push(self.t, _PRIO_RADIO, "resync", agent_id, None)
        return True

    def _resync(self, v: Vehicle) -> Resync:
        """The vehicle's (re-)admission now: it drifted with the current while surfaced, its fix, the round."""
        v.resync_pending = False
        v.version_step = v.step_seq  # the step that carries this Resync: its answer states the version
        drift_w = v.last_w if v.last_w is not None else np.zeros(2)
        v.x = v.x + drift_w * max(0.0, self.t - v.t_surfaced)
        v.t_surfaced, v.x_surfaced = self.t, v.x.copy()
        v.clock.surface(t_true=self.t, reads=v.clock.local(self.t), resync=self.scn.gps.resync_clock)
        sch = self.schedule
        k = max((i for i in range(sch.last_stop + 1) if sch.time(i) <= self.t + 1e-9), default=0)
        x = self._gps_fix(v)
        self._set_vehicle(v, rejoins=[*v.rejoins, {"t": float(self.t), "k": k, "x": [float(x[0]), float(x[1])]}])
        return Resync(t=v.clock.local(self.t), x=x, k=k)

    def mark_fault(
        self, agent_id: int, kind: str, why: str, *, signal: str | None = None, returncode: int | None = None,
        noticed_at: float | None = None,
    ) -> None:
        """Record why agent ``agent_id``'s process stopped counting (its first fault is kept).

        ``kind``: what the world saw, ``vanished`` (token gone) or ``timeout`` (no answer);
        a launcher refines it with the process's own facts (``killed``, ``exited``,
        ``lease``; see auvfleet.faults). Any fault makes the run ``degraded`` at best
        (world.record.outcome_of).
        """
        v = self.vehicles[agent_id]
        if v.fault is not None:
            return
        fault = {"kind": kind, "t": float(self.t), "signal": signal, "returncode": returncode, "why": why}
        if noticed_at is not None:
            fault["noticed_at"] = float(noticed_at)
        self._set_vehicle(v, fault=fault)

    def stalled(self, seconds: float) -> None:
        """No answer from the agents waited for in ``seconds`` of wall time: each has a
        ``timeout`` fault and the run is aborted."""
        waiting = sorted(self._waiting)
        for i in waiting:
            self.mark_fault(i, "timeout", f"no answer to step {self.vehicles[i].outstanding} for {seconds:.0f} s")
        self.abort(f"no answer from agents {waiting} for {seconds:.0f} s")
