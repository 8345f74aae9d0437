"""The unicycle vehicle of thesis section 1.4.2, driven through an offset point.

The onboard software always commands a Cartesian velocity ``u^C`` for a dive; this
module is the world-side option that flies it on a unicycle (eq. 1.14) instead of
the plain integrator ``x' = u + w`` (eq. 2.1). The world controls the point

    p = centre + l [cos th, sin th]

at a distance ``l`` ahead of the centre, through the decoupling matrix (eq. 1.16)

    A(th) = [[cos th, -l sin th],
             [sin th,  l cos th]],      [u1, u2] = A(th)^-1 u^C,

so that, with a current ``w`` held constant over the dive (eq. 1.19),

    p' = A(th) [u1, u2] + w,      th' = u2.

Within the limits of eq. 1.15 this is exactly ``p' = u^C + w``; the heading is the
only extra state. The limits are enforced by clipping each control separately,
``u1 <- clip(u1, -u1_max, u1_max)`` and ``u2 <- clip(u2, -u2_max, u2_max)``: a
real vehicle saturates its thrust and its rudder independently, and clipping
component-wise keeps the commanded sign of each. Every saturation is counted in
:class:`DiveStats` so that the world can report when the thesis's assumption that
the turning rate bound "is always satisfied" (text before eq. 1.18) fails.

Nothing here does I/O or knows about Zenoh.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "UnicycleParams",
    "UnicycleState",
    "DiveStats",
    "decoupling_matrix",
    "decoupled_controls",
    "integrate_dive",
    "integrator_dive",
    "initial_state",
]

# A demand is counted as a saturation only if it exceeds its limit by more than
# rounding: a controller that commands exactly |u^C| = u1_max along the heading
# (the thesis's time-optimal legs do) must not log a saturation every step.
_SATURATION_RTOL = 1e-9

# ceil(duration / dt) with a tolerance: 0.07 / 0.01 = 7.000000000000001 in floating
# point and must give 7 steps, not 8 (the same trap as N: docs/thesis-reading.md, note 8).
_STEP_COUNT_TOL = 1e-9


@dataclass(frozen=True)
class UnicycleParams:
    """Vehicle constants of the unicycle model (eqs. 1.15 and 1.16).

    Parameters
    ----------
    l : float
        Distance (m) from the vehicle's centre to the controlled point, along the
        heading. ``det A(th) = l``, so ``l > 0`` keeps ``A`` invertible.
    u1_max : float
        Bound on the linear speed ``|u1|`` relative to the water (m/s), eq. 1.15.
    u2_max : float
        Bound on the turning rate ``|u2|`` (rad/s), eq. 1.15.
    dt : float
        Largest integration step (s); a dive of duration ``d`` takes
        ``ceil(d / dt)`` equal steps.

    Raises
    ------
    ValueError
        If a field is not a positive finite number; the message names the field.
    """

    l: float
    u1_max: float
    u2_max: float
    dt: float

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"UnicycleParams.{f.name} must be a number, got {value!r}")
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(
                    f"UnicycleParams.{f.name} must be positive and finite, got {value!r}"
                )
            object.__setattr__(self, f.name, float(value))


@dataclass(frozen=True)
class UnicycleState:
    """State of a unicycle: the controlled point and the heading (eq. 1.14).

    Parameters
    ----------
    p : tuple of float
        The controlled point ``[x, y]`` (m), ``l`` ahead of the centre (section
        1.4.2, "Connection to the two-dimensional integrator model"). This is the
        point the fleet's position fixes and waypoints refer to.
    theta : float
        Heading ``x_3`` (rad), counter-clockwise from +x.
    """

    p: tuple[float, float]
    theta: float

    def __post_init__(self) -> None:
        p = tuple(float(c) for c in self.p)
        if len(p) != 2 or not all(math.isfinite(c) for c in p):
            raise ValueError(f"UnicycleState.p must be two finite numbers, got {self.p!r}")
        theta = float(self.theta)
        if not math.isfinite(theta):
            raise ValueError(f"UnicycleState.theta must be finite, got {self.theta!r}")
        object.__setattr__(self, "p", p)
        object.__setattr__(self, "theta", theta)

    def centre(self, *, l: float) -> tuple[float, float]:
        """Centre ``[x_1, x_2]`` of eq. 1.14: ``p - l [cos th, sin th]``."""
        return (
            self.p[0] - l * math.cos(self.theta),
            self.p[1] - l * math.sin(self.theta),
        )


@dataclass(frozen=True)
class DiveStats:
    """What happened to the controls during one dive.

    A step counts as saturated in ``u1`` (``u2``) if the demanded control
    ``A(th)^-1 u^C`` exceeded its bound at any of the step's three quadrature
    nodes (start, midpoint, end); neighbouring steps share a node.

    Parameters
    ----------
    steps : int
        Number of integration steps taken.
    saturated_u1, saturated_u2 : int
        Number of steps in which the linear speed / turning rate was clipped.
    max_abs_u1, max_abs_u2 : float
        Largest applied (clipped) ``|u1|`` and ``|u2|``; never above the bounds.
    """

    steps: int
    saturated_u1: int
    saturated_u2: int
    max_abs_u1: float
    max_abs_u2: float

    @property
    def saturated(self) -> bool:
        """Whether any control was clipped during the dive."""
        return self.saturated_u1 > 0 or self.saturated_u2 > 0

    def to_dict(self) -> dict[str, Any]:
        """Plain ``dict`` of the fields, for logs and messages."""
        return asdict(self)


def decoupling_matrix(theta: float, *, l: float) -> np.ndarray:
    """Decoupling matrix ``A(th)`` of eq. 1.16.

    Parameters
    ----------
    theta : float
        Heading ``x_3`` (rad).
    l : float
        Offset of the controlled point (m); ``det A = l``.

    Returns
    -------
    numpy.ndarray
        ``[[cos th, -l sin th], [sin th, l cos th]]``, shape (2, 2).
    """
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -l * s], [s, l * c]])


def decoupled_controls(u_c: ArrayLike, *, theta: float, l: float) -> np.ndarray:
    """Linear and angular speed that realise a Cartesian velocity, eq. 1.16.

    Solves ``A(th) [u1, u2] = u^C``. With ``l > 0``, ``det A = l`` and the solve
    is well posed; ``A = R(th) diag(1, l)`` so its condition number is
    ``max(l, 1/l)``.

    Parameters
    ----------
    u_c : array_like, shape (2,)
        Desired velocity of the controlled point ``u^C`` (m/s).
    theta : float
        Heading (rad).
    l : float
        Offset of the controlled point (m), positive.

    Returns
    -------
    numpy.ndarray
        ``[u1, u2]``: linear speed (m/s) and turning rate (rad/s), unclipped.

    Raises
    ------
    ValueError
        If ``l`` is not positive and finite or ``u_c`` is not a finite 2-vector.
    """
    if not (math.isfinite(l) and l > 0.0):
        raise ValueError(f"l must be positive and finite (det A(th) = l), got {l!r}")
    u = _as_vector(u_c, name="u_c")
    return np.linalg.solve(decoupling_matrix(theta, l=l), u)


def initial_state(p: ArrayLike, *, heading: float) -> UnicycleState:
    """A unicycle whose controlled point is at *p*, pointing at *heading* (rad)."""
    x, y = _as_vector(p, name="p")
    return UnicycleState(p=(float(x), float(y)), theta=float(heading))


def integrator_dive(
    p: ArrayLike, *, u: ArrayLike, w: ArrayLike, duration: float
) -> np.ndarray:
    """Stop of the integrator model after one dive, eq. 2.5 with constant u and w.

    ``x(t + d) = x(t) + (u + w) d``: the model the onboard software plans with.

    Parameters
    ----------
    p : array_like, shape (2,)
        Position at the start of the dive (m).
    u : array_like, shape (2,)
        Commanded velocity (m/s).
    w : array_like, shape (2,)
        Current, constant over the dive (m/s); ``w d`` is the drift of eq. 2.6.
    duration : float
        Length ``d`` of the dive (s), non-negative.

    Returns
    -------
    numpy.ndarray
        Position at the end of the dive, shape (2,).
    """
    _check_duration(duration)
    return _as_vector(p, name="p") + (
        _as_vector(u, name="u") + _as_vector(w, name="w")
    ) * float(duration)


def integrate_dive(
    state: UnicycleState,
    *,
    u_c: ArrayLike,
    w: ArrayLike,
    duration: float,
    params: UnicycleParams,
) -> tuple[UnicycleState, DiveStats]:
    """Fly one dive on the unicycle model with a constant command, eq. 1.19.

    The command ``u^C`` and the current ``w`` are constant over the dive. The
    dive is split into ``n = ceil(duration / dt)`` equal steps of ``h``.

    The scheme, and why:

    * Heading. With ``u^C`` constant, ``th' = u2 = (|u^C| / l) sin(phi - th)``
      (clipped at ``u2_max``), ``phi`` the direction of ``u^C``: a scalar
      autonomous ODE that does not depend on ``p`` or ``w``. Each half step
      advances it by its exact flow (a ``tan(e/2)`` exponential decay where
      unsaturated, a constant rate ``u2_max`` where saturated). Unlike an
      explicit RK2 step this cannot overshoot or go unstable when
      ``h |u^C| / l`` is large (small ``l``), and it matches the closed form.
    * Position. ``p' = A(th) clip(A(th)^-1 u^C) + w`` depends on the heading
      only, so it is integrated by Simpson's rule on the exact heading at the
      start, middle and end of the step. When nothing saturates,
      ``A A^-1 = I`` and every node gives ``u^C + w``: the stop is the
      integrator model's ``p + (u^C + w) duration`` up to rounding.

    Parameters
    ----------
    state : UnicycleState
        Controlled point and heading at the start of the dive.
    u_c : array_like, shape (2,)
        Commanded Cartesian velocity of the controlled point (m/s).
    w : array_like, shape (2,)
        Current (m/s), constant over the dive.
    duration : float
        Length of the dive (s), non-negative; ``0`` returns *state* unchanged.
    params : UnicycleParams
        Offset, bounds and step.

    Returns
    -------
    state : UnicycleState
        State at the end of the dive; ``theta`` wrapped to ``[-pi, pi]``.
    stats : DiveStats
        Steps taken and saturations counted.

    Raises
    ------
    ValueError
        If *duration* is negative or not finite, or *u_c* or *w* is not a finite
        2-vector.
    """
    _check_duration(duration)
    ux, uy = (float(c) for c in _as_vector(u_c, name="u_c"))
    wx, wy = (float(c) for c in _as_vector(w, name="w"))
    if duration == 0.0:
        return state, DiveStats(0, 0, 0, 0.0, 0.0)

    n = max(1, math.ceil(duration / params.dt - _STEP_COUNT_TOL))
    h = duration / n
    l, u1_max, u2_max = params.l, params.u1_max, params.u2_max
    u1_lim = u1_max * (1.0 + _SATURATION_RTOL)
    u2_lim = u2_max * (1.0 + _SATURATION_RTOL)

    speed = math.hypot(ux, uy)
    k = speed / l  # unsaturated heading rate scale, th' = k sin(phi - th)
    phi = math.atan2(uy, ux)
    theta0 = state.theta
    e = math.remainder(theta0 - phi, 2.0 * math.pi)  # heading error, in [-pi, pi]
    e_start = e

    def node(e_node: float) -> tuple[float, float, float, float, bool, bool]:
        """Velocity of p and applied controls at heading phi + e_node."""
        th = theta0 + (e_node - e_start)
        c, s = math.cos(th), math.sin(th)
        u1d, u2d = _demanded(ux, uy, c, s, l)
        u1 = min(max(u1d, -u1_max), u1_max)
        u2 = min(max(u2d, -u2_max), u2_max)
        vx = c * u1 - l * s * u2 + wx
        vy = s * u1 + l * c * u2 + wy
        return vx, vy, u1, u2, abs(u1d) > u1_lim, abs(u2d) > u2_lim

    px, py = state.p
    sat_u1 = sat_u2 = 0
    v0x, v0y, a1, a2, s1_0, s2_0 = node(e)
    max_u1, max_u2 = abs(a1), abs(a2)
    for _ in range(n):
        e_mid = _heading_flow(e, k=k, u2_max=u2_max, t=0.5 * h)
        e_end = _heading_flow(e_mid, k=k, u2_max=u2_max, t=0.5 * h)
        vmx, vmy, m1, m2, s1_m, s2_m = node(e_mid)
        v1x, v1y, b1, b2, s1_1, s2_1 = node(e_end)
        px += h * (v0x + 4.0 * vmx + v1x) / 6.0
        py += h * (v0y + 4.0 * vmy + v1y) / 6.0
        sat_u1 += s1_0 or s1_m or s1_1
        sat_u2 += s2_0 or s2_m or s2_1
        max_u1 = max(max_u1, abs(m1), abs(b1))
        max_u2 = max(max_u2, abs(m2), abs(b2))
        e, v0x, v0y, s1_0, s2_0 = e_end, v1x, v1y, s1_1, s2_1

    theta = math.remainder(theta0 + (e - e_start), 2.0 * math.pi)
    stats = DiveStats(
        steps=n,
        saturated_u1=int(sat_u1),
        saturated_u2=int(sat_u2),
        max_abs_u1=max_u1,
        max_abs_u2=max_u2,
    )
    return UnicycleState(p=(px, py), theta=theta), stats


def _heading_flow(e: float, *, k: float, u2_max: float, t: float) -> float:
    """Exact flow of the heading error ``e' = -sat(k sin e)`` over time *t*.

    ``e = th - phi`` in ``[-pi, pi]``; ``sat`` clips at ``u2_max`` (eq. 1.15).
    The sign of ``e`` is kept and ``|e|`` only decreases: the heading turns
    towards the commanded direction. ``e = 0`` is stable, ``|e| = pi`` (pointing
    straight away) an unstable equilibrium.

    Unsaturated, ``tan(|e|/2)`` decays as ``exp(-k t)``. If ``u2_max < k`` the
    rate saturates for ``a* < |e| < pi - a*``, ``a* = asin(u2_max / k)``, where
    ``|e|`` falls at the constant rate ``u2_max``.
    """
    a = abs(e)
    if k == 0.0 or a == 0.0 or a >= math.pi:
        return e
    sign = math.copysign(1.0, e)
    if u2_max >= k:
        return sign * _tan_half_decay(a, k * t)
    a_star = math.asin(u2_max / k)
    if a > math.pi - a_star:  # near the unstable equilibrium: slow, unsaturated
        t_out = math.log(math.tan(0.5 * a) / math.tan(0.5 * (math.pi - a_star))) / k
        if t_out >= t:
            return sign * _tan_half_decay(a, k * t)
        a, t = math.pi - a_star, t - t_out
    if a > a_star:  # saturated: turn at the full rate
        t_sat = (a - a_star) / u2_max
        if t_sat >= t:
            return sign * (a - u2_max * t)
        a, t = a_star, t - t_sat
    return sign * _tan_half_decay(a, k * t)


def _demanded(ux: float, uy: float, c: float, s: float, l: float) -> tuple[float, float]:
    """Eq. 1.16 in scalars, ``c = cos th``, ``s = sin th``: what the integrator uses.

    ``A(th) = R(th) diag(1, l)``, so ``A(th)^-1 = diag(1, 1/l) R(th)^T`` exactly;
    no general inverse is formed (and :func:`decoupled_controls` agrees with this,
    a test checks).
    """
    return c * ux + s * uy, (-s * ux + c * uy) / l


def _tan_half_decay(a: float, kt: float) -> float:
    """Solution of ``a' = -k sin a`` after time t: ``tan(a/2) e^{-kt}``."""
    return 2.0 * math.atan(math.tan(0.5 * a) * math.exp(-kt))


def _as_vector(value: ArrayLike, *, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,) or not np.isfinite(arr).all():
        raise ValueError(f"{name} must be a finite 2-vector, got {value!r}")
    return arr


def _check_duration(duration: float) -> None:
    if not (math.isfinite(duration) and duration >= 0.0):
        raise ValueError(f"duration must be non-negative and finite, got {duration!r}")
