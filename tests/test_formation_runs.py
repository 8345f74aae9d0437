"""Chapter 3 on the in-process engine: eqs. 3.7, 3.9, 3.14-3.16, dissemination, the
range-gated relay, agent loss (section 5.2.2), killed agents and determinism.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from auvfleet.agents.config import dissemination_tree
from auvfleet.engine import run_inproc
from auvfleet.protocol.codec import decode_frame
from auvfleet.protocol.scenario import Radio, load_scenario, parse_scenario
from auvfleet.world.record import comparable
from auvfleet.world.relay import Geometry, Relay

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
TOL = 1e-9
DISSEMINATIONS = ("broadcast", "tree-bfs", "tree-mst")


def example(i: int) -> Any:
    return load_scenario(EXAMPLES / f"example{i}.toml")


def stops_by_k(record: dict[str, Any], agent: int) -> dict[int, dict[str, Any]]:
    stops = record["agents"][str(agent)]["stops"]
    by_k = {s["k"]: s for s in stops}
    assert len(by_k) == len(stops), f"agent {agent} has duplicate stop records"
    return by_k


def nobody_lost(record: dict[str, Any]) -> bool:
    """No lost round, and every agent flew its schedule to the end with the fleet.

    ``missed`` counts: ending farther than eps is the current's doing (gamma below the
    true |w|: example 4's gamma = 1.5 against |mu| = 1.41 plus noise, the square's 4 m/s
    current on agent 4), not the dissemination's, which is what these tests look at.
    """
    return all(not a["lost_rounds"] and a["status"] in ("arrived", "missed") for a in record["agents"].values())


def formation(
    *,
    name: str,
    agents: list[dict[str, Any]],
    radio_range: float,
    dissemination: str = "broadcast",
    t_target: float = 100.0,
    epsilon: float = 10.0,
    gamma: float = 1.0,
    current: dict[str, Any] | None = None,
    comms: dict[str, Any] | None = None,
    seed: int = 0,
) -> Any:
    data: dict[str, Any] = {
        "name": name,
        "seed": seed,
        "dissemination": dissemination,
        "mission": {
            "t_target": t_target, "epsilon": epsilon, "gamma": gamma, "u_max": 50.0,
            "start": [0.0, 0.0], "target": [500.0, 0.0],
        },
        "current": current or {"model": "none"},
        "radio": {"range": radio_range},
        "agents": agents,
    }
    if comms is not None:
        data["comms"] = comms
    return parse_scenario(data)


# --- eq. 3.16 and eqs. 3.7 / 3.9 ------------------------------------------------------------


@pytest.mark.parametrize("dissemination", DISSEMINATIONS)
@pytest.mark.parametrize("strategy", ["h1", "h2"])
@pytest.mark.parametrize(("ex", "seed"), [(3, 1), (3, 7), (4, 2)])
def test_follower_waypoints_are_leader_plus_offset(ex: int, seed: int, strategy: str, dissemination: str) -> None:
    """W^j_k = W^L_k + c_Lj at every stop (eq. 3.16), whichever dissemination."""
    scn = example(ex)
    record = run_inproc(scn, seed=seed, strategy=strategy, dissemination=dissemination)
    assert record["complete"]
    assert nobody_lost(record)
    n = record["schedule"]["n_waypoints"]
    leader = stops_by_k(record, scn.leader_id)
    assert sorted(leader) == list(range(n + 1))
    for j in scn.ids:
        if j == scn.leader_id:
            continue
        c = np.asarray(scn.offset(j))
        mine = stops_by_k(record, j)
        assert sorted(mine) == sorted(leader)
        for k in range(1, n + 1):
            np.testing.assert_allclose(
                np.asarray(mine[k]["waypoint"]), np.asarray(leader[k]["waypoint"]) + c, rtol=0, atol=TOL,
                err_msg=f"agent {j} stop {k}",
            )
        # eqs. 3.7 (h1) / 3.9 (h2): x^j(t_N) = x^j_target + delta^j_N, its own last drift
        s_n = mine[n]
        np.testing.assert_allclose(
            np.asarray(s_n["x"]), np.asarray(scn.target(j)) + np.asarray(s_n["drift"]), rtol=0, atol=TOL
        )
        assert record["agents"][str(j)]["error_at_tN"] == pytest.approx(math.hypot(*s_n["drift"]), abs=TOL)


def test_follower_control_compensates_both_drifts_eq_3_5() -> None:
    """u^F_k = u^L_k + (delta^L_k - delta^F_k) / t_eps (eq. 3.5), for a leader on h1."""
    scn = example(3)
    record = run_inproc(scn, seed=4, strategy="h1")
    assert nobody_lost(record)
    t_eps = record["schedule"]["t_eps"]
    leader = stops_by_k(record, 1)
    for j in (2, 3, 4, 5):
        mine = stops_by_k(record, j)
        for k in range(1, record["schedule"]["n_waypoints"]):
            # the control of the dive k -> k+1 is recorded at stop k+1
            expected = (
                np.asarray(leader[k + 1]["u"])
                + (np.asarray(leader[k]["drift"]) - np.asarray(mine[k]["drift"])) / t_eps
            )
            np.testing.assert_allclose(np.asarray(mine[k + 1]["u"]), expected, rtol=0, atol=1e-9)


def test_followers_see_their_own_current_draws() -> None:
    """Draws are keyed by (seed, agent, interval): agents differ, strategies do not."""
    scn = example(4)
    r1 = run_inproc(scn, seed=5, strategy="h1")
    r2 = run_inproc(scn, seed=5, strategy="h2")
    for j in scn.ids:
        a = [s["current"] for s in r1["agents"][str(j)]["stops"][1:]]
        b = [s["current"] for s in r2["agents"][str(j)]["stops"][1:]]
        assert a == b
    assert r1["agents"]["2"]["stops"][1]["current"] != r1["agents"]["3"]["stops"][1]["current"]


# --- dissemination: tree vs flooding ---------------------------------------------------------


def count_frames(monkeypatch: pytest.MonkeyPatch) -> dict[str, int]:
    """Count the frames handed to the relay, by kind (waypoint / report)."""
    counts = {"waypoint": 0, "report": 0}
    original = Relay.transmit

    def counting(self: Relay, **kw: Any) -> Any:
        counts[decode_frame(kw["data"]).kind] += 1
        return original(self, **kw)

    monkeypatch.setattr(Relay, "transmit", counting)
    return counts


@pytest.mark.parametrize("tree", ["tree-bfs", "tree-mst"])
def test_tree_sends_fewer_waypoint_frames_than_flooding(monkeypatch: pytest.MonkeyPatch, tree: str) -> None:
    scn = example(3)
    counts = count_frames(monkeypatch)
    flood = run_inproc(scn, seed=1, dissemination="broadcast")
    flood_counts = dict(counts)
    counts.update(waypoint=0, report=0)
    treed = run_inproc(scn, seed=1, dissemination=tree)
    assert nobody_lost(flood) and nobody_lost(treed)
    rounds = flood["schedule"]["n_waypoints"]
    m = len(scn.ids)
    # flooding: the leader and every repeater send each round once (eq. 3.14);
    # a tree: one frame per tree edge (eq. 3.15)
    assert flood_counts["waypoint"] == m * rounds
    assert counts["waypoint"] == (m - 1) * rounds
    assert counts["waypoint"] < flood_counts["waypoint"]
    assert treed["radio"]["frames_tx"] < flood["radio"]["frames_tx"]
    assert treed["radio"]["frames_tx"] == counts["waypoint"] + counts["report"]
    assert flood["radio"]["frames_tx"] == flood_counts["waypoint"] + flood_counts["report"]


def test_thesis_formation_tree_is_figure_5_5() -> None:
    scn = example(3)
    for kind in ("bfs", "mst"):
        assert dissemination_tree(scn, kind) == {1: None, 2: 1, 3: 1, 4: 2, 5: 3}


# --- the relay (section 3.1.2): range, surfaced, counters -------------------------------------


def _tx(relay: Relay, *, everyone, positions, surfaced, live, **kw: Any) -> Any:
    return relay.transmit(geometry=Geometry.build(everyone, positions, surfaced, live), **kw)


def test_relay_range_and_surfaced_gate() -> None:
    relay = Relay(Radio(range=10.0), seed=0)
    pos = {1: np.array([0.0, 0.0]), 2: np.array([6.0, 8.0]), 3: np.array([6.0, 8.1]), 4: np.array([1.0, 0.0])}
    out = _tx(relay,
        t=3.0, src=1, dst=None, data=b"x" * 7, everyone=[1, 2, 3, 4], positions=pos,
        surfaced={1, 2, 3}, live={1, 2, 3, 4},
    )
    assert out == [(2, 3.0)]  # exactly at range: in; just beyond: out; 4 is submerged
    c = relay.counters
    assert (c.frames_tx, c.bytes_tx, c.attempts) == (1, 7, 3)
    assert (c.dropped_range, c.dropped_submerged, c.in_flight) == (1, 1, 1)
    # a submerged sender reaches nobody; a unicast is one attempt
    assert _tx(relay, t=4.0, src=4, dst=1, data=b"y", everyone=[1, 2, 3, 4], positions=pos,
                  surfaced={1, 2, 3}, live={1, 2, 3, 4}) == []
    assert _tx(relay, t=4.0, src=1, dst=3, data=b"y", everyone=[1, 2, 3, 4], positions=pos,
                  surfaced={1, 2, 3}, live={1, 2, 3}) == []
    assert (c.attempts, c.dropped_submerged, c.dropped_range) == (5, 2, 2)
    # a dead receiver (liveliness gone) is counted apart
    assert _tx(relay, t=4.0, src=1, dst=4, data=b"y", everyone=[1, 2, 3, 4], positions=pos,
                  surfaced={1, 2, 3, 4}, live={1, 2, 3}) == []
    assert (c.attempts, c.dropped_dead) == (6, 1)
    relay.delivered(7)
    assert (c.frames_rx, c.bytes_rx, c.in_flight) == (1, 7, 0)
    assert c.attempts == c.outcomes()


def test_relay_latency_drops_frame_when_receiver_dives_first() -> None:
    """A frame in flight is lost if the receiver submerges before it lands."""
    agents = [{"id": 1, "role": "leader"}, {"id": 2, "offset": [-20.0, 0.0]}]
    scn = parse_scenario({
        "name": "latency", "mission": {"t_target": 40.0, "epsilon": 10.0, "gamma": 1.0, "u_max": 50.0, "target": [100.0, 0.0]},
        "radio": {"range": 100.0, "latency": 0.25}, "comms": {"listen_window": 1.0}, "agents": agents,
    })
    record = run_inproc(scn)
    radio = record["radio"]
    # the follower hears the leader's waypoint (it listens for 1 s > 0.25 s), but the
    # leader has dived by the time the follower's repeat and reports land
    assert nobody_lost(record)
    assert radio["dropped_submerged"] > 0
    assert radio["attempts"] == sum(radio[k] for k in radio if k.startswith("dropped_")) + radio["frames_rx"] + radio["in_flight"]
    # frames sent at the last instant may still be in flight when the run ends: counted as such
    assert radio["in_flight"] >= 0


@pytest.mark.parametrize("ex", [3, 5])
@pytest.mark.parametrize("dissemination", DISSEMINATIONS)
def test_radio_counters_add_up(ex: int, dissemination: str) -> None:
    record = run_inproc(example(ex), seed=3, dissemination=dissemination)
    r = record["radio"]
    outcomes = (
        r["frames_rx"] + r["dropped_range"] + r["dropped_loss"] + r["dropped_submerged"]
        + r["dropped_length"] + r["dropped_rate"] + r["dropped_dead"] + r["in_flight"]
    )
    assert r["attempts"] == outcomes
    assert r["in_flight"] == 0
    assert r["frames_rx"] > 0 and r["bytes_rx"] > 0
    if dissemination == "broadcast":
        assert r["attempts"] == r["frames_tx"] * (len(example(ex).ids) - 1)
        assert r["dropped_range"] > 0  # a4 and a5 never hear the leader directly (figure 5.5)


def test_out_of_range_follower_never_hears_anyone() -> None:
    agents = [{"id": 1, "role": "leader"}, {"id": 2, "offset": [0.0, 50.0]}, {"id": 3, "offset": [0.0, 500.0]}]
    scn = formation(name="far", agents=agents, radio_range=60.0)
    with pytest.raises(ValueError, match="cannot be reached"):
        dissemination_tree(scn, "bfs")
    record = run_inproc(scn)
    assert record["agents"]["2"]["status"] == "arrived" and not record["agents"]["2"]["lost_rounds"]
    far = record["agents"]["3"]
    assert far["lost_rounds"] == list(range(record["schedule"]["n_waypoints"]))
    assert far["status"] == "lost"
    assert all(not s["neighbors"] for s in far["stops"])


# --- loss: example 5 against examples 3 and 4 (section 5.2.2) ------------------------------


def loss_share(ex: int, seeds: range) -> float:
    scn = example(ex)
    lost = sum(
        any(a["lost_rounds"] for a in run_inproc(scn, seed=s)["agents"].values()) for s in seeds
    )
    return lost / len(seeds)


def test_example_5_loses_agents_far_more_often_than_examples_3_and_4() -> None:
    """eps = 20 breaks the range condition (eq. 3.19: eps <= 9.65); eps = 10 nearly keeps it.

    Measured (h1, broadcast): example 5 loses an agent in 28/60 seeds, examples 3 and 4
    in 0 of 60 each.
    """
    share5 = loss_share(5, range(60))
    share3 = loss_share(3, range(20))
    share4 = loss_share(4, range(20))
    assert share5 >= 0.25
    assert share3 <= 0.05 and share4 <= 0.05
    assert share5 > 5 * max(share3, share4, 0.01)


# --- a cycle: flooding's extra robustness ------------------------------------------------


def square(dissemination: str, *, away_from_parent: bool) -> Any:
    """A 50 m square at r = 60 m: edges 1-2, 1-3, 2-4, 3-4 (diagonals 70.7 m are out).

    Agent 4 alone feels a constant current; 40 m of drift per dive carries it out of
    range of one neighbour while keeping it close to the other.
    """
    agents = [
        {"id": 1, "role": "leader"},
        {"id": 2, "offset": [0.0, 50.0]},
        {"id": 3, "offset": [50.0, 0.0]},
        {"id": 4, "offset": [50.0, 50.0]},
    ]
    probe = formation(name="square", agents=agents, radio_range=60.0)
    parent = dissemination_tree(probe, "bfs")[4]
    assert parent in (2, 3) and dissemination_tree(probe, "mst")[4] == parent
    # drift towards the other neighbour, i.e. away from the tree parent (or along it)
    other = 5 - parent
    towards = np.asarray(probe.offset(other)) - np.asarray(probe.offset(4))
    if not away_from_parent:
        towards = np.asarray(probe.offset(parent)) - np.asarray(probe.offset(4))
    w = 4.0 * towards / np.linalg.norm(towards)  # t_eps = 10 s -> 40 m per dive
    agents[3]["current"] = {"model": "constant", "mean": w.tolist()}
    return formation(name="square", agents=agents, radio_range=60.0, dissemination=dissemination)


@pytest.mark.parametrize("tree", ["tree-bfs", "tree-mst"])
def test_flooding_survives_a_broken_tree_link_on_a_cycle(tree: str) -> None:
    flood = run_inproc(square("broadcast", away_from_parent=True))
    treed = run_inproc(square(tree, away_from_parent=True))
    assert nobody_lost(flood)
    assert treed["agents"]["4"]["lost_rounds"], "the tree link to agent 4's parent broke"
    assert treed["agents"]["4"]["status"] == "lost"
    for j in (1, 2, 3):
        assert treed["agents"][str(j)]["status"] == "arrived"
    # when the fleet surfaced at the first lost stop, agent 4 was in range of someone, not of
    # its parent (later, navigating alone, it may drift out of everyone's range)
    parent = dissemination_tree(square(tree, away_from_parent=True), tree.split("-")[1])[4]
    stops4 = stops_by_k(treed, 4)
    assert treed["agents"]["4"]["lost_rounds"][0] == 1
    for k in treed["agents"]["4"]["lost_rounds"][:1]:
        t_k = stops4[k]["t"]
        snap = [c for c in treed["connectivity"] if c["t"] == t_k and 4 in c["surfaced"]][-1]
        mates = {i for e in snap["edges"] if 4 in e for i in e if i != 4}
        assert mates and parent not in mates, (k, snap)
    # flooding's waypoints still obey eq. 3.16 for agent 4
    lead, mine = stops_by_k(flood, 1), stops_by_k(flood, 4)
    for k in range(1, flood["schedule"]["n_waypoints"] + 1):
        np.testing.assert_allclose(
            np.asarray(mine[k]["waypoint"]), np.asarray(lead[k]["waypoint"]) + [50.0, 50.0], rtol=0, atol=TOL
        )


def test_square_drift_towards_parent_loses_nobody_on_the_tree() -> None:
    """Control for the test above: the same drift towards the parent breaks nothing."""
    assert nobody_lost(run_inproc(square("tree-bfs", away_from_parent=False)))


# --- a killed agent (liveliness lost) ---------------------------------------------------------


def test_killed_follower_is_dead_and_the_rest_arrive() -> None:
    agents = [{"id": 1, "role": "leader"}, {"id": 2, "offset": [-30.0, 30.0]}, {"id": 3, "offset": [-30.0, -30.0]}]
    scn = formation(name="trio", agents=agents, radio_range=200.0, epsilon=10.0, gamma=2.5,
                    current={"model": "normal-per-dive", "mean": [-1.0, 1.0], "cov": [[0.25, 0.0], [0.0, 0.25]]})
    for dissemination in DISSEMINATIONS:
        record = run_inproc(scn, seed=2, dissemination=dissemination, kill={3: 20.0})
        # the mission ran to its end without agent 3's process: degraded, not complete
        assert record["outcome"] == "degraded" and record["complete"] is False and record["aborted"] is None
        dead = record["agents"]["3"]
        assert dead["status"] == "dead"
        assert dead["fault"]["kind"] == "vanished" and 16.0 <= dead["fault"]["t"] <= 20.0
        assert record["agents"]["1"]["fault"] is None and record["agents"]["2"]["fault"] is None
        assert max(s["t"] for s in dead["stops"]) < 20.0
        assert len(dead["stops"]) >= 4  # it lived through stops 0..4 (t_eps = 4 s)
        for j in ("1", "2"):
            assert record["agents"][j]["status"] == "arrived"
            assert not record["agents"][j]["lost_rounds"]
        assert record["radio"]["dropped_dead"] > 0
        r = record["radio"]
        assert r["attempts"] == r["frames_rx"] + sum(v for k, v in r.items() if k.startswith("dropped_")) + r["in_flight"]


def test_killing_a_relay_strands_its_child() -> None:
    """In figure 5.5, a5 hears the fleet only through a3 (edges a1a2, a1a3, a2a4, a3a5)."""
    record = run_inproc(example(3), seed=2, kill={3: 20.0})
    assert record["agents"]["3"]["status"] == "dead"
    assert record["agents"]["5"]["lost_rounds"]
    for j in ("1", "2", "4"):
        assert record["agents"][j]["status"] == "arrived"
    record = run_inproc(example(3), seed=2, kill={5: 20.0})
    assert record["agents"]["5"]["status"] == "dead"
    assert all(record["agents"][j]["status"] == "arrived" for j in ("1", "2", "3", "4"))


# --- determinism (keyed draws, PettingZoo's same-seed test) -----------------------------


@pytest.mark.parametrize(("ex", "dissemination"), [(3, "tree-bfs"), (5, "broadcast"), (1, "broadcast")])
def test_same_seed_same_record(ex: int, dissemination: str) -> None:
    scn = example(ex)
    a = run_inproc(scn, seed=11, dissemination=dissemination)
    b = run_inproc(scn, seed=11, dissemination=dissemination)
    assert comparable(a) == comparable(b)
    assert "wall_s" not in comparable(a)
    c = run_inproc(scn, seed=12, dissemination=dissemination)
    assert comparable(c) != comparable(a)  # the seed matters
