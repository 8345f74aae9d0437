"""Chapter 4 in the running system: per-dive w_bar, reports to the leader, adaptive gamma."""

from __future__ import annotations

import numpy as np
import pytest

from auvfleet.agents.config import AgentConfig
from auvfleet.agents.core import AgentCore
from auvfleet.mission.estimation import batch_covariance, batch_mean
from auvfleet.engine import run_inproc
from auvfleet.protocol.codec import encode
from auvfleet.protocol.messages import ReportEntry, ReportFrame, Rx, Start, Step
from auvfleet.protocol.scenario import load_scenario, parse_scenario

from .conftest import EXAMPLES


def _grid_scenario(n_side: int = 3, *, loss: float = 0.0, history: int = 4) -> dict:
    agents = [{"id": 1, "role": "leader"}]
    k = 2
    for r in range(n_side):
        for c in range(n_side):
            if r == 0 and c == 0:
                continue
            agents.append({"id": k, "offset": [-40.0 * r, 40.0 * c]})
            k += 1
    return {
        "name": "grid", "seed": 3,
        "mission": {"t_target": 80.0, "epsilon": 10.0, "gamma": 2.5, "u_max": 20.0, "target": [500.0, 0.0]},
        "current": {"model": "normal-per-dive", "mean": [-1.0, 1.0], "cov": [[0.25, 0.0], [0.0, 0.25]]},
        "radio": {"range": 60.0, "loss": loss},
        "comms": {"report_history": history},
        "agents": agents,
    }


def test_leader_estimate_rests_on_m_times_n_reports():
    rec = run_inproc(load_scenario(EXAMPLES / "example3.toml"))
    n = rec["schedule"]["n_waypoints"]
    assert rec["estimate"]["n_reports"] == 5 * n == 125
    # every report is a real per-dive mean disturbance (eq. 4.3): the estimate equals the
    # batch formulas (eqs. 4.4, 4.5) over the drifts the agents recorded
    w = []
    for a in rec["agents"].values():
        for s in a["stops"][1:]:
            dt = s["t"] - a["stops"][s["k"] - 1]["t_depart"]
            w.append(np.asarray(s["drift"]) / dt)
    assert len(w) == 125
    np.testing.assert_allclose(rec["estimate"]["mu"], batch_mean(np.array(w)), atol=1e-9)
    np.testing.assert_allclose(rec["estimate"]["sigma"], batch_covariance(np.array(w)), atol=1e-9)


def test_reports_are_used_once_although_flooding_delivers_duplicates():
    rec = run_inproc(parse_scenario(_grid_scenario()))
    n = rec["schedule"]["n_waypoints"]
    assert all(not a["lost_rounds"] for a in rec["agents"].values())
    assert rec["estimate"]["n_reports"] == 9 * n
    # the grid has several paths to the leader: it heard reports more often than it used them
    assert rec["radio"]["frames_rx"] > 9 * n * 2


def test_core_ingests_a_report_once():
    scn = load_scenario(EXAMPLES / "example3.toml")
    core = AgentCore(AgentConfig.from_scenario(scn, 1))
    core.handle(Step(step=0, agent=1, events=[Start(t=0.0, x=(0.0, 0.0))]))
    frame = encode(ReportFrame(src=2, entries=[ReportEntry(origin=4, round=1, w_bar=(0.5, 0.5), dt=4.0)]))
    a1 = core.handle(Step(step=1, agent=1, events=[Rx(t=0.0, src=2, data=frame)]))
    a2 = core.handle(Step(step=2, agent=1, events=[Rx(t=0.0, src=2, data=frame)]))
    assert core.estimate.n == 1
    assert [x.type for x in a1.actions] == ["estimate"] and a2.actions == []


