"""From a plan to a dive: adopt it (send its frames, hold and re-send, or dive at once),
dive with u = (W^j - x^j) / (t_{k+1} - now) clipped to u_max (eqs. 2.27, 2.34 through
the planner; the follower's law after eqs. 3.14 / 3.15), finish, and the stop record.
A part of :class:`agents.core.AgentCore` (it holds the state; this is how it dives).
"""

from __future__ import annotations

import numpy as np

from auvfleet.protocol.messages import Dive, Finish, SetTimer, StopRecord

from .control import ControlError, saturate, velocity_to
from .modes import Mode
from .planner import MIN_DIVE, Plan

__all__ = ["Diving"]


def _vec(v: np.ndarray | None) -> tuple[float, float] | None:
    return None if v is None else (float(v[0]), float(v[1]))


class Diving:
    """AgentCore's planning and diving: the leader's plan, a lost agent's own, the dive, the finish."""

    def _leader_plan(self) -> Plan | None:
        assert self.leading is not None and self.aimed is not None
        replanned = self.planner.maybe_replan(estimate=self.estimate, k=self.k, aimed=self.aimed)
        plan = self._law_plan()
        if plan is None:
            return None
        if replanned:
            plan.replanned = True
        plan.frames = self.leading.frames(plan, k=self.k, scheme=self.scheme)
        return plan

    def _restamp_receipt(self, actions: list) -> list:
        """The leader heard reports in this step: its waypoint frames leave with them acknowledged.

        A frame is transmitted when the step's ack is applied, so its receipt is the
        leader's holding at the end of the step (with gathering, the whole round).
        """
        plan = self.plan
        if plan is None or not plan.frames or self.leading is None:
            return actions
        ids = {id(f) for f in plan.frames}
        if self.mode is not Mode.HOLDING and not any(id(a) in ids for a in actions):
            return actions  # its frames have left and will not be sent again: nothing to stamp
        fresh = dict(zip(map(id, plan.frames), self.leading.frames(plan, k=self.k, scheme=self.scheme)))
        plan.frames = tuple(fresh.values())
        return [fresh.get(id(a), a) for a in actions]

    def _alone_plan(self) -> Plan | None:
        plan = self._law_plan()
        if plan is not None:
            plan.alone = True
        return plan

    def _catch_up_plan(self) -> Plan | None:
        """A re-admitted follower, lost: to its slot of the formation's line at the next stop (eq. 2.37)."""
        plan = self.planner.line_plan(k=self.k, t=self.t)
        if plan is not None:
            plan.alone = True
            self.log.append(f"catching up after a resync: to its slot of the formation's line for stop {plan.round}")
        return plan

    def _law_plan(self) -> Plan | None:
        assert self.x is not None
        return self.planner.law_plan(k=self.k, t=self.t, x=self.x, drift=self.drift)

    def _adopt(self, plan: Plan) -> list:
        """Take plan as the next dive: send its frames, then hold (re-sending) or dive."""
        self.plan = plan
        actions: list = list(plan.frames)
        if self.cfg.hold > 0 and plan.frames:
            self.mode = Mode.HOLDING
            self.hold_until = min(self.t + self.cfg.hold, plan.arrival - MIN_DIVE)
            if self.hold_until > self.t:
                actions.append(SetTimer(at=self.hold_until, tag="hold"))
                if self.t + self.cfg.resend_interval < self.hold_until:
                    actions.append(SetTimer(at=self.t + self.cfg.resend_interval, tag="resend"))
                return actions
        return actions + self._dive()

    def _dive(self) -> list:
        plan = self.plan
        assert plan is not None and self.x is not None
        if plan.arrival - self.t < MIN_DIVE:
            # held past the arrival time: the plan cannot be flown (hold < t_eps is validated)
            self.log.append(f"no time left for round {plan.round} (t={self.t:.3f}, arrival {plan.arrival:.3f})")
            return self._finish("lost" if self.alone else "stopped")
        try:
            u_req = velocity_to(waypoint=plan.waypoint, x=self.x, t_now=self.t, t_arrival=plan.arrival)
        except ControlError as exc:  # pragma: no cover - guarded above
            self._reject(str(exc))
            return []
        u, clipped = saturate(u_req, u_max=self.cfg.u_max)
        actions: list = [self._stop_record()]
        self.aimed = np.asarray(plan.waypoint, dtype=float)
        self.dive_from = self.x.copy()
        self.plan_arrival_dt = plan.arrival - self.t
        self.dive_final = plan.final
        self.u_last, self.u_req_last, self.clipped_last = u, u_req, clipped
        self.mode = Mode.DIVING
        actions.append(Dive(u=_vec(u), until=plan.arrival))
        return actions

    def _finish(self, status: str) -> list:
        # an agent shut down before its first fix (a run aborted at start-up) has no stop to record
        actions: list = [] if self.x is None else [self._stop_record()]
        self.mode = Mode.ARRIVED if status == "arrived" else Mode.STOPPED
        lost = status == "arrived" and self.alone and not self.alone_last_leg
        actions.append(Finish(status="lost" if lost else status))
        return actions

    def _stop_record(self) -> StopRecord:
        assert self.x is not None
        first = self.k == 0 or self._resynced  # no dive behind it
        resync, self._resynced = self._resynced, False
        return StopRecord(
            k=self.k,
            t=self.t_fix,
            x=_vec(self.x),
            waypoint=None if first else _vec(self.aimed),
            drift=None if first else _vec(self.drift),
            u=None if first else _vec(self.u_last),
            u_requested=None if first else _vec(self.u_req_last),
            clipped=False if first else self.clipped_last,
            lost=self.lost_at_stop,
            rejoined=self.rejoined_at_stop,
            alone=self.alone,
            resync=resync,
        )
