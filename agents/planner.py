"""The planner: W_{k+1} by the control law, and the schedule in force (a part of the agent core).

The leader plans with it every round; a follower that is lost plans with it alone, and
a successor plans with it once it leads (issue 12), each from its own fixes towards
its own target. It owns the schedule in force: the stop it starts from, h2's reference
point and gamma, which adaptive gamma replaces (:meth:`Planner.maybe_replan`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from auvfleet.mission.estimation import RecursiveEstimate
from auvfleet.protocol.messages import Tx

from .config import AgentConfig
from .control import final_approach_waypoint, h1_waypoint, h2_waypoint

__all__ = ["MIN_DIVE", "Plan", "Planner"]

#: shortest dive the agent will accept for a waypoint (s): an arrival time closer than
#: this is stale.
MIN_DIVE = 1e-6


@dataclass
class Plan:
    """The waypoint of the next dive: W_{k+1}, its arrival time and whether it is the last."""

    round: int
    waypoint: np.ndarray
    arrival: float
    final: bool
    alone: bool = False
    replanned: bool = False
    frames: tuple[Tx, ...] = ()


class Planner:
    """The control law over the schedule in force (eqs. 2.27, 2.34, 2.44)."""

    def __init__(self, cfg: AgentConfig, log: Callable[[str], None]) -> None:
        self.cfg = cfg
        self._log = log
        # the plan in force: schedule, the stop it starts from, and h2's reference point.
        # Adaptive gamma (Estimation.adaptive) replaces them at the leader.
        self.sched = cfg.schedule
        self.k_base = 0
        self.x_ref = np.asarray(cfg.x_0, dtype=float)
        self.gamma_in_use = cfg.gamma
        self.replans = 0

    def law_plan(self, *, k: int, t: float, x: np.ndarray, drift: np.ndarray) -> Plan | None:
        """W_{k+1} by the chosen law: h1 (eq. 2.27), h2 (eq. 2.34) or the final approach (eq. 2.44).

        From stop k (fix x, local clock t, drift delta_k) towards this agent's target.
        Returns None when the schedule in force has no stop after k.
        """
        sch, x_target = self.sched, self.cfg.x_target
        if self.cfg.strategy == "h1":
            return self._plan(k=k, t=t, main=lambda i, arrival: h1_waypoint(
                x_k=x, t_k=t, t_next=arrival, x_target=x_target, t_n=sch.t_n))
        return self._plan(k=k, t=t, main=lambda i, arrival: h2_waypoint(
            x_k=x, drift_k=drift, x_0=self.x_ref, x_target=x_target, t_0=sch.t0, t_n=sch.t_n, t_eps=sch.t_eps))

    def line_plan(self, *, k: int, t: float) -> Plan | None:
        """W_{k+1} on this agent's ideal line, eq. 2.37: x_0 + (i/N)(x_target - x_0) at t_i.

        Where the formation's plan puts this agent's slot at the next stop, whatever the
        vehicle's own position: a follower re-admitted after missing rounds (a resync)
        flies there while it hears no waypoint, to come back within radio range of the
        others (the control law from its own, lagging, position keeps it behind: h1
        spreads the lag over the rounds left, and a lost round's listening window is time
        it does not move). The final approach aims at the target itself (eq. 2.44).
        Returns None when the schedule in force has no stop after k.
        """
        sch, x_target = self.sched, np.asarray(self.cfg.x_target, dtype=float)
        return self._plan(k=k, t=t, main=lambda i, arrival: self.x_ref + (i / sch.n_waypoints) * (x_target - self.x_ref))

    def _plan(self, *, k: int, t: float, main: Callable[[int, float], np.ndarray]) -> Plan | None:
        """The plan for the stop after k: ``main(i, t_i)`` on the main approach, the target on the final one."""
        nxt = self._next_stop(k=k, t=t)
        if nxt is None:
            return None
        i, arrival, final = nxt
        if i > self.sched.n_waypoints:
            w = final_approach_waypoint(x_target=self.cfg.x_target)
        else:
            w = main(i, arrival)
        return Plan(round=k + 1, waypoint=w, arrival=arrival, final=final)

    def _next_stop(self, *, k: int, t: float) -> tuple[int, float, bool] | None:
        """The schedule in force's next stop after k: (index i, t_i, whether it is the last), or None.

        A vehicle that surfaced after that stop's time (clock lag) skips the stops it can
        no longer make, keeping the schedule's times.
        """
        sch = self.sched
        i = k + 1 - self.k_base  # index of the next stop in the schedule in force
        while i <= sch.last_stop and sch.time(i) - t < MIN_DIVE:
            self._log(f"stop {i} of the schedule (t={sch.time(i):.3f}) already passed at t={t:.3f}: skipped")
            i += 1
            self.k_base -= 1
        if i > sch.last_stop:
            return None
        return i, sch.time(i), i == sch.last_stop

    def maybe_replan(self, *, estimate: RecursiveEstimate, k: int, aimed: np.ndarray) -> bool:
        """Adaptive gamma (beyond the thesis; its conclusion names the over-approximation as open).

        Once the leader's estimate rests on ``min_reports`` drifts, gamma is replaced by
        gamma^k = max |w| over E(mu_k, k^2 Sigma_k) (eq. 4.13) for the configured
        confidence k, and the remaining stops are re-planned from this stop:
        t_eps = eps / gamma^k, N and t_f anew (eqs. 2.19-2.22) with t0 := t_k. h2 then
        aims along the line from W_k (eq. 2.37 restarted). Off by default.
        """
        cfg = self.cfg
        if not cfg.adaptive or estimate.n < cfg.min_reports or k >= self.sched.n_waypoints + self.k_base:
            return False
        from .disturbance_set import gamma_k
        from auvfleet.mission.schedule import ScheduleError, waypoint_schedule

        g = float(gamma_k(mu=estimate.mu, sigma=estimate.sigma, k=cfg.confidence_k))
        if not (g > 0 and np.isfinite(g)):
            return False
        t_k = self.sched.time(k - self.k_base)
        try:
            new = waypoint_schedule(t0=t_k, t_target=self.sched.t_target, epsilon=cfg.epsilon, gamma=g)
        except ScheduleError:
            return False  # less than one t_eps left: keep the plan in force
        self.sched, self.k_base, self.x_ref = new, k, aimed.copy()
        self.gamma_in_use = g
        self.replans += 1
        self._log(
            f"adaptive gamma at stop {k}: gamma^{cfg.confidence_k:g} = {g:.4f} from {estimate.n} reports; "
            f"t_eps = {new.t_eps:.4f} s, {new.n_waypoints} stops left, t_f = {new.t_f:.4f} s"
        )
        return True