def test_late_reports_are_used_when_they_arrive():
    """With lossy radio, reports re-sent from the agents' history reach the leader later."""
    one = run_inproc(parse_scenario(_grid_scenario(loss=0.3, history=1)))
    four = run_inproc(parse_scenario(_grid_scenario(loss=0.3, history=4)))
    n = one["schedule"]["n_waypoints"]
    assert one["estimate"]["n_reports"] < four["estimate"]["n_reports"] <= 9 * n
    late = [e for e in four["estimate"]["history"]]
    assert late[-1]["n"] == four["estimate"]["n_reports"]


@pytest.mark.parametrize("which", ["e_mu", "e_sigma"])
def test_fleet_estimate_beats_a_single_agent_over_the_same_stops(which):
    """Figure 5.14 against 5.4: five reports per stop instead of one."""
    fleet, single = [], []
    base = load_scenario(EXAMPLES / "example3.toml")
    solo = parse_scenario({**base.model_dump(mode="json"), "agents": [{"id": 1, "role": "leader"}],
                           "radio": {"range": 90.0}})
    for seed in range(20):
        fleet.append(run_inproc(base, seed=seed)["estimate"][which])
        single.append(run_inproc(solo, seed=seed)["estimate"][which])
    assert np.mean(fleet) < 0.75 * np.mean(single), (np.mean(fleet), np.mean(single))


def test_estimate_errors_recorded_per_stop():
    rec = run_inproc(load_scenario(EXAMPLES / "example1.toml"))
    h = rec["estimate"]["history"]
    assert [e["k"] for e in h] == list(range(1, 19))
    assert [e["n"] for e in h] == list(range(1, 19))
    mu, sigma = np.array([-1.0, 1.0]), 0.25 * np.eye(2)
    for e in h:
        assert e["e_mu"] == pytest.approx(np.linalg.norm(mu - np.array(e["mu"])))
        assert e["e_sigma"] == pytest.approx(np.linalg.svd(sigma - np.array(e["sigma"]), compute_uv=False)[0])


def test_adaptive_gamma_replans_and_is_recorded():
    scn = load_scenario(EXAMPLES / "example1.toml", overrides={"estimation.adaptive": True, "estimation.min_reports": 5})
    off = run_inproc(load_scenario(EXAMPLES / "example1.toml"))
    on = run_inproc(scn)
    g_off = {e["gamma"] for e in off["estimate"]["history"]}
    h = on["estimate"]["history"]
    assert g_off == {2.5} and not any(e["replanned"] for e in off["estimate"]["history"])
    assert all(e["gamma"] == 2.5 for e in h if e["n"] < 5)
    replanned = [e for e in h if e["replanned"]]
    assert replanned, "adaptive gamma never kicked in"
    # gamma^2 of the estimate is close to the true gamma^2 = sqrt(2) + 1 (example 1)
    assert abs(replanned[-1]["gamma"] - (2**0.5 + 1)) < 0.5
    # a smaller gamma means a longer t_eps, hence fewer stops; the mission still ends at t_target
    assert len(on["agents"]["1"]["stops"]) < len(off["agents"]["1"]["stops"])
    assert on["agents"]["1"]["stops"][-1]["t"] == pytest.approx(140.0)
    assert on["agents"]["1"]["status"] == "arrived"


def test_tree_parents_carry_child_frames_and_the_leader_checks_their_origin():
    scn = load_scenario(EXAMPLES / "example3.toml")
    core = AgentCore(AgentConfig.from_scenario(scn, 1, dissemination="tree-bfs"))
    core.handle(Step(step=0, agent=1, events=[Start(t=0.0, x=(0.0, 0.0))]))
    e = lambda o: ReportEntry(origin=o, round=1, w_bar=(0.5, 0.5), dt=4.0)  # noqa: E731
    child_of_2 = encode(ReportFrame(src=4, entries=[e(4)]))
    not_child_of_2 = encode(ReportFrame(src=5, entries=[e(5)]))  # 5 hangs under 3
    frame = encode(ReportFrame(src=2, entries=[e(2)], carried=[child_of_2, not_child_of_2, b"\x00junk"]))
    before = core.rejected
    core.handle(Step(step=1, agent=1, events=[Rx(t=0.0, src=2, data=frame)]))
    assert sorted(divmod(k, 2**32)[::-1] for k in core.ingested) == [(2, 1), (4, 1)]  # keys: round << 32 | origin
    assert core.rejected == before + 2


