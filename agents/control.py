"""Control laws h1 (eq. 2.27) and h2 (eq. 2.34), the final approach (theorem 3), u_max.

Every law is written as the waypoint it aims for, W_{k+1}; the dive's control is
then u = (W_{k+1} - x_k) / (t_{k+1} - t_now) (docs/thesis-reading.md, note 11), which equals the
thesis's u_{k,k+1} when the vehicle departs at t_k.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "ControlError",
    "h1_waypoint",
    "h2_waypoint",
    "final_approach_waypoint",
    "velocity_to",
    "saturate",
]


class ControlError(ValueError):
    """A control law asked for something impossible (no time left, non-finite input)."""


_FLOAT64 = np.dtype(float)


def _vec(x: ArrayLike, name: str) -> np.ndarray:
    """x as a finite float 2-vector (an array that is one already is taken as it is: nothing is copied)."""
    v = x if type(x) is np.ndarray and x.shape == (2,) and x.dtype == _FLOAT64 else np.asarray(x, dtype=float).reshape(2)
    x0, x1 = v.tolist()
    if not (math.isfinite(x0) and math.isfinite(x1)):
        raise ControlError(f"{name} must be finite, got {v.tolist()}")
    return v


def h1_waypoint(*, x_k: ArrayLike, t_k: float, t_next: float, x_target: ArrayLike, t_n: float) -> np.ndarray:
    """h1 (eq. 2.27): u = (x_target - x_k) / (t_N - t_k); W_{k+1} = x_k + u (t_{k+1} - t_k).

    Theorem 1: with no clipping x(t_N) = x_target + delta_N (eq. 2.28).
    """
    if not t_n > t_k:
        raise ControlError(f"h1 needs t_N ({t_n}) after t_k ({t_k})")
    x = _vec(x_k, "x_k")
    u = (_vec(x_target, "x_target") - x) / (t_n - t_k)
    return x + u * (t_next - t_k)


def h2_waypoint(
    *, x_k: ArrayLike, drift_k: ArrayLike, x_0: ArrayLike, x_target: ArrayLike, t_0: float, t_n: float, t_eps: float
) -> np.ndarray:
    """h2 (eq. 2.34, docs/thesis-reading.md note 3): u = (x_target - x_0)/(t_N - t_0) - delta_k / t_eps.

    W_{k+1} = x_k + u t_eps = W_k + (x_target - x_0) t_eps / (t_N - t_0): the waypoints
    lie on the ideal line (eq. 2.37). Theorem 2: x(t_N) = x_target + delta_N (eq. 2.35).
    """
    if not t_n > t_0:
        raise ControlError(f"h2 needs t_N ({t_n}) after t_0 ({t_0})")
    v_star = (_vec(x_target, "x_target") - _vec(x_0, "x_0")) / (t_n - t_0)
    return _vec(x_k, "x_k") + v_star * t_eps - _vec(drift_k, "drift_k")


def final_approach_waypoint(*, x_target: ArrayLike) -> np.ndarray:
    """Theorem 3 (eq. 2.44): W_f = x_N + u_f t_f = x_target with u_f = -delta_N / t_f (docs/thesis-reading.md, note 2)."""
    return _vec(x_target, "x_target")


def velocity_to(*, waypoint: ArrayLike, x: ArrayLike, t_now: float, t_arrival: float) -> np.ndarray:
    """u = (W - x) / (t_arrival - t_now): the constant control that reaches W at t_arrival."""
    dt = t_arrival - t_now
    if not dt > 0:
        raise ControlError(f"arrival time {t_arrival} is not after now ({t_now})")
    return (_vec(waypoint, "waypoint") - _vec(x, "x")) / dt


def saturate(u: ArrayLike, *, u_max: float) -> tuple[np.ndarray, bool]:
    """Clip u to the admissible set ||u|| <= u_max (eq. 2.9), keeping its direction.

    Returns (u_applied, clipped).
    """
    v = _vec(u, "u")
    norm = float(math.hypot(v[0], v[1]))
    if norm <= u_max:
        return v, False
    return v * (u_max / norm), True
