"""The run record (DESIGN.md, "Run record"): built from the world core's state, no I/O.

Fields beyond DESIGN.md's minimum (all additive): per agent ``start``, ``target``,
``rejoined_rounds``, ``clipped_stops``, ``saturations``; per stop ``x_fix``,
``t_local``, ``t_depart``, ``u_requested``, ``clipped``, ``lost``, ``rejoined``,
``alone``, ``neighbors``, ``current`` (the true omega of the dive, known to the
world only); top level ``complete``, ``aborted``, ``mission`` (the plan),
``connectivity`` (edges in range at each surfacing instant), ``estimate.history``
and ``estimate.true``, ``radio`` with every counter, ``rejections`` (why inputs
were refused); ``leadership`` (only with scenario ``[leadership]``): every change
of leader, ``{k, t, agent, leader, reason}`` in true time: the scenario's leader at
k = 0 (reason "scenario"), an agent taking over (leader = agent, "takeover: ..."), or
stepping down for a higher-ranked leader (leader = whom it follows now), or an agent
that was leading found dead (leader None, "dead"). ``radio.dropped_outage`` only
with ``radio.outages``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .core import WorldCore

__all__ = ["build_record", "VOLATILE_KEYS", "comparable"]

#: fields that legitimately differ between two runs of the same scenario and seed
VOLATILE_KEYS = ("wall_s", "startup_s", "mission_s", "world_cpu_s", "transport", "pid", "out_dir", "started_at", "agent_logs", "processes", "fleet", "rejections")


def _dist(a: list[float] | np.ndarray, b: tuple[float, float]) -> float:
    return float(math.hypot(a[0] - b[0], a[1] - b[1]))


def _estimate_errors(mu, sigma, mu_k, sigma_k) -> tuple[float, float]:
    from agents.estimation import estimate_errors

    return estimate_errors(mu=np.asarray(mu), sigma=np.asarray(sigma), mu_k=np.asarray(mu_k), sigma_k=np.asarray(sigma_k))


def build_record(w: "WorldCore") -> dict[str, Any]:
    scn = w.scn
    sch = w.schedule
    agents: dict[str, Any] = {}
    for i in w.ids:
        v = w.vehicles[i]
        target = scn.target(i)
        stops = v.stops
        at_n = next((s for s in stops if s["k"] == sch.n_waypoints), None)
        status = v.status
        if status == "running":
            status = "incomplete"
        elif status == "stopped":
            status = "lost" if any(s["lost"] for s in stops) else "incomplete"
        lost_rounds = [s["k"] for s in stops if s["lost"]]
        agents[str(i)] = {
            "role": v.role,
            "pid": v.pid,
            "status": status,
            "lost_rounds": lost_rounds,
            "rejoined_rounds": [s["k"] for s in stops if s["rejoined"]],
            "error_at_tN": _dist(at_n["x"], target) if at_n else None,
            "final_error": _dist(stops[-1]["x"], target) if stops else None,
            "max_u": max((math.hypot(*s["u"]) for s in stops if s["u"] is not None), default=0.0),
            "clipped_stops": [s["k"] for s in stops if s["clipped"]],
            "saturations": v.saturations,
            "start": list(scn.start(i)),
            "target": list(target),
            "stops": stops,
        }
    mu_true, sigma_true = scn.current.known_moments()
    history = []
    for k in sorted(w.estimates):
        e = dict(w.estimates[k])
        e["e_mu"], e["e_sigma"] = _estimate_errors(mu_true, sigma_true, e["mu"], e["sigma"])
        history.append(e)
    last = history[-1] if history else None
    estimate = {
        "mu": last["mu"] if last else None,
        "sigma": last["sigma"] if last else None,
        "n_reports": last["n"] if last else 0,
        "e_mu": last["e_mu"] if last else None,
        "e_sigma": last["e_sigma"] if last else None,
        "true": {"mu": list(mu_true), "sigma": [list(r) for r in sigma_true], "model": scn.current.model},
        "history": history,
    }
    radio = w.relay.counters.to_dict(outages=bool(scn.radio.outages))
    rejected = w.rejected_world + sum(v.rejected_reported for v in w.vehicles.values())
    m = scn.mission
    out = {
        "scenario": scn.name,
        "seed": w.seed,
        "strategy": w.strategy,
        "dissemination": w.dissemination,
        "transport": w.transport,
        "wall_s": None,
        "complete": w.aborted is None and w.done,
        "aborted": w.aborted,
        "schedule": sch.to_dict(),
        "mission": {
            "t0": m.t0, "t_target": m.t_target, "epsilon": m.epsilon, "gamma": m.gamma, "u_max": m.u_max,
            "leader": scn.leader_id, "radio_range": None if math.isinf(scn.radio.range) else scn.radio.range,
            "vehicle": scn.vehicle.model, "t_end": w.t,
            # the world's work: steps sent to agents (each one ack round trip) and the
            # batches (causal waves) they went out in
            "steps": w.steps_sent, "batches": w.batches,
        },
        "agents": agents,
        "estimate": estimate,
        "radio": radio,
        "connectivity": w.connectivity,
        "rejected_inputs": rejected,
        "rejections": w.rejections[:100],
    }
    if scn.leadership is not None:
        out["leadership"] = list(w.leadership)
    return out


def comparable(record: dict[str, Any]) -> dict[str, Any]:
    """A copy of the record without the fields that legitimately differ run to run."""

    def strip(obj: Any) -> Any:
        if isinstance(obj, dict):
            return {k: strip(v) for k, v in obj.items() if k not in VOLATILE_KEYS}
        if isinstance(obj, list):
            return [strip(v) for v in obj]
        return obj

    return strip(record)
