"""The vehicles' physics at the world: surfacing with a GPS fix, and a dive within the vehicle's
limits (eq. 2.9: ||u|| <= u_max) with the current (eq. 2.5, the unicycle's integration or a
field: world/physics.py).
A part of :class:`world.core.WorldCore` (it holds the state; this is how its vehicles move).
"""

from __future__ import annotations

import math

import numpy as np

from auvfleet.protocol.messages import Fix

from .field import FieldOutsideError
from .queue import PRIO_RADIO as _PRIO_RADIO
from .rng import keyed_rng
from .vehicle import Vehicle

__all__ = ["Dives"]

_U_MAX_RTOL = 1e-9  # a command this close to u_max is the agent's own clipped one (rounding)
_KEEP_SATURATIONS = 100  # saturated dives remembered per agent (all are counted)


class Dives:
    """WorldCore's vehicles: a fix at the surface, a dive with the current."""

    def _gps_fix(self, v: Vehicle) -> tuple[float, float]:
        v.fixes += 1
        x = v.x
        std = self.scn.gps.noise_std
        if std > 0:
            x = x + std * keyed_rng(self.seed, "gps", v.id, v.fixes).standard_normal(2)
        return (float(x[0]), float(x[1]))

    def _surface(self, v: Vehicle) -> Fix:
        assert v.dive_x1 is not None
        self._moved()
        v.x = v.dive_x1.copy()
        v.surfaced = True
        v.t_surfaced, v.x_surfaced = self.t, v.x.copy()
        v.clock.surface(t_true=self.t, reads=v.pending_until, resync=self.scn.gps.resync_clock)
        self.stop_count += 1
        fix = self._gps_fix(v)
        return Fix(t=v.clock.local(self.t), x=fix)

    def _dive(self, v: Vehicle, u: np.ndarray, until: float) -> None:
        """Apply a dive command within the vehicle's limits (eq. 2.9: ||u|| <= u_max).

        The world is the vehicle: a command beyond u_max is saturated (kept in direction,
        recorded as requested and as applied), and a dive that would end before now or
        after the last instant the run may reach (``t_end``) is refused and counted. An
        agent's own dives are clipped to u_max by the agent (auvfleet.agents.control.saturate) and
        end by the mission's end, so the world never changes them.
        """
        if not v.surfaced or v.departing:
            self.reject_input(f"agent {v.id}: dive while not surfaced", source=v.id,
                              key=f"agent/{v.id}/ack", reason="dive while not surfaced")
            return
        t = self.t
        local_now = v.clock.local(t)
        if not until > local_now:
            self._refuse_dive(v, f"dive until local time {until:.6g} s, not after now ({local_now:.6g} s)")
            return
        duration = v.clock.dive_duration(t_true=t, until_local=until, dive=v.dives + 1)
        if t + duration > self.t_end:
            self._refuse_dive(
                v, f"dive of {duration:.6g} s would end at t={t + duration:.6g} s, past the run's end {self.t_end:.6g} s"
            )
            return
        v.dives += 1
        u = self._saturate_dive(v, u)
        v.max_u = max(v.max_u, float(np.hypot(*u)))
        try:
            end = self._physics.end(v.id, v.dives, x0=v.x, theta=v.theta, t0=t, u=u, duration=duration)
        except FieldOutsideError as exc:  # (a vehicle that drifted out of the field: plan refuses a box it misses)
            v.dives -= 1
            self.abort(f"agent {v.id} at t={self.t:.6g} s: {exc}")
            return
        x1, w, dive_v = end.x1, end.w, end.v
        if end.stats is not None:  # the unicycle
            v.theta = end.theta
            stats = end.stats
            if stats.saturated_u1 + stats.saturated_u2:
                self._set_vehicle(v, saturations=v.saturations + stats.saturated_u1 + stats.saturated_u2)
            v.last_dive_stats = stats.to_dict()
        v.dive_t0, v.dive_x0, v.dive_v, v.dive_end, v.dive_x1 = t, v.x.copy(), dive_v, t + duration, x1
        v.pending_until = until
        v.departing = True
        v.timer_epoch += 1
        v.last_w = w
        v.last_u_applied = u
        self._push(t + duration, _PRIO_RADIO, "surface", v.id, None)
        if v.stops and v.stops[-1].get("t_depart") is None:
            v.stops[-1]["t_depart"] = t
            self._journal("depart", agent=v.id, t=t)

    def _saturate_dive(self, v: Vehicle, u: np.ndarray) -> np.ndarray:
        """u cut to ||u|| <= u_max (eq. 2.9), direction kept; a cut is counted and remembered.

        A relative tolerance of 1e-9 lets an agent's own clipped command (which may exceed
        u_max by a rounding) through unchanged.
        """
        u_max = self.scn.mission.u_max
        norm = float(math.hypot(u[0], u[1]))
        if norm <= u_max * (1.0 + _U_MAX_RTOL):
            return u
        applied = u * (u_max / norm)
        kept = v.world_saturations
        if len(kept) < _KEEP_SATURATIONS:
            kept = [*kept, {
                "t": float(self.t), "u_requested": [float(u[0]), float(u[1])],
                "u_applied": [float(applied[0]), float(applied[1])],
            }]
        self._set_vehicle(v, world_saturated=v.world_saturated + 1, world_saturations=kept)
        return applied

    def _refuse_dive(self, v: Vehicle, why: str) -> None:
        """A dive the vehicle cannot fly: not applied, counted per agent and as a rejected input."""
        self._set_vehicle(v, refused_dives=v.refused_dives + 1)
        self.reject_input(f"agent {v.id}: {why}: refused", source=v.id)
