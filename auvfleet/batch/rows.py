"""A batch run reduced to sweep.csv's per-mission metrics, as auvfleet.sweep.rows.mission_row reduces a record.

Same definitions, same float operations (``math.hypot`` for errors and speeds, the
agents in id order for the mean), so a row is the same whichever engine ran it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from auvfleet.mission.schedule import waypoint_schedule

from .engine import _ARRIVED, _LOST, BatchRun

__all__ = ["mission_metrics"]


def mission_metrics(run: BatchRun) -> list[dict[str, Any]]:
    """One dict per seed of ``run`` (irregular ones too: the caller replaces them)."""
    scn = run.scenario
    m_ = scn.mission
    n_wp = waypoint_schedule(t0=m_.t0, t_target=m_.t_target, epsilon=m_.epsilon, gamma=m_.gamma).n_waypoints
    S, M = run.status.shape
    K = len(run.stops)
    has = np.stack([r["has"] for r in run.stops], axis=2)  # (S, M, K)
    lost_any = np.stack([r["lost"] & r["has"] for r in run.stops], axis=2).any(axis=2) | (run.status == _LOST)
    xs = np.stack([r["x"] for r in run.stops], axis=2)  # (S, M, K, 2)
    us = np.stack([r["u"] for r in run.stops], axis=2)
    lost_rounds = np.stack([r["lost"] & r["has"] for r in run.stops], axis=2).sum(axis=2)  # (S, M)
    last = np.where(has.any(axis=2), K - 1 - np.argmax(has[:, :, ::-1], axis=2), -1)
    speed = np.hypot(us[..., 0], us[..., 1])
    speed_ok = has.copy()
    speed_ok[:, :, 0] = False
    speed = np.where(speed_ok, speed, -1.0)
    top = speed.max(axis=2)
    targets = [scn.target(i) for i in run.ids]
    out = []
    for s in range(S):
        finals, at_n, max_u = [], [], []
        lost_ids = []
        missed = 0
        for m in range(M):
            if lost_any[s, m]:
                lost_ids.append(run.ids[m])
            tgt = targets[m]
            k_last = int(last[s, m])
            fe = None
            if k_last >= 0:
                x = xs[s, m, k_last]
                fe = math.hypot(float(x[0]) - tgt[0], float(x[1]) - tgt[1])
                finals.append(fe)
            if n_wp < K and has[s, m, n_wp]:
                x = xs[s, m, n_wp]
                at_n.append(math.hypot(float(x[0]) - tgt[0], float(x[1]) - tgt[1]))
            if run.status[s, m] == _ARRIVED and not (fe is not None and fe <= m_.epsilon):
                missed += 1
            # max |u| over the stops by math.hypot (np.hypot only picks the candidates)
            best = 0.0
            if top[s, m] >= 0:
                for k in np.flatnonzero(speed[s, m] >= top[s, m] * (1 - 1e-12)).tolist():
                    best = max(best, math.hypot(float(us[s, m, k, 0]), float(us[s, m, k, 1])))
            max_u.append(best)
        out.append({
            "n_agents": M,
            "lost_agents": len(lost_ids),
            "lost_ids": ";".join(str(i) for i in lost_ids),
            "dead_agents": 0,
            "missed_agents": missed,
            "any_lost": int(bool(lost_ids)),
            "lost_rounds": int(lost_rounds[s].sum()),
            "max_final_error": max(finals) if finals else None,
            "mean_final_error": sum(finals) / len(finals) if finals else None,
            "max_error_at_tN": max(at_n) if at_n else None,
            "max_u": max(max_u, default=None),
        })
    return out
