"""A gridded current field omega(x, t) and a dive's drift integrated through it (no I/O).

The field is what :mod:`auvfleet.world.field_io` read from a file (the mission's box and
time window only), as numpy arrays: axes ``x`` (metres east, or longitude in degrees),
``y`` (metres north, or latitude), an optional time axis in seconds since ``epoch``,
and the eastward and northward components in m/s, shape (nt, ny, nx) or (ny, nx).

Interpolation is linear in each of x, y and t (bilinear in space, then linear in
time, as a Lagrangian tracker such as OceanParcels does on a rectilinear grid).
Outside the grid's extent or its time span, or where a corner used is missing (NaN:
land, a _FillValue), the field's ``outside`` policy applies: ``refuse`` raises
:class:`FieldOutsideError` (the world aborts the run, naming where and when),
``zero`` gives no current there, ``clamp`` takes the edge's value (a missing value is
zero). Every sample is counted in :attr:`CurrentField.counts` (the record's
``current_field``).

A dive's drift (eq. 2.5 with omega = omega(x, t)) is the solution of
dx/dt = u + omega(x, t) from the dive's start, by the classical fourth-order Runge-Kutta
method at a fixed sub-step h (``current.dt``): floor(duration / h) full steps, then one
shorter step for the remainder (:func:`integrate_dive_drift`).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

__all__ = ["CurrentField", "FieldOutsideError", "integrate_dive_drift", "rk4_path", "substeps"]


class FieldOutsideError(ValueError):
    """A sample outside the field (or on a missing value) under ``outside = "refuse"``."""


def _axis(values, name: str) -> list[float]:
    a = [float(v) for v in np.asarray(values, dtype=float).ravel()]
    if len(a) < 2:
        raise ValueError(f"axis {name}: needs at least 2 points, has {len(a)}")
    if not all(b > a_ for a_, b in zip(a, a[1:])):
        raise ValueError(f"axis {name}: must be strictly increasing")
    return a


def _cell(axis: list[float], p: float) -> tuple[int, float, bool]:
    """(i, f, outside): p between axis[i] and axis[i+1], at fraction f; outside when beyond either end."""
    n = len(axis)
    outside = not (axis[0] <= p <= axis[-1])
    i = min(max(bisect_right(axis, p) - 1, 0), n - 2)
    f = (p - axis[i]) / (axis[i + 1] - axis[i])
    return i, f, outside


@dataclass
class CurrentField:
    """omega(x, y, t) on a rectilinear grid, linear interpolation (see the module's docstring).

    ``geographic``: x is longitude and y latitude (degrees); otherwise metres. ``t``:
    seconds since ``epoch`` (an ISO date, or None for a steady field with no time axis).
    ``name`` says where it came from (the file and the variables) in errors.
    """

    x: list[float]
    y: list[float]
    u: np.ndarray
    v: np.ndarray
    t: list[float] | None = None
    epoch: str | None = None
    geographic: bool = False
    outside: str = "refuse"
    name: str = "field"
    counts: dict[str, int] = field(default_factory=lambda: {"samples": 0, "outside": 0, "missing": 0})

    def __post_init__(self) -> None:
        self.x = _axis(self.x, "x")
        self.y = _axis(self.y, "y")
        u = np.asarray(self.u, dtype=float)
        v = np.asarray(self.v, dtype=float)
        if self.t is not None:
            self.t = [float(s) for s in np.asarray(self.t, dtype=float).ravel()]
            if len(self.t) == 1:
                self.t, u, v = None, u.reshape(u.shape[-2:]), v.reshape(v.shape[-2:])
            else:
                self.t = _axis(self.t, "time")
        shape = (len(self.y), len(self.x)) if self.t is None else (len(self.t), len(self.y), len(self.x))
        if u.shape != shape or v.shape != shape:
            raise ValueError(f"{self.name}: components of shape {u.shape} and {v.shape}, axes say {shape}")
        if self.outside not in ("refuse", "zero", "clamp"):
            raise ValueError(f"outside = {self.outside!r}: not refuse, zero or clamp")
        self.u, self.v = u, v
        # nested lists: scalar indexing of a list is ~10x quicker than of an array
        self._u, self._v = u.tolist(), v.tolist()

    def fresh(self) -> "CurrentField":
        """The same field with its counts at zero (the grid shared, not copied): one per run."""
        import copy

        out = copy.copy(self)
        out.counts = {"samples": 0, "outside": 0, "missing": 0}
        return out

    # ---------------------------------------------------------------- queries
    @property
    def steady(self) -> bool:
        return self.t is None

    def extent(self) -> tuple[float, float, float, float]:
        return (self.x[0], self.x[-1], self.y[0], self.y[-1])

    def speeds(self) -> np.ndarray:
        """|omega| at every grid node (NaN where missing)."""
        return np.hypot(self.u, self.v)

    # ---------------------------------------------------------------- sampling
    def _outside(self, what: str) -> None:
        self.counts["outside"] += 1
        if self.outside == "refuse":
            raise FieldOutsideError(f"{self.name}: {what}: outside the field (current.outside = 'refuse')")

    def velocity(self, px: float, py: float, t: float = 0.0) -> tuple[float, float]:
        """omega at (px, py) (the field's coordinates) and time t (s since epoch): (east, north) m/s."""
        self.counts["samples"] += 1
        i, fx, ox = _cell(self.x, px)
        j, fy, oy = _cell(self.y, py)
        if ox or oy:
            self._outside(f"position ({px:.6g}, {py:.6g})")
            if self.outside == "zero":
                return (0.0, 0.0)
            fx, fy = min(max(fx, 0.0), 1.0), min(max(fy, 0.0), 1.0)
        if self.t is None:
            a = self._bilinear(self._u, i, j, fx, fy)
            b = self._bilinear(self._v, i, j, fx, fy)
        else:
            k, ft, ot = _cell(self.t, t)
            if ot:
                self._outside(f"time {t:.6g} s after {self.epoch}")
                if self.outside == "zero":
                    return (0.0, 0.0)
                ft = min(max(ft, 0.0), 1.0)
            u0, u1, v0, v1 = self._u[k], self._u[k + 1], self._v[k], self._v[k + 1]
            a = (1.0 - ft) * self._bilinear(u0, i, j, fx, fy) + ft * self._bilinear(u1, i, j, fx, fy)
            b = (1.0 - ft) * self._bilinear(v0, i, j, fx, fy) + ft * self._bilinear(v1, i, j, fx, fy)
        if a != a or b != b:  # NaN: a corner is land or a _FillValue
            self.counts["missing"] += 1
            if self.outside == "refuse":
                raise FieldOutsideError(
                    f"{self.name}: position ({px:.6g}, {py:.6g}), time {t:.6g} s: missing value (NaN, _FillValue "
                    "or land) (current.outside = 'refuse')"
                )
            return (0.0, 0.0)
        return (a, b)

    @staticmethod
    def _bilinear(g: list, i: int, j: int, fx: float, fy: float) -> float:
        r0, r1 = g[j], g[j + 1]
        return ((1.0 - fx) * r0[i] + fx * r0[i + 1]) * (1.0 - fy) + ((1.0 - fx) * r1[i] + fx * r1[i + 1]) * fy


#: (x, y, t) -> (dx/dt, dy/dt)
Rhs = Callable[[float, float, float], tuple[float, float]]


def substeps(duration: float, h: float) -> list[float]:
    """The sub-steps of a dive of ``duration`` s at step ``h``: full steps, then the remainder.

    A remainder shorter than 1e-9 h (a rounding of duration / h) is merged into the last
    full step, so the steps always sum to ``duration`` up to rounding.
    """
    if duration <= 0:
        return []
    n = int(math.floor(duration / h))
    rem = duration - n * h
    steps = [h] * n
    if rem > 1e-9 * h:
        steps.append(rem)
    elif steps:
        steps[-1] += rem
    else:
        steps.append(duration)
    return steps


def rk4_path(rhs: Rhs, x: float, y: float, t: float, duration: float, h: float) -> tuple[float, float]:
    """The end of dx/dt = rhs(x, t) over [t, t + duration] by RK4 at sub-step h (full steps, then the remainder)."""
    for dt in substeps(duration, h):
        k1x, k1y = rhs(x, y, t)
        k2x, k2y = rhs(x + 0.5 * dt * k1x, y + 0.5 * dt * k1y, t + 0.5 * dt)
        k3x, k3y = rhs(x + 0.5 * dt * k2x, y + 0.5 * dt * k2y, t + 0.5 * dt)
        k4x, k4y = rhs(x + dt * k3x, y + dt * k3y, t + dt)
        x += (k1x + 2.0 * k2x + 2.0 * k3x + k4x) / 6.0 * dt
        y += (k1y + 2.0 * k2y + 2.0 * k3y + k4y) / 6.0 * dt
        t += dt
    return x, y


def integrate_dive_drift(
    flow: Callable[[float, float, float], tuple[float, float]],
    *,
    x0: tuple[float, float],
    t0: float,
    u: tuple[float, float],
    duration: float,
    h: float,
) -> tuple[float, float]:
    """A dive's end: dx/dt = u + omega(x, t) (eq. 2.5 with the current a field) from x0 at t0, by RK4.

    ``flow(x, y, t)`` is omega at a position (metres east/north) and world time t.
    """
    u0, u1 = float(u[0]), float(u[1])

    def rhs(x: float, y: float, t: float) -> tuple[float, float]:
        w0, w1 = flow(x, y, t)
        return (u0 + w0, u1 + w1)

    return rk4_path(rhs, float(x0[0]), float(x0[1]), float(t0), float(duration), float(h))
