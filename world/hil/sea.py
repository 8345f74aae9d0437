"""The sea of a fleet on the bench: true positions, dives moved by the world's physics, the sky, the air.

Hardware in the loop with several vehicles (``auvfleet.hil.run_hil_fleet``, real time)
and the in-process fleet bench (tests/hardware/fleet_bench.py, a virtual clock) run one
loop over the fleet's autopilots (world/hil/autopilot.py). Each tick the loop tells the
sea what each vehicle's autopilot holds (:meth:`Sea.update`: submerged or not, the
commanded velocity), and the sea:

- **starts a dive** when a vehicle goes under, counting its dives from 1 as the world
  does (world/dives.py), with the velocity its autopilot was commanded (cut to u_max,
  eq. 2.9, as the world cuts it);
- **ends it** when the vehicle comes up, where the world's own physics puts the whole
  dive over its real length (world/physics.py: eq. 2.5 with the current of (seed,
  agent, dive), the unicycle's integration, or a current field). Between the two, the
  position is x0 + (u + w) tau (for the autopilot's telemetry and the range gate); a
  velocity commanded again mid-dive ends one leg and starts the next, in the same dive;
- says when the vehicle's **GPS** sees the sky (:meth:`Sea.sees_sky`): surfaced for
  ``acquire_s`` at least. A receiver takes a moment to fix again after its antenna was
  under water; the bench keeps that moment so that no vehicle can fix, and talk, before
  every vehicle due at the same instant is up: a vehicle on real devices surfaces a few
  milliseconds to a tenth of a second after simulated ones (its shell's 20 ms poll, its
  MAVLink round trip, the machine's load), and without it a simulated neighbour's first
  frame of a stop could be sent while the real one was still under;
- says when its **radio** antenna is up (:meth:`Sea.antenna_up`): surfaced, or less than
  ``antenna_s`` into a dive (a vehicle descending at 0.5 m/s), so that frames sent as a
  vehicle leaves still go out, as in simulation, where a vehicle diving at an instant
  still talks until the instant ends;
- passes **frames** (:meth:`Sea.air`): a frame written by a vehicle whose antenna is up
  reaches every other vehicle whose antenna is up within ``radio.range`` of its true
  position, as bytes on its line. Loss, latency, bit rate and outages are not played
  (``auvfleet.hil.hil_refusal`` refuses them).

Every surfacing is kept (:attr:`Sea.surfacings`: mission time, position, the dive's
current), the truth a bench's record adds to each vehicle's own stops. Pure: no I/O; the
clock is the caller's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from auvfleet.protocol.scenario import Scenario

from ..physics import DivePhysics

__all__ = ["Sea", "ACQUIRE_S", "ANTENNA_S"]

#: s a GPS receiver takes to fix again after surfacing, on the bench
ACQUIRE_S = 0.4
#: s into a dive the radio antenna is still above the water
ANTENNA_S = 0.5
_U_MAX_RTOL = 1e-9  # (world/dives.py: a command this close to u_max is the agent's own clipped one)


@dataclass
class _Leg:
    dive: int  # the vehicle's dive number, from 1
    start: float  # the caller's clock at the leg's start
    t: float  # mission time at the leg's start
    x0: np.ndarray
    u: np.ndarray  # applied (east, north), m/s
    w: np.ndarray  # the dive's current (a field's residual)


class Sea:
    """The true state of every vehicle of ``scenario`` on the bench, and the air between them.

    Parameters
    ----------
    scenario : Scenario
        Its vehicles' starts, currents and vehicle model, and ``radio.range``.
    seed : int
        The run's seed (the currents' draws).
    field : optional
        The current field of a ``current.model = "field"`` scenario (world/field_io.py).
    acquire_s, antenna_s : float
        The GPS receiver's time to fix after surfacing; the radio antenna's time above water into a dive.
    """

    def __init__(self, scenario: Scenario, *, seed: int, field: Any = None, acquire_s: float = ACQUIRE_S,
                 antenna_s: float = ANTENNA_S) -> None:
        self.scenario = scenario
        self.physics = DivePhysics(scenario, seed=seed, field=field)
        self.ids = list(scenario.ids)
        self.range = scenario.radio.range
        self.u_max = scenario.mission.u_max
        self.acquire_s, self.antenna_s = acquire_s, antenna_s
        self.x = {i: np.asarray(scenario.start(i), dtype=float) for i in self.ids}
        self.theta = {i: self._heading(i) for i in self.ids}
        self.dives = {i: 0 for i in self.ids}
        self.surfacings: dict[int, list[tuple[float, tuple[float, float], tuple[float, float]]]] = {
            i: [] for i in self.ids}
        self.sent = {i: 0 for i in self.ids}  # frames put on the air (antenna up)
        self.unheard = {i: 0 for i in self.ids}  # frames within range of i while its antenna was down
        self._leg: dict[int, _Leg | None] = {i: None for i in self.ids}
        self._dived_at = {i: -math.inf for i in self.ids}
        self._surfaced_at = {i: -math.inf for i in self.ids}  # (at the start: surfaced long ago)
        self._w = {i: np.zeros(2) for i in self.ids}  # the current of the last dive

    def _heading(self, i: int) -> float:
        """The unicycle's heading at the start, as the world sets it (world/core.py): toward the target."""
        veh = self.scenario.vehicle
        if veh.model != "unicycle":
            return 0.0
        if veh.heading is not None:
            return float(veh.heading)
        d = np.asarray(self.scenario.target(i)) - self.x[i]
        return math.atan2(d[1], d[0])

    # ------------------------------------------------------------ the vehicles
    def update(self, i: int, *, submerged: bool, velocity: tuple[float, float], now: float, t: float) -> None:
        """Vehicle ``i``'s autopilot at the caller's time ``now`` (mission time ``t``): under or not, and its
        commanded horizontal velocity ``velocity`` = (north, east) m/s (MAVLink's local NED)."""
        leg = self._leg[i]
        if submerged:
            u = self._applied(velocity)
            if leg is None:
                self.dives[i] += 1
                self._dived_at[i] = now
                self._leg[i] = _Leg(self.dives[i], now, t, self.x[i].copy(), u, self.physics.current(i, self.dives[i]))
            elif not np.array_equal(u, leg.u):  # commanded again, otherwise: the next leg of the same dive
                self._end_leg(i, leg, now)
                self._leg[i] = _Leg(leg.dive, now, t, self.x[i].copy(), u, leg.w)
        elif leg is not None:
            self._end_leg(i, leg, now)
            self._leg[i] = None
            self._surfaced_at[i] = now
            self.surfacings[i].append((t, (float(self.x[i][0]), float(self.x[i][1])),
                                       (float(self._w[i][0]), float(self._w[i][1]))))

    def _applied(self, velocity: tuple[float, float]) -> np.ndarray:
        vn, ve = float(velocity[0]), float(velocity[1])
        u = np.array([ve, vn])  # (x east, y north)
        norm = math.hypot(ve, vn)
        if norm > self.u_max * (1.0 + _U_MAX_RTOL):
            u = u * (self.u_max / norm)
        return u

    def _end_leg(self, i: int, leg: _Leg, now: float) -> None:
        duration = now - leg.start
        if duration <= 0:
            return
        end = self.physics.end(i, leg.dive, x0=leg.x0, theta=self.theta[i], t0=leg.t, u=leg.u, duration=duration)
        self.x[i], self.theta[i], self._w[i] = end.x1, end.theta, end.w

    def position(self, i: int, now: float) -> tuple[float, float]:
        """Vehicle ``i``'s true position at ``now`` (mid-dive: along u + w from the leg's start)."""
        leg = self._leg[i]
        if leg is None:
            return (float(self.x[i][0]), float(self.x[i][1]))
        tau = now - leg.start
        return (float(leg.x0[0] + (leg.u[0] + leg.w[0]) * tau), float(leg.x0[1] + (leg.u[1] + leg.w[1]) * tau))

    def submerged(self, i: int) -> bool:
        return self._leg[i] is not None

    def sees_sky(self, i: int, now: float) -> bool:
        """Can vehicle ``i``'s GPS fix at ``now``: surfaced for ``acquire_s`` at least."""
        return self._leg[i] is None and now - self._surfaced_at[i] >= self.acquire_s

    def antenna_up(self, i: int, now: float) -> bool:
        """Is vehicle ``i``'s radio antenna above water at ``now``: surfaced, or less than ``antenna_s`` into a dive."""
        return self._leg[i] is None or now - self._dived_at[i] < self.antenna_s

    # ------------------------------------------------------------ the air
    def air(self, i: int, data: bytes, now: float) -> list[int]:
        """Vehicle ``i`` wrote the frame ``data`` at ``now``: who hears it (its antenna up, within range)."""
        if not self.antenna_up(i, now):
            return []
        self.sent[i] += 1
        here = self.position(i, now)
        heard = []
        for j in self.ids:
            if j != i and math.dist(here, self.position(j, now)) <= self.range:
                if self.antenna_up(j, now):
                    heard.append(j)
                else:
                    self.unheard[j] += 1
        return heard
