"""The batch engine against the event engine: the same scenario and seed give the same run.

The batch engine (auvfleet/batch) is an optimisation, never a second opinion: for
every seed it runs, each agent's every stop (true time and position, waypoint,
drift, control, lost / rejoined / alone), its status, lost rounds and errors must
equal the event engine's record (auvfleet.engine.run_inproc), and the leader's
estimate history must agree to rounding. Checked on random scenarios (formation
shapes, ranges, eps, gamma, laws, schemes, report routing, on_lost policies,
adaptive gamma, current models) and on the shipped examples.
"""

from __future__ import annotations

import math
import random
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from auvfleet.batch.engine import BatchError, run_batch
from auvfleet.batch.support import unsupported
from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import ScenarioError, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[1]
STOP_KEYS = ("k", "t", "x", "waypoint", "drift", "u", "u_requested", "clipped", "lost", "rejoined", "alone",
             "x_fix", "t_local", "t_depart", "u_applied", "current")
AGENT_KEYS = ("status", "lost_rounds", "rejoined_rounds", "final_error", "error_at_tN", "max_u")


def same(a, b, *, exact: bool) -> bool:
    """Equal; or, unless exact, equal up to rounding (floats, lists of floats), other values exactly."""
    if exact or a is None or b is None or isinstance(a, (bool, str)):
        return a == b
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(same(x, y, exact=False) for x, y in zip(a, b))
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-9) if isinstance(a, float) else a == b


def differences(record: dict, view: dict, *, exact: bool = True) -> list[str]:
    """Where a batch view (BatchRun.agent_view) differs from an event record; [] when they agree.

    ``exact``: every float bit for bit (no adaptive gamma: the same operations in the
    same order); else up to rounding, as with adaptive gamma the estimate, summed in
    another order than the leader's, sets the schedule.
    """
    out = []
    for i, a in record["agents"].items():
        b = view["agents"][i]
        out += [f"agent {i} {f}: event {a[f]!r}, batch {b[f]!r}" for f in AGENT_KEYS if not same(a[f], b[f], exact=exact)]
        if len(a["stops"]) != len(b["stops"]):
            out.append(f"agent {i}: {len(a['stops'])} stops on the event engine, {len(b['stops'])} on the batch")
            continue
        for sa, sb in zip(a["stops"], b["stops"]):
            out += [f"agent {i} stop {sa['k']} {f}: event {sa.get(f)!r}, batch {sb.get(f)!r}"
                    for f in STOP_KEYS if not same(sa.get(f), sb.get(f), exact=exact)]
    ea, eb = record["estimate"]["history"], view["estimate"]["history"]
    if [(e["k"], e["n"], e["replanned"]) for e in ea] != [(e["k"], e["n"], e["replanned"]) for e in eb]:
        out.append(f"estimate (k, n, replanned): event {[(e['k'], e['n'], e['replanned']) for e in ea]}, "
                   f"batch {[(e['k'], e['n'], e['replanned']) for e in eb]}")
    else:
        for a, b in zip(ea, eb):
            if not (np.allclose(a["mu"], b["mu"], rtol=1e-9, atol=1e-12)
                    and np.allclose(a["sigma"], b["sigma"], rtol=1e-9, atol=1e-12)
                    and math.isclose(a["gamma"], b["gamma"], rel_tol=1e-9)):
                out.append(f"estimate at k={a['k']}: event {a}, batch {b}")
    return out


def check(scenario, seeds, *, strategy=None, dissemination=None) -> int:
    """Compare every regular seed; return how many the batch engine ran itself."""
    run = run_batch(scenario, seeds, strategy=strategy, dissemination=dissemination)
    regular = 0
    for n, seed in enumerate(seeds):
        if run.irregular[n]:
            continue
        regular += 1
        record = run_inproc(scenario, seed=seed, strategy=strategy, dissemination=dissemination)
        diff = differences(record, run.agent_view(n))
        assert not diff, f"{scenario.name} seed {seed}: " + "; ".join(diff[:8])
    return regular


# -- random scenarios ----------------------------------------------------------------

