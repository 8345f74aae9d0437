"""The waypoint schedule: t_eps = eps / gamma, N stops, final approach t_f (eqs. 2.19-2.23)."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Schedule", "waypoint_schedule", "ScheduleError"]

#: relative tolerance on the floor of eq. 2.21 (docs/thesis-reading.md, note 8: 100 / (10/1.5) = 14.999999999999998)
FLOOR_RTOL = 1e-9


class ScheduleError(ValueError):
    """No usable schedule (e.g. t_eps longer than the whole mission)."""


@dataclass(frozen=True)
class Schedule:
    """Stopping times t_i = t0 + i * t_eps (eq. 2.23), i = 0..N, then t_target = t_N + t_f."""

    t0: float
    t_target: float
    t_eps: float
    n_waypoints: int
    t_f: float

    @property
    def t_n(self) -> float:
        """t_N, the end of the main approach."""
        return self.t0 + self.n_waypoints * self.t_eps

    def time(self, i: int) -> float:
        """t_i (eq. 2.23); i = N + 1 is the final approach's arrival t_target when t_f > 0."""
        if i <= self.n_waypoints:
            return self.t0 + i * self.t_eps
        if i == self.n_waypoints + 1 and self.t_f > 0:
            return self.t_target
        raise IndexError(f"stop {i} is past the end of the schedule (N = {self.n_waypoints}, t_f = {self.t_f})")

    @property
    def last_stop(self) -> int:
        """Index of the final stop: N, or N + 1 when there is a final approach."""
        return self.n_waypoints + (1 if self.t_f > 0 else 0)

    def to_dict(self) -> dict[str, float | int]:
        return {"t_eps": self.t_eps, "n_waypoints": self.n_waypoints, "t_f": self.t_f}


def waypoint_schedule(*, t0: float, t_target: float, epsilon: float, gamma: float) -> Schedule:
    """Compute the schedule of eqs. 2.19-2.22.

    t_eps = eps / gamma (2.19), N = floor((t_target - t0) / t_eps) (2.21) taken with a
    relative tolerance so that 100 / (20/3) gives 15, and t_f = (t_target - t0) mod
    t_eps (2.22), snapped to 0 when within that tolerance.
    """
    if not (epsilon > 0 and gamma > 0):
        raise ScheduleError(f"epsilon ({epsilon}) and gamma ({gamma}) must be positive")
    horizon = t_target - t0
    if not horizon > 0:
        raise ScheduleError(f"t_target ({t_target}) must be after t0 ({t0})")
    t_eps = epsilon / gamma
    ratio = horizon / t_eps
    n = int(math.floor(ratio * (1 + FLOOR_RTOL)))
    t_f = horizon - n * t_eps
    if abs(t_f) <= FLOOR_RTOL * horizon:
        t_f = 0.0
    if n < 1:
        raise ScheduleError(
            f"t_eps = eps/gamma = {t_eps:g} s is longer than the mission ({horizon:g} s): no waypoint"
        )
    return Schedule(t0=t0, t_target=t_target, t_eps=t_eps, n_waypoints=n, t_f=max(t_f, 0.0))
