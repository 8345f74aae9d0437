"""A vehicle as the world holds it: true position and dive, clock, status, faults, receive filters.

Only the world sees this; its agent sees its own GPS fixes and clock readings.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from auvfleet.protocol.messages import Ack

from .clock import VehicleClock

__all__ = ["Vehicle"]


@dataclass
class Vehicle:
    """One vehicle as the world knows it: its true state, its clock, what its agent asked the radio for."""

    id: int
    role: str
    x: np.ndarray  # true position (while surfaced) or at departure (while diving)
    clock: VehicleClock
    surfaced: bool = True
    departing: bool = False
    status: str = "running"  # running | arrived | lost | stopped | dead
    pid: int | None = None
    dives: int = 0
    fixes: int = 0
    timer_epoch: int = 0
    t_surfaced: float = 0.0
    x_surfaced: np.ndarray | None = None
    dive_t0: float = 0.0
    dive_x0: np.ndarray | None = None
    dive_v: np.ndarray | None = None  # u + w (integrator) for interpolation
    dive_end: float = 0.0
    dive_x1: np.ndarray | None = None
    pending_until: float = 0.0
    theta: float = 0.0  # unicycle heading
    step_seq: int = 0
    outstanding: int | None = None
    outstanding_bytes: bytes | None = None
    acked: Ack | None = None
    stalled: dict[str, Any] | None = None  # surfaced past its schedule while running: t, since, why (world/forgery.py)
    answered: dict[int, bytes] = field(default_factory=dict)  # the last acks applied, by step (world/forgery.py)
    rejected_reported: int = 0
    stops: list[dict[str, Any]] = field(default_factory=list)
    saturations: int = 0
    max_u: float = 0.0
    # faults and physical limits, as the world sees them (see WorldCore.mark_fault, _saturate_dive,
    # _refuse_dive): each a small piece of state of its own, so that it can be journaled
    fault: dict[str, Any] | None = None  # why this agent's process stopped counting (None: it did not)
    restarts: int = 0  # times its process came back and was re-admitted (on_agent_back)
    rejoins: list[dict[str, Any]] = field(default_factory=list)  # each re-admission: t, k, x
    was: str = "running"  # its status when it was counted dead
    timers_void_before: int = 0  # timers queued before this seq belong to a process that is gone
    resync_pending: bool = False  # re-admitted while diving: resynchronised when it surfaces
    version_step: int = 0  # the step whose answer states the agent's protocol version (Start, Resync)
    world_saturated: int = 0  # dives whose |u| the world cut to u_max
    world_saturations: list[dict[str, Any]] = field(default_factory=list)  # the first few: t, requested, applied
    refused_dives: int = 0  # dives the world refused (ending before now, or past the mission)
    last_u_applied: np.ndarray | None = None  # velocity the world applied on the last dive
    last_w: np.ndarray | None = None  # true current of the last dive (known to the world only)
    last_dive_stats: dict[str, Any] | None = None  # unicycle integration of the last dive
    cancelled: dict[str, int] = field(default_factory=dict)  # tag -> timers queued before this seq are off
    # receive filter (Listen): waypoint frames, report frames, report sources (None: any)
    hear_waypoints: bool = True
    hear_reports: bool = True
    report_srcs: frozenset[int] | None = None
    # gathering (Listen.gather): whose report frames to wait for after surfacing
    gather: frozenset[int] = frozenset()
    held: list | None = None  # inputs held at this instant, the fix first (None: not holding)
    gather_wait: set[int] = field(default_factory=set)

    def hears(self, kind: str | None, src: int) -> bool:
        """Does this frame wake the agent (its Listen filter)? Frames of unknown kind always do.

        While its fix is held the agent has not seen it, so the filters that follow its
        mode (waypoints, reports) say nothing yet: only the fixed source filter applies.
        """
        held = self.held is not None
        if kind == "waypoint":
            return self.hear_waypoints or held
        if kind == "report":
            return (self.hear_reports or held) and (self.report_srcs is None or src in self.report_srcs)
        return True

    def position(self, t: float) -> np.ndarray:
        if self.surfaced or self.dive_v is None or self.dive_x0 is None:
            return self.x
        frac_t = min(max(t - self.dive_t0, 0.0), self.dive_end - self.dive_t0)
        if self.dive_x1 is not None and self.dive_end > self.dive_t0:
            return self.dive_x0 + (self.dive_x1 - self.dive_x0) * (frac_t / (self.dive_end - self.dive_t0))
        return self.dive_x0 + self.dive_v * frac_t
