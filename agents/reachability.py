"""Reachability conditions 1-3 (eqs. 2.11, 2.32, 2.39) for a planned mission."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from auvfleet.mission.schedule import Schedule

__all__ = ["harmonic", "ReachabilityReport", "reachability", "Unreachable"]


class Unreachable(ValueError):
    """The target cannot be reached within t_target under u_max (condition 1 fails)."""


def harmonic(k: int) -> float:
    """H_k = sum_{i=1}^k 1/i (eq. 2.33); H_0 = 0."""
    return math.fsum(1.0 / i for i in range(1, k + 1))


@dataclass(frozen=True)
class ReachabilityReport:
    distance: float
    u_required: float  # condition 1: ||x_target - x0|| / (t_target - t0)
    u_main: float  # ||x_target - x0|| / (t_N - t0)
    h1_bound: float  # u_main + gamma * H_{N-1}
    h2_bound: float  # u_main + gamma
    u_max: float
    condition1: bool
    condition2: bool
    condition3: bool
    harmonic_n_minus_1: float

    def holds(self, strategy: str) -> bool:
        return self.condition2 if strategy == "h1" else self.condition3

    def to_dict(self) -> dict[str, float | bool]:
        return asdict(self)


def reachability(
    *, x_0: tuple[float, float], x_target: tuple[float, float], schedule: Schedule, gamma: float, u_max: float
) -> ReachabilityReport:
    """Evaluate conditions 1 (eq. 2.11), 2 (h1, eq. 2.32) and 3 (h2, eq. 2.39).

    Conditions 2 and 3 are sufficient, not necessary: they assume every drift is the
    worst case delta* opposite to the motion.
    """
    d = math.hypot(x_target[0] - x_0[0], x_target[1] - x_0[1])
    u_req = d / (schedule.t_target - schedule.t0)
    u_main = d / (schedule.t_n - schedule.t0)
    hn = harmonic(schedule.n_waypoints - 1)
    h1 = u_main + gamma * hn
    h2 = u_main + gamma
    return ReachabilityReport(
        distance=d,
        u_required=u_req,
        u_main=u_main,
        h1_bound=h1,
        h2_bound=h2,
        u_max=u_max,
        condition1=u_req <= u_max,
        condition2=h1 <= u_max,
        condition3=h2 <= u_max,
        harmonic_n_minus_1=hn,
    )