def test_tree_reports_cost_one_frame_per_follower_per_round():
    rec = run_inproc(load_scenario(EXAMPLES / "example3.toml"), dissemination="tree-bfs")
    n = rec["schedule"]["n_waypoints"]
    assert rec["estimate"]["n_reports"] == 5 * n
    # 4 waypoint frames (one per tree edge) and 4 report frames (one per follower) per round
    assert rec["radio"]["frames_tx"] == 8 * n


@pytest.mark.parametrize("dissemination, routing, frames_per_round", [
    ("broadcast", "tree", 5 + 4),   # waypoints flooded (5 relays), reports up the BFS tree (4)
    ("tree-bfs", "flood", 4 + 4),   # waypoints along the tree (4), reports flooded towards the leader
])
def test_report_routing_is_independent_of_waypoint_dissemination(dissemination, routing, frames_per_round):
    scn = load_scenario(EXAMPLES / "example3.toml", overrides={"comms.report_routing": routing})
    rec = run_inproc(scn, dissemination=dissemination)
    n = rec["schedule"]["n_waypoints"]
    assert rec["estimate"]["n_reports"] == 5 * n
    assert rec["radio"]["frames_tx"] == frames_per_round * n
    ref = run_inproc(load_scenario(EXAMPLES / "example3.toml"), dissemination=dissemination)
    # the route of the reports changes the radio traffic, never the formation's motion
    assert [s["x"] for s in rec["agents"]["5"]["stops"]] == [s["x"] for s in ref["agents"]["5"]["stops"]]


def grid(n: int, dissemination: str, epsilon: float = 10.0, **comms):
    """The benchmark grid (bench/README.md): 40 m spacing, range 60 m, so diagonal links break now and then."""
    from auvfleet.agents.formation.report import grid_formation
    from auvfleet.protocol.scenario import parse_scenario

    pos = grid_formation(n, spacing=40.0)
    agents = [{"id": 1, "role": "leader"}] + [
        {"id": k + 1, "role": "follower", "offset": [float(pos[k, 0]), float(pos[k, 1])]} for k in range(1, n)
    ]
    return parse_scenario({
        "name": f"grid{n}", "seed": 0, "strategy": "h1", "dissemination": dissemination,
        "mission": {"t0": 0.0, "t_target": 80.0, "epsilon": epsilon, "gamma": 2.5, "u_max": 20.0,
                    "start": [0.0, 0.0], "target": [500.0, 0.0]},
        "current": {"model": "normal-per-dive", "mean": [-1.0, 1.0], "cov": [[0.25, 0.0], [0.0, 0.25]]},
        "radio": {"range": 60.0}, "comms": comms, "agents": agents,
    }, source=f"grid{n}")


def test_flooded_reports_cost_one_frame_per_follower_per_round_even_when_links_break():
    # Agents waiting for a report child that is out of range give up deepest first
    # (SetTimer.patience), so the frame of an agent that gave up still finds its parent
    # waiting: one waypoint relay per agent and one report frame per follower a round.
    rec = run_inproc(grid(25, "broadcast"))
    rounds = rec["schedule"]["n_waypoints"]
    made = sum(len(a["stops"]) - 1 for a in rec["agents"].values())
    assert made == 25 * rounds
    assert rec["radio"]["frames_tx"] <= (25 + 24) * rounds
    assert rec["radio"]["dropped_range"] > 0  # links did break
    assert rec["estimate"]["n_reports"] >= made - 5  # and the reports still reach the leader