def random_scenario(rng: random.Random) -> dict:
    """A random scenario (as TOML data) within what the batch engine models: formation shape and
    size, range, eps, gamma, horizon, window, current, law, scheme, routing, policies, estimation."""
    u = rng.uniform
    m = rng.randint(1, 6)
    spacing = u(20.0, 80.0)
    shape = rng.choice(["line", "chevron", "random"])
    offsets = []
    for j in range(1, m):
        if shape == "line":
            offsets.append((-spacing * j, 0.0))
        elif shape == "chevron":
            side = 1 if j % 2 else -1
            row = (j + 1) // 2
            offsets.append((-spacing * row, side * spacing * row))
        else:
            offsets.append((u(-150, 0), u(-150, 150)))
    eps, gamma, horizon = u(5.0, 30.0), u(1.0, 3.5), u(40.0, 120.0)
    t_eps = eps / gamma
    if t_eps > horizon / 2:
        horizon = 3 * t_eps
    sd = u(0.1, 0.8)
    t0 = rng.choice([0.0, 3.0])
    return {
        "name": "prop",
        "strategy": rng.choice(["h1", "h2"]),
        "dissemination": rng.choice(["broadcast", "tree-bfs", "tree-mst"]),
        "mission": {"t0": t0, "t_target": t0 + horizon, "epsilon": eps, "gamma": gamma, "u_max": u(4.0, 20.0),
                    "start": [0.0, 0.0], "target": [u(100, 500), u(-200, 200)]},
        "current": {"model": rng.choice(["normal-per-dive", "normal-per-dive", "constant", "none"]),
                    "mean": [u(-1.5, 1.5), u(-1.5, 1.5)], "cov": [[sd * sd, 0.0], [0.0, sd * sd]]},
        "radio": {"range": rng.choice([spacing * 1.1, spacing * 1.5, spacing * 2.2, math.inf])},
        "comms": {"listen_window": u(0.2, 0.9) * t_eps, "on_lost": rng.choice(["continue", "stop"]),
                  "report_history": rng.randint(1, 6), "report_routing": rng.choice(["auto", "flood", "tree"]),
                  "tree_links": rng.choice(["range", "range", "sure"])},
        "gps": {"resync_clock": rng.random() < 0.5},
        "estimation": {"adaptive": rng.random() < 0.5, "min_reports": rng.randint(2, 12),
                       "confidence_k": u(1.0, 3.0)},
        "agents": [{"id": 1, "role": "leader"}]
        + [{"id": j + 1, "offset": list(o), **({"on_lost": "stop"} if rng.randint(0, 5) == 0 else {})}
           for j, o in enumerate(offsets, start=1)],
    }


scenarios = st.randoms(use_true_random=False).map(random_scenario)


def _build(data):
    try:
        scn = parse_scenario(data)
        run_batch(scn, [0])  # trees of a disconnected formation are refused here as by the event engine
    except (ScenarioError, BatchError) as exc:
        return None, str(exc)
    return scn, ""


