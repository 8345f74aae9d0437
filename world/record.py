"""The run record (docs/guide.md, "Run record"): built from the world core's state, no I/O.

Fields beyond the record's first version (all additive): per agent ``start``, ``target``,
``rejoined_rounds``, ``clipped_stops``, ``saturations``; per stop ``x_fix``,
``t_local``, ``t_depart``, ``u_requested``, ``clipped``, ``lost``, ``rejoined``,
``alone``, ``neighbors``, ``current`` (the true omega of the dive, known to the
world only); top level ``complete``, ``aborted``, ``mission`` (the plan),
``connectivity`` (edges in range at each surfacing instant), ``estimate.history``
and ``estimate.true``, ``radio`` with every counter, ``rejections`` (why inputs
were refused). A record rebuilt from a journal that stops before the run's end
(world/journal.py, the world died) is ``aborted``.

Outcome and faults (additive; issue 12):

* ``outcome``: ``complete`` (the mission ran to its end and no agent process died,
  froze or restarted), ``degraded`` (it ran to its end, but some agent has a
  ``fault`` or ``restarts`` > 0), ``aborted`` (it did not run to its end: ``aborted``
  says why). :func:`outcome_of` decides it from the record alone, so whoever adds
  facts (the launcher merging process facts) re-applies it (:func:`apply_outcome`).
  ``complete`` stays, a boolean equal to ``outcome == "complete"``. Agents lost for
  rounds but alive are the science, not a fault: they keep ``complete``.
* per agent ``fault``: null, or ``{"kind", "t", "signal", "returncode", "why"}``:
  ``vanished`` (the world saw its liveliness token go at virtual time ``t``),
  ``timeout`` (the world waited for its answer in vain), ``protocol`` (the world refused
  it: its answer to step 0 stated another protocol version, or none; ``why`` names both,
  docs/protocol.md), and, where a launcher knew
  the process, ``killed`` (by ``signal``), ``exited`` (with ``returncode``) or
  ``lease`` (alive but silent past its Zenoh lease: frozen, e.g. SIGSTOP); and, in plain
  mode, for what a forgery did (world/forgery.py, issue 24): ``diverged`` (a second,
  different ack for a step already applied, or a forged step it would take: the agent's
  state and the world's may disagree) and ``stalled`` (alive, surfaced longer than its
  schedule allows; per agent ``stalled`` ``{t, since, why}`` too, present only then);
  ``noticed_at`` (wall clock, volatile) when the world shell noticed.
* per agent ``restarts`` (how many times its process came back after it was counted
  dead and was re-admitted), ``rejoins`` (each re-admission: true time ``t``, the
  fleet's round ``k`` it resumed at, the fix ``x``; its stop ``k`` there says
  ``resync``), ``reached`` (final_error
  <= epsilon), ``world_saturated`` (dives whose |u| the world cut to u_max),
  ``world_saturations`` (the first 100 of them: t, u_requested, u_applied),
  ``refused_dives`` (dives ending before now or past the run's end, not flown);
  per stop ``u_applied`` (the velocity the world applied to the dive from it).
* ``status``: ``arrived`` (flew its schedule to the end and ended within eps of its
  target), ``missed`` (flew it to the end, farther than eps), ``lost`` (ended
  navigating alone; an agent alone only for the last leg, whose waypoint it knows, is
  ``arrived`` or ``missed`` with that round in ``lost_rounds``), ``dead`` (its process
  went, or it was refused), ``incomplete`` (did not finish).
* ``forced``: the refusals (auvfleet.plan.refusals, e.g. an unreachable target) the
  user overrode with ``--force``; empty normally.
* ``world_freezes``: each time the world's own process was stopped for over 0.5 s
  (world/freeze.py: SIGSTOP, a debugger, a paused machine), ``{t, at, for_s}``; empty
  normally, always in process (volatile: ``comparable`` strips it).
* ``world_link_outages``: each time a world that is a client of its fleet's router lost
  its own link to it while the mission ran, ``{t, at, for_s}`` (world/shell.py: the
  agents' tokens that went with it were held, not counted dead); empty normally (volatile).
* ``leadership`` (only with scenario ``[leadership]``): every change
of leader, ``{k, t, agent, leader, reason}`` in true time: the scenario's leader at
k = 0 (reason "scenario"), an agent taking over (leader = agent, "takeover: ..."), or
stepping down for a higher-ranked leader (leader = whom it follows now), or an agent
that was leading found dead (leader None, "dead"). ``radio.dropped_outage`` only
with ``radio.outages``; ``radio.dropped_fading`` only with a fading ``radio.model``.

Current fields and frames (additive; issue 25, docs/ocean.md): ``current_field`` (only
with ``current.model = "field"``): ``source``, ``file``, ``variables``, ``depth_range``,
``geographic``, ``outside``, ``dt``, ``epoch`` (the file's first time), ``start_s`` (the
mission's start in field seconds), ``launch_s`` (the seed's launch in the window),
``residual``, ``extent`` (of the region read) and ``counts`` (``samples``, ``outside``,
``missing``); ``estimate.true`` is then the sample moments of the dives' mean currents.
``frame`` (only with ``[frame]``): ``origin`` and ``projection`` (a PROJ string), and
each stop's ``latlon``.

Security (additive, volatile; issue 13): ``security`` ``{"scheme", "credentials_s"}``,
written by the launcher: ``none``, ``tls`` or ``usrpwd`` (auvfleet run --secure), and
how long making the run's credentials took. A secure and a plain run of one scenario
and seed have the same :func:`comparable` record.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from auvfleet.mission.estimation import estimate_errors

if TYPE_CHECKING:  # pragma: no cover
    from .core import WorldCore

__all__ = ["build_record", "VOLATILE_KEYS", "comparable", "OUTCOMES", "EXIT_CODES", "EXIT_REFUSED", "outcome_of",
           "apply_outcome", "exit_code"]

#: fields that legitimately differ between two runs of the same scenario and seed
VOLATILE_KEYS = ("wall_s", "startup_s", "mission_s", "world_cpu_s", "transport", "pid", "out_dir", "started_at", "agent_logs", "processes", "fleet", "rejections", "noticed_at",
                 "security", "world_freezes", "world_link_outages")

OUTCOMES = ("complete", "degraded", "aborted")
#: exit code of ``auvfleet run`` and ``auvfleet world`` for each outcome (README table)
EXIT_CODES = {"complete": 0, "degraded": 3, "aborted": 4}
#: exit code for input refused before anything runs (invalid scenario, unreachable target)
EXIT_REFUSED = 2


def outcome_of(record: dict[str, Any]) -> str:
    """``aborted`` if the run did not reach its end, ``degraded`` if an agent has a fault or
    was restarted, else ``complete`` (pure: the record's own fields only)."""
    if record.get("aborted"):
        return "aborted"
    for a in record.get("agents", {}).values():
        if a.get("fault") is not None or (a.get("restarts") or 0) > 0 or a.get("stalled"):
            return "degraded"
    return "complete"


def apply_outcome(record: dict[str, Any]) -> dict[str, Any]:
    """Set ``outcome`` and ``complete`` (== outcome is complete) from the record; returns it."""
    record["outcome"] = outcome_of(record)
    record["complete"] = record["outcome"] == "complete"
    return record


def exit_code(outcome: str) -> int:
    """The process exit code for an outcome (EXIT_CODES)."""
    return EXIT_CODES[outcome]


def _dist(a: list[float] | np.ndarray, b: tuple[float, float]) -> float:
    return float(math.hypot(a[0] - b[0], a[1] - b[1]))


def _estimate_errors(mu, sigma, mu_k, sigma_k) -> tuple[float, float]:
    return estimate_errors(mu=np.asarray(mu), sigma=np.asarray(sigma), mu_k=np.asarray(mu_k), sigma_k=np.asarray(sigma_k))


def build_record(w: "WorldCore") -> dict[str, Any]:
    scn = w.scn
    sch = w.schedule
    agents: dict[str, Any] = {}
    eps = scn.mission.epsilon
    for i in w.ids:
        v = w.vehicles[i]
        target = scn.target(i)
        stops = v.stops
        at_n = next((s for s in stops if s["k"] == sch.n_waypoints), None)
        final_error = _dist(stops[-1]["x"], target) if stops else None
        reached = final_error is not None and final_error <= eps
        status = v.status
        if status == "running":
            status = "incomplete"
        elif status == "stopped":
            status = "lost" if any(s["lost"] for s in stops) else "incomplete"
        elif status == "arrived" and not reached:
            status = "missed"  # flew its schedule to the end, but ended farther than eps from its target
        lost_rounds = [s["k"] for s in stops if s["lost"]]
        agents[str(i)] = {
            "role": v.role,
            "pid": v.pid,
            "status": status,
            "lost_rounds": lost_rounds,
            "rejoined_rounds": [s["k"] for s in stops if s["rejoined"]],
            "error_at_tN": _dist(at_n["x"], target) if at_n else None,
            "final_error": final_error,
            "reached": reached,
            "max_u": max((math.hypot(*s["u"]) for s in stops if s["u"] is not None), default=0.0),
            "clipped_stops": [s["k"] for s in stops if s["clipped"]],
            "saturations": v.saturations,
            "world_saturated": v.world_saturated,
            "world_saturations": v.world_saturations,
            "refused_dives": v.refused_dives,
            "fault": dict(v.fault) if v.fault is not None else None,
            "restarts": v.restarts,
            "rejoins": list(v.rejoins),
            "start": list(scn.start(i)),
            "target": list(target),
            "stops": stops,
            **({"stalled": dict(v.stalled)} if v.stalled is not None else {}),  # (only then: world/forgery.py)
        }
    mu_true, sigma_true = scn.current.known_moments()
    field = _field_summary(w)
    if field is not None:  # a field has no moments of its own: those of the dives' mean currents
        mu_true, sigma_true = _dive_moments(agents)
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
    radio = w.relay.counters.to_dict(outages=bool(scn.radio.outages), fading=scn.radio.model != "disc")
    rejected = w.rejected_world + sum(v.rejected_reported for v in w.vehicles.values())
    m = scn.mission
    aborted = w.aborted if w.done or w.aborted else "the run had not finished when its record was taken"
    record = {
        "scenario": scn.name,
        "seed": w.seed,
        "strategy": w.strategy,
        "dissemination": w.dissemination,
        "transport": w.transport,
        "wall_s": None,
        "outcome": None,  # set below: outcome_of
        "complete": None,
        "aborted": aborted,
        "forced": list(w.forced),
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
        "rejections": {
            # every input refused by the world, by key (below auv/<fleet>/) and reason
            "by_key": {k: dict(sorted(r.items())) for k, r in sorted(w.rejected_by.items())},
            # refusals the agents counted themselves (a forged step on agent/N/step is
            # refused by agent N; the world sees it on the fleet's keys too)
            "by_agent": {str(i): v.rejected_reported for i, v in w.vehicles.items() if v.rejected_reported},
            "first": w.rejections[:100],
        },
        # the world process's own freezes (Zenoh runs; world/freeze.py): t, at (wall clock), for_s
        "world_freezes": list(w.freezes),
        # the world's own link to its router down (a client world; world/shell.py): t, at, for_s
        "world_link_outages": list(w.link_outages),
    }
    if scn.leadership is not None:
        record["leadership"] = list(w.leadership)
    if field is not None:
        record["current_field"] = field
    if scn.frame is not None:
        _add_latlon(record, scn)
    return apply_outcome(record)


def _field_summary(w: "WorldCore") -> dict[str, Any] | None:
    """The record's ``current_field`` (world/ocean.py): source, launch, counts; or the journal's (replay)."""
    ocean = getattr(w, "_ocean", None)
    if ocean is not None:
        return ocean.summary()
    return getattr(w, "field_summary", None)


def _dive_moments(agents: dict[str, Any]) -> tuple[tuple[float, float], tuple[tuple[float, float], ...]]:
    """Sample mean and covariance of every dive's mean current (the stops' ``current``) under a field."""
    w = np.array([s["current"] for a in agents.values() for s in a["stops"] if s.get("current") is not None], float)
    if len(w) == 0:
        return (0.0, 0.0), ((0.0, 0.0), (0.0, 0.0))
    mu = w.mean(axis=0)
    cov = np.cov(w.T, bias=True) if len(w) > 1 else np.zeros((2, 2))
    return (float(mu[0]), float(mu[1])), ((float(cov[0, 0]), float(cov[0, 1])), (float(cov[1, 0]), float(cov[1, 1])))


def _add_latlon(record: dict[str, Any], scn: Any) -> None:
    """With a [frame]: the frame in the record, and lat/lon beside each stop's metres (additive)."""
    frame = scn.frame
    record["frame"] = {"origin": {"lat": frame.origin.lat, "lon": frame.origin.lon}, "projection": frame.proj4()}
    for a in record["agents"].values():
        for s in a["stops"]:
            lat, lon = frame.to_latlon(*s["x"])
            s["latlon"] = [lat, lon]


def comparable(record: dict[str, Any]) -> dict[str, Any]:
    """A copy of the record without the fields that legitimately differ run to run."""

    def strip(obj: Any) -> Any:
        if isinstance(obj, dict):
            return {k: strip(v) for k, v in obj.items() if k not in VOLATILE_KEYS}
        if isinstance(obj, list):
            return [strip(v) for v in obj]
        return obj

    return strip(record)