def test_report_patience_is_depth_from_the_bottom():
    from auvfleet.agents.config import report_patience

    tree = {1: None, 2: 1, 3: 2, 4: 1, 5: 3}
    assert report_patience(tree, {i: 0 for i in tree}) == {1: 3, 2: 2, 3: 1, 4: 2, 5: 0}
    # flooded: hop depth; an agent the leader cannot reach (depth M) waits least
    assert report_patience(None, {1: 0, 2: 1, 3: 2, 4: 4}) == {1: 2, 2: 1, 3: 0, 4: 0}


@pytest.mark.parametrize("name, dissemination, bytes_ratio", [
    ("example5.toml", "broadcast", 0.9), ("example3.toml", "tree-bfs", 0.8),
    ("../tests/data/stress.toml", None, 1.0),  # lossy radio: fewer receipts get through
])
def test_the_leaders_receipt_saves_bytes_and_changes_no_estimate(monkeypatch, name, dissemination, bytes_ratio):
    # Waypoints carry the leader's receipt for the reports it holds; agents stop
    # re-sending those. Only what the leader already folded in is left out, so the
    # estimate and every trajectory are the same as when everything is re-sent.
    scn = load_scenario(EXAMPLES / name)
    with_receipt = run_inproc(scn, dissemination=dissemination)
    from auvfleet.protocol.reports import NO_RECEIPT

    monkeypatch.setattr("auvfleet.agents.core.read_receipt", lambda *args: NO_RECEIPT)
    without = run_inproc(scn, dissemination=dissemination)
    assert with_receipt["estimate"] == without["estimate"]
    assert with_receipt["agents"] == without["agents"]
    assert with_receipt["radio"]["bytes_tx"] < bytes_ratio * without["radio"]["bytes_tx"]


def test_flooded_report_children_are_the_deeper_neighbours_over_links_eq_3_19_keeps():
    from auvfleet.agents.config import report_children

    # 3 x 3 grid, 40 m spacing, range 60 m: agent 2 at (0, 40) has two neighbours one hop
    # deeper, 3 at 40 m and 6 on the diagonal (56.6 m). With eps = 10, 40 + 2 eps <= 60:
    # only the link to 3 is sure to hold, so 2 waits for 3 alone.
    assert report_children(grid(9, "broadcast"), 2, tree=None) == (3,)
    # with eps = 11 no link is sure: it waits for both
    assert report_children(grid(9, "broadcast", epsilon=11.0), 2, tree=None) == (3, 6)


def test_a_tree_of_sure_links_keeps_the_grid_together_where_the_range_tree_does_not():
    # The BFS tree at range 60 m takes the 56.6 m diagonals, which break when both ends
    # drift (56.6 + 2 eps > 60); built from the links eq. 3.19 keeps (40 m), nothing is lost.
    def lost(rec):
        return sum(len(a["lost_rounds"]) for a in rec["agents"].values())

    at_range = run_inproc(grid(25, "tree-bfs"))
    sure = run_inproc(grid(25, "tree-bfs", tree_links="sure"))
    assert lost(at_range) > 50
    assert lost(sure) == 0
    # every agent flew its schedule to the end with its formation (none lost); whether an h1
    # agent ends within eps is its last drift's (|delta_N|, eq. 2.28), a matter of the draw
    assert all(a["status"] in ("arrived", "missed") for a in sure["agents"].values())
    assert sure["estimate"]["n_reports"] == 25 * sure["schedule"]["n_waypoints"]


def test_a_tree_of_sure_links_that_cannot_connect_the_formation_is_refused():
    from auvfleet.protocol.scenario import ScenarioError

    scn = load_scenario(EXAMPLES / "example3.toml", overrides={"comms.tree_links": "sure"})
    with pytest.raises(ScenarioError, match=r'tree_links = "sure" \(links up to r - 2 eps = 70 m\)'):
        AgentConfig.from_scenario(scn, 2, dissemination="tree-bfs")
    AgentConfig.from_scenario(scn, 2, dissemination="broadcast")  # no tree: nothing to refuse
