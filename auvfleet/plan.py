"""``auvfleet plan``: everything that can be said about a scenario without simulating it.

Schedule (eqs. 2.19-2.22), reachability conditions 1-3 (eqs. 2.11, 2.32, 2.39),
the formation graph at range r with its Laplacian and connected components
(section 3.1), the collision and range bounds on eps (eqs. 3.18, 3.19), and the
candidate disturbance bounds gamma^k with their probabilities (section 4.2.4).
Pure: returns a dict; the CLI prints it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from auvfleet.agents.reachability import reachability
from auvfleet.mission.schedule import waypoint_schedule
from auvfleet.protocol.scenario import Scenario

__all__ = ["plan_scenario", "refusals"]


def _unreachable(reach: Any, u_max: float) -> list[str]:
    if reach.condition1:
        return []
    return [f"target unreachable: condition 1 (eq. 2.11) needs {reach.u_required:.4g} m/s > u_max = {u_max:g}"]


def refusals(scenario: Scenario) -> list[str]:
    """Why this mission must not be flown (empty: it may): the errors of ``auvfleet plan``
    that the scenario's validation does not already catch, today condition 1 (eq. 2.11).

    ``run``, ``world`` and ``sweep`` refuse such a scenario (exit 2) unless ``--force``.
    Cheap (no formation analysis, no scipy): it runs before every mission.
    """
    m = scenario.mission
    sch = waypoint_schedule(t0=m.t0, t_target=m.t_target, epsilon=m.epsilon, gamma=m.gamma)
    return _unreachable(reachability(x_0=m.start, x_target=m.target, schedule=sch, gamma=m.gamma, u_max=m.u_max),
                        m.u_max)


def plan_scenario(scenario: Scenario, *, strategy: str | None = None) -> dict[str, Any]:
    m = scenario.mission
    strategy = strategy or scenario.strategy
    sch = waypoint_schedule(t0=m.t0, t_target=m.t_target, epsilon=m.epsilon, gamma=m.gamma)
    reach = reachability(x_0=m.start, x_target=m.target, schedule=sch, gamma=m.gamma, u_max=m.u_max)
    warnings: list[str] = []
    errors: list[str] = _unreachable(reach, m.u_max)
    if not reach.holds(strategy):
        which = "2 (h1, eq. 2.32)" if strategy == "h1" else "3 (h2, eq. 2.39)"
        bound = reach.h1_bound if strategy == "h1" else reach.h2_bound
        warnings.append(
            f"condition {which} does not hold: worst case needs {bound:.4g} m/s > u_max = {m.u_max:g}; "
            "controls may be clipped"
        )
    out: dict[str, Any] = {
        "scenario": scenario.name,
        "strategy": strategy,
        "schedule": sch.to_dict(),
        "t_n": sch.t_n,
        "stop_times": [sch.time(i) for i in range(sch.last_stop + 1)],
        "reachability": reach.to_dict(),
        "agents": len(scenario.agents),
    }
    if len(scenario.agents) > 1:
        from auvfleet.agents.config import nominal_positions
        from auvfleet.agents.formation.report import formation_report

        ids = scenario.ids
        positions = nominal_positions(scenario)
        r = scenario.radio.range
        if math.isinf(r):
            r = 1e12
        rep = formation_report(ids, positions, radio_range=r)
        out["formation"] = rep
        cb, rb = rep.get("collision_bound"), rep.get("range_bound")
        if cb is not None and not m.epsilon < cb:
            warnings.append(f"eps = {m.epsilon:g} breaks the collision bound (eq. 3.18): eps < {cb:.4g}")
        if rb is None:
            warnings.append(f"formation is disconnected at range {r:g}: agents {rep.get('disconnected')} have no neighbour")
        elif m.epsilon > rb + 1e-12:
            warnings.append(f"eps = {m.epsilon:g} breaks the range bound (eq. 3.19): eps <= {rb:.4g}")
        if rep["components"] > 1:
            warnings.append(f"the nominal formation graph has {rep['components']} connected components")
        out["trees"] = _trees(scenario, positions, r)
        from auvfleet.radio_plan import radio_plan

        out["radio"] = radio_plan(
            scenario, positions, edges=[tuple(e) for e in rep["edges"]],
            trees={k: None if t.get("error") else [tuple(lk) for lk in t["links"]] for k, t in out["trees"].items()},
        )
        diss = scenario.dissemination
        tree = out["trees"].get(diss.split("-", 1)[1]) if diss.startswith("tree-") else None
        if tree is not None:
            unsure = tree["unsure_links"]
            if tree.get("error"):
                errors.append(tree["error"])
            if unsure:
                warnings.append(
                    f"{diss}: {len(unsure)} tree link(s) longer than r - 2 eps = {r - 2 * m.epsilon:g} m "
                    f"({', '.join(f'{a}-{b}' for a, b in unsure[:8])}{' ...' if len(unsure) > 8 else ''}) "
                    "may break when both ends drift apart, and every agent below them is lost for that round "
                    '(comms.tree_links = "sure" builds the tree from the links that hold, if they connect the formation)'
                )
    cur = scenario.current
    if cur.model == "field":  # its speeds against gamma (auvfleet/plan_field.py)
        from auvfleet.plan_field import field_report, field_warnings

        out["field"] = field_report(scenario)
        warnings.extend(field_warnings(out["field"]))
    elif cur.model != "none":
        from auvfleet.agents.disturbance_set import gamma_table

        mu, sigma = cur.known_moments()
        out["gamma_table"] = gamma_table(mu=np.asarray(mu), sigma=np.asarray(sigma), ks=(1, 2, 3))
        from auvfleet.agents.disturbance_set import prob_in_disc

        out["p_within_gamma"] = prob_in_disc(mu=np.asarray(mu), sigma=np.asarray(sigma), radius=m.gamma)
    out["warnings"] = warnings
    out["errors"] = errors
    return out


def _trees(scenario: Scenario, positions: np.ndarray, r: float) -> dict[str, Any]:
    """The BFS and MST dissemination trees (eq. 3.15) and their links not sure to hold.

    Agents stay within eps of their waypoints, so a link of nominal length |c_ij| stays
    in range while |c_ij| + 2 eps <= r (the per-link form of eq. 3.19); longer tree
    links may break, and a broken tree link loses the whole subtree for that round.
    The trees are the ones the agents build (``comms.tree_links``); one that cannot be
    built says why.
    """
    from auvfleet.agents.config import dissemination_tree
    from auvfleet.protocol.scenario import ScenarioError

    index = {i: n for n, i in enumerate(scenario.ids)}
    eps = scenario.mission.epsilon
    trees: dict[str, Any] = {}
    for kind in ("bfs", "mst"):
        try:
            parents = dissemination_tree(scenario, kind)
        except ScenarioError as exc:
            trees[kind] = {"links": [], "unsure_links": [], "error": str(exc)}
            continue
        links = sorted((p, c) for c, p in parents.items() if p is not None)
        length = {lk: float(np.hypot(*(positions[index[lk[0]]] - positions[index[lk[1]]]))) for lk in links}
        trees[kind] = {
            "links": [list(lk) for lk in links],
            "unsure_links": [lk for lk in links if length[lk] + 2 * eps > r + 1e-9],
        }
    return trees
