"""A dive's end as the world computes it: eq. 2.5, the unicycle's integration, or a current field.

:class:`DivePhysics` holds what a world knows of its vehicles' physics (each agent's
current model, the run's current field, the unicycle's parameters) and moves one dive
from its start to its end. The world core (world/dives.py) and the bench's sea
(world/hil/sea.py, hardware in the loop) both use it, so a vehicle on the bench moves
exactly as it does in simulation. Pure: no I/O, no clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from auvfleet.protocol.scenario import Scenario

from .currents import current_velocity
from .unicycle import DiveStats, UnicycleParams, UnicycleState, integrate_dive

__all__ = ["DiveEnd", "DivePhysics"]


@dataclass(frozen=True)
class DiveEnd:
    """Where a dive ends: ``x1``; the dive's current ``w`` (its mean along the path through a field);
    the unicycle's heading and integration counts (``stats``; None for the integrator and the field)."""

    x1: np.ndarray
    w: np.ndarray
    v: np.ndarray  # the dive's mean ground velocity (x1 - x0) / duration, or u + w
    theta: float
    stats: DiveStats | None


class DivePhysics:
    """The world's physics of a dive for every agent of ``scenario``.

    Parameters
    ----------
    scenario : Scenario
        Its ``current`` (and each agent's own), ``vehicle`` (integrator or unicycle).
    seed : int
        The run's seed: the current of (seed, agent, dive) is drawn as world/currents.py does.
    field : optional
        The current field (world/field.py) of a ``current.model = "field"`` scenario.
    """

    def __init__(self, scenario: Scenario, *, seed: int, field: Any = None) -> None:
        self.seed = seed
        self.currents = {i: scenario.current_for(i) for i in scenario.ids}
        self.ocean = None  # world/ocean.py: the current field of this run (model "field")
        if scenario.current.model == "field" and field is not None:
            from .ocean import FieldCurrent

            self.ocean = FieldCurrent(field, scenario, seed=seed)
        veh, m = scenario.vehicle, scenario.mission
        self.unicycle = (
            UnicycleParams(l=veh.l, u1_max=veh.u1_max or m.u_max, u2_max=veh.u2_max, dt=veh.dt)
            if veh.model == "unicycle" else None
        )

    def current(self, agent_id: int, dive: int) -> np.ndarray:
        """The current of dive ``dive`` (from 1) of agent ``agent_id`` (eq. 2.5's w; a field's residual)."""
        return current_velocity(self.currents[agent_id], seed=self.seed, agent_id=agent_id, dive=dive)

    def end(self, agent_id: int, dive: int, *, x0: np.ndarray, theta: float, t0: float, u: np.ndarray,
            duration: float) -> DiveEnd:
        """Dive ``dive`` of agent ``agent_id`` from ``x0`` (heading ``theta``) at world time ``t0`` with the
        applied velocity ``u`` for ``duration`` s.

        - a field (``current.model = "field"``): the path through the field with the residual current
          (world/ocean.py, RK4); ``w`` is the dive's mean current. Raises
          :class:`~.field.FieldOutsideError` where the path leaves the field under ``outside = "refuse"``;
        - the unicycle (eq. 1.14-1.19): its integration (world/unicycle.py);
        - the integrator, eq. 2.5 with u and w constant over the dive: x1 = x0 + (u + w) duration.
        """
        w = self.current(agent_id, dive)
        if self.currents[agent_id].model == "field":
            if self.ocean is None:
                raise RuntimeError(f"agent {agent_id}: current.model = 'field' but the world was given no field "
                                   "(auvfleet.world.field_io.load_field)")
            x1 = self.ocean.dive(x0, t0, u, w, duration)
            dive_v = (x1 - x0) / duration
            return DiveEnd(x1=x1, w=dive_v - u, v=dive_v, theta=theta, stats=None)
        if self.unicycle is not None:
            state, stats = integrate_dive(
                UnicycleState(p=(float(x0[0]), float(x0[1])), theta=theta),
                u_c=u, w=w, duration=duration, params=self.unicycle,
            )
            return DiveEnd(x1=np.asarray(state.p, dtype=float), w=w, v=u + w, theta=state.theta, stats=stats)
        # eq. 2.5 with constant u and w over the dive, x1 = x + (u + w) duration, element by element (the same
        # float operations as the array form)
        (u0, u1), (w0, w1), (p0, p1) = u.tolist(), w.tolist(), x0.tolist()
        s0, s1 = u0 + w0, u1 + w1
        x1 = np.array([p0 + s0 * duration, p1 + s1 * duration])
        return DiveEnd(x1=x1, w=w, v=np.array([s0, s1]), theta=theta, stats=None)
