"""The world's current when it is a field (scenario ``current.model = "field"``): what a seed changes, and a dive.

:class:`FieldCurrent` ties a :class:`~auvfleet.world.field.CurrentField` (passed in by
the shell: :func:`auvfleet.world.field_io.load_field`) to one run:

* **time**: world time t is field time ``start + launch + (t - t0)``, where ``start``
  is ``mission.start_time`` (the field's first time when not given) and ``launch`` is
  drawn uniformly in [0, ``current.launch_window``] from the run's keyed generator
  (seed, "launch"): the one thing of the field a seed changes;
* **place**: a metres field is sampled at (x, y); a lat/lon field at the vehicle's
  true lat/lon, (x, y) through the scenario's ``[frame]`` (pyproj), its east/north
  components taken as east/north in the frame (within tens of km of the origin the
  grid's north turns by under a degree);
* **residual**: the scenario's ``mean``/``cov`` (zero by default) are today's
  normal-per-dive draw (the same generator and numbers, world/currents.py), held over
  the dive and added to the field;
* **a dive** (eq. 2.5 with omega = omega(x, t)): dx/dt = u + omega(x, t) + residual,
  RK4 at sub-step ``current.dt`` (:func:`auvfleet.world.field.integrate_dive_drift`).

No I/O: the file was read by the shell.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from auvfleet.protocol.ocean import parse_time
from auvfleet.protocol.scenario import Scenario

from .field import CurrentField, integrate_dive_drift
from .rng import keyed_rng

__all__ = ["FieldCurrent", "launch_offset"]


def launch_offset(seed: int, window: float) -> float:
    """The run's launch, seconds after ``mission.start_time``: uniform in [0, window], keyed by (seed, "launch")."""
    if window <= 0:
        return 0.0
    return float(window * keyed_rng(seed, "launch").random())


class FieldCurrent:
    """One run's current field: time shift, frame and the drift of a dive (see the module's docstring)."""

    def __init__(self, field: CurrentField, scenario: Scenario, *, seed: int) -> None:
        c = scenario.current
        self.scenario_current = c
        self.field = field
        self.h = float(c.dt)
        self.launch = launch_offset(seed, c.launch_window)
        start = 0.0
        if field.epoch is not None and scenario.mission.start_time is not None:
            delta = parse_time(scenario.mission.start_time) - parse_time(field.epoch)
            start = delta.total_seconds()
        self.start_s = start  # field time of the mission's start, before the launch draw
        self.shift = start + self.launch - scenario.mission.t0
        self.frame = scenario.frame
        if field.geographic and self.frame is None:
            raise ValueError(f"{field.name}: a lat/lon field needs the scenario's [frame]")
        self._wrap = field.geographic and field.x[-1] > 180.0
        self.residual = c.model == "field" and (any(c.mean) or any(any(r) for r in c.cov))

    def flow(self, x: float, y: float, t: float) -> tuple[float, float]:
        """omega at (x, y) metres east/north and world time t."""
        if self.frame is not None and self.field.geographic:
            lat, lon = self.frame.to_latlon(x, y)
            if self._wrap and lon < 0:
                lon += 360.0
            return self.field.velocity(lon, lat, t + self.shift)
        return self.field.velocity(x, y, t + self.shift)

    def dive(self, x0: np.ndarray, t0: float, u: np.ndarray, residual: np.ndarray, duration: float) -> np.ndarray:
        """The dive's end: u and the residual constant, the field along the path (RK4)."""
        r0, r1 = (float(residual[0]), float(residual[1])) if self.residual else (0.0, 0.0)
        if self.residual:
            def flow(x: float, y: float, t: float) -> tuple[float, float]:
                w0, w1 = self.flow(x, y, t)
                return (w0 + r0, w1 + r1)
        else:
            flow = self.flow
        x1 = integrate_dive_drift(flow, x0=(float(x0[0]), float(x0[1])), t0=t0, u=(float(u[0]), float(u[1])),
                                  duration=duration, h=self.h)
        return np.array(x1)

    def summary(self) -> dict[str, Any]:
        """The record's ``current_field``: where the field came from, the run's launch and the counts."""
        f = self.field
        c = self.scenario_current
        return {
            "source": f.name, "file": c.file, "variables": list(c.variables) if c.variables else None,
            "depth_range": list(c.depth_range) if c.depth_range else None, "geographic": f.geographic, "outside": f.outside, "dt": self.h,
            "epoch": f.epoch, "start_s": self.start_s, "launch_s": self.launch, "residual": bool(self.residual),
            "extent": list(f.extent()), "counts": dict(f.counts),
        }