@settings(max_examples=45, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(data=scenarios, first=st.integers(0, 10_000))
def test_random_scenarios_agree(data, first):
    scn, _ = _build(data)
    if scn is None:
        return
    check(scn, list(range(first, first + 12)))


def test_random_scenarios_exercise_every_branch():
    """The generator reaches what the comparison must cover: losses, stops, rejoins, clipping, replans."""
    want = {"lost", "rejoined", "clipped", "stopped", "replanned"}
    seen: set[str] = set()
    for n in range(300):
        scn, _ = _build(random_scenario(random.Random(n)))
        if scn is None:
            continue
        run = run_batch(scn, range(6))
        for s in range(6):
            view = run.agent_view(s)
            for a in view["agents"].values():
                stops = a["stops"]
                seen |= {"lost"} if a["lost_rounds"] else set()
                seen |= {"rejoined"} if a["rejoined_rounds"] else set()
                seen |= {"clipped"} if any(st_["clipped"] for st_ in stops) else set()
                seen |= {"stopped"} if a["status"] == "lost" and not stops[-1]["alone"] else set()
            seen |= {"replanned"} if any(e["replanned"] for e in view["estimate"]["history"]) else set()
        if want <= seen:
            return
    assert want <= seen, f"never seen: {sorted(want - seen)}"


# -- the shipped examples ------------------------------------------------------------

@pytest.mark.parametrize(
    "name, strategy, dissemination, seeds",
    [
        ("example1", "h1", None, 40), ("example1", "h2", None, 40), ("example2", "h2", None, 40),
        ("example3", "h1", "broadcast", 25), ("example3", "h2", "tree-bfs", 25), ("example3", "h1", "tree-mst", 15),
        ("example4", "h1", "broadcast", 25), ("example5", "h1", "broadcast", 40), ("example5", "h2", "tree-bfs", 25),
    ],
)
def test_examples_agree(name, strategy, dissemination, seeds):
    scn = load_scenario(ROOT / "examples" / f"{name}.toml")
    assert check(scn, list(range(seeds)), strategy=strategy, dissemination=dissemination) == seeds


def test_example5_loses_agents_in_both_engines():
    # the examples above must include the interesting case, not only quiet runs
    run = run_batch(load_scenario(ROOT / "examples" / "example5.toml"), range(40))
    lost = sum(bool(run.agent_view(s)["agents"][i]["lost_rounds"]) for s in range(40) for i in ("2", "3", "4", "5"))
    assert lost > 10


def test_unsupported_features_are_named():
    base = load_scenario(ROOT / "examples" / "example3.toml")
    assert unsupported(base) == []
    for dotted, value, word in [
        ("radio.loss", 0.1, "radio.loss"), ("radio.latency", 0.2, "radio.latency"), ("comms.hold", 1.0, "hold"),
        ("vehicle.model", "unicycle", "unicycle"), ("gps.noise_std", 0.5, "gps"),
    ]:
        scn = load_scenario(ROOT / "examples" / "example3.toml", overrides={dotted: value})
        why = unsupported(scn)
        assert any(word in w for w in why), (dotted, why)
        with pytest.raises(BatchError, match=word):
            run_batch(scn, [0])


def test_a_report_does_not_cross_between_agents_of_one_depth():
    """A diamond: a2 and a3 both one hop from the leader and near each other. When a3's link to
    the leader breaks, its report must not reach the leader through a2 (relays repeat only
    reports from agents farther from the leader): the batch engine must lose it too."""
    data = {
        "name": "diamond", "strategy": "h1", "dissemination": "broadcast",
        "mission": {"t0": 0.0, "t_target": 60.0, "epsilon": 20.0, "gamma": 2.0, "u_max": 20.0,
                    "start": [0.0, 0.0], "target": [300.0, 0.0]},
        "current": {"model": "normal-per-dive", "mean": [0.0, 0.5], "cov": [[0.5, 0.0], [0.0, 0.5]]},
        "radio": {"range": 58.0}, "comms": {"listen_window": 2.0},
        "agents": [{"id": 1, "role": "leader"}, {"id": 2, "offset": [-50.0, 15.0]}, {"id": 3, "offset": [-50.0, -15.0]}],
    }
    scn = parse_scenario(data)
    seeds = list(range(40))
    assert check(scn, seeds) == len(seeds)
    # and the case occurs: some report never reaches the leader
    run = run_batch(scn, seeds)
    made = [sum(len(a["stops"]) - 1 for a in run.agent_view(s)["agents"].values()) for s in range(len(seeds))]
    got = [run.agent_view(s)["estimate"]["history"][-1]["n"] for s in range(len(seeds))]
    assert any(g < m for g, m in zip(got, made))


# -- the reachability functions, against paths enumerated one by one ---------------------

def _paths_to(adj, sink, relays, ok_hop):
    """Agents with a path of relays to sink whose every hop (a -> b) satisfies ok_hop(a, b)."""
    m = len(relays)
    reach = {sink} if relays[sink] else set()
    changed = True
    while changed:
        changed = False
        for a in range(m):
            if a not in reach and relays[a] and any(adj[a][b] and b in reach and ok_hop(a, b) for b in range(m)):
                reach.add(a)
                changed = True
    return reach


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.integers(2, 7).flatmap(lambda m: st.tuples(
    st.lists(st.lists(st.booleans(), min_size=m, max_size=m), min_size=m, max_size=m),
    st.lists(st.booleans(), min_size=m, max_size=m),
    st.lists(st.integers(1, 4), min_size=m, max_size=m),
)))
def test_reachability_matches_enumerated_paths(case):
    from auvfleet.batch.reach import flood_adopters, reports_flooded

    links, relays, depth = case
    m = len(relays)
    adj = np.array([[links[min(a, b)][max(a, b)] and a != b for b in range(m)] for a in range(m)])
    depth = np.array([0] + depth[1:])
    relays = np.array(relays)
    relays[0] = True
    got = reports_flooded(adj[None], sink=0, relays=relays[None], depth=depth)[0]
    want = _paths_to(adj, 0, relays, lambda a, b: depth[b] < depth[a])
    assert set(np.flatnonzero(got).tolist()) == want
    listening = relays.copy()
    listening[0] = False
    got = flood_adopters(adj[None], source=0, sending=np.array([True]), listening=listening[None])[0]
    want = _paths_to(adj, 0, np.array([True, *listening[1:]]), lambda a, b: True) - {0}
    assert set(np.flatnonzero(got).tolist()) == want
