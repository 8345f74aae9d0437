"""What the world records as the run goes: stops, estimates, leadership changes and the radio's
connectivity at each surfacing (journaled, world/journal.py; the record, world/record.py).
A part of :class:`world.core.WorldCore` (it holds the state; this is what it writes down).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .vehicle import Vehicle

__all__ = ["Facts"]


class Facts:
    """WorldCore's facts of the run: stop records, estimates, leadership, connectivity."""

    def _record_stop(self, v: Vehicle, a: Any) -> None:
        x_true = v.x_surfaced if v.x_surfaced is not None else v.x
        rec: dict[str, Any] = {
            "k": a.k,
            "t": float(v.t_surfaced),
            "x": [float(x_true[0]), float(x_true[1])],
            "waypoint": list(a.waypoint) if a.waypoint is not None else None,
            "drift": list(a.drift) if a.drift is not None else None,
            "u": list(a.u) if a.u is not None else None,
            "u_requested": list(a.u_requested) if a.u_requested is not None else None,
            "clipped": a.clipped,
            "lost": a.lost,
            "rejoined": a.rejoined,
            "alone": a.alone,
            "x_fix": list(a.x),
            "t_local": a.t,
            "t_depart": None,
            # the velocity the world applied on the dive that ended here (as "u" and "current")
            "u_applied": [float(v.last_u_applied[0]), float(v.last_u_applied[1])]
            if v.last_u_applied is not None and a.k > 0 else None,
            "neighbors": self._neighbors(v.id),
        }
        if a.resync:  # no dive of its own ended here: it was (re-)admitted at this stop
            rec["resync"] = True
            rec["u_applied"] = None
        elif v.last_w is not None and a.k > 0:
            rec["current"] = [float(v.last_w[0]), float(v.last_w[1])]
        if v.last_dive_stats is not None and a.k > 0 and not a.resync:
            rec["unicycle"] = v.last_dive_stats
        v.stops.append(rec)
        self._journal("stop", agent=v.id, stop=dict(rec))  # a copy: t_depart comes as its own fact

    def _record_estimate(self, v: Vehicle, a: Any) -> None:
        self.estimates[a.k] = estimate = {
            "k": a.k,
            "t": float(v.t_surfaced),
            "n": a.n,
            "mu": list(a.mu),
            "sigma": [list(r) for r in a.sigma],
            "gamma": a.gamma,
            "replanned": a.replanned,
            "agent": v.id,
        }
        self._journal("estimate", estimate=estimate)

    def _record_lead(self, v: Vehicle, a: Any) -> None:
        """Agent v took over (a.leader is itself) or stepped down for a.leader (issue 12)."""
        if a.leader == v.id:
            self._leading.add(v.id)
        else:
            self._leading.discard(v.id)
        self._lead_change({"k": a.k, "t": float(self.t), "agent": v.id, "leader": a.leader, "reason": a.reason})

    def _lead_change(self, change: dict[str, Any]) -> None:
        """A change of leader for the record's ``leadership`` (journaled)."""
        self.leadership.append(change)
        self._journal("leadership", change=change)

    def _up_positions(self) -> tuple[list[int], np.ndarray]:
        """Surfaced, live vehicles and their positions (for links in range), cached per change."""
        if self._up_cache is None:
            up = [i for i in self.ids if self.vehicles[i].surfaced and self.vehicles[i].status != "dead"]
            self._up_cache = (up, np.asarray([self.vehicles[i].x for i in up], dtype=float).reshape(-1, 2))
        return self._up_cache

    def _neighbors(self, i: int) -> list[int]:
        """Agents surfaced and in range of agent i now (vectorised: O(M) per stop record)."""
        up, pos = self._up_positions()
        xi = self.vehicles[i].x
        d = np.hypot(pos[:, 0] - xi[0], pos[:, 1] - xi[1])
        return [up[n] for n in np.flatnonzero(d <= self.scn.radio.range).tolist() if up[n] != i]

    def _snapshot_connectivity(self) -> None:
        if len(self.ids) < 2:
            return
        up, pos = self._up_positions()
        diff = pos[:, None, :] - pos[None, :, :]
        near = np.hypot(diff[..., 0], diff[..., 1]) <= self.scn.radio.range
        a_idx, b_idx = np.nonzero(near)  # row by row, as np.triu(near, k=1) would give them: keep a < b
        edges = [[up[a], up[b]] for a, b in zip(a_idx.tolist(), b_idx.tolist()) if a < b]
        t = self.t
        snapshot = {
            "t": float(t),
            "surfaced": up,
            "edges": edges,
            "positions": {str(i): self.vehicles[i].position(t).tolist() for i in self.ids},
        }
        self.connectivity.append(snapshot)
        self._journal("connectivity", snapshot=snapshot)
