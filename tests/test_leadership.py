"""The formation survives its leader (issue 12 item 4): succession by rank, in process.

A leader killed mid-mission is replaced by the next agent of the succession order
within ``takeover_rounds + 1`` rounds and the followers still end near their targets;
a leader cut off by a scenario outage that comes back makes the successors step
down (exactly one leader per round afterwards). The agents learn of the loss only
through their radio; the record lists every change.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auvfleet.agents.config import AgentConfig, hop_depths, nominal_positions, succession_order
from auvfleet.agents.core import AgentCore
from auvfleet.agents.modes import Mode
from auvfleet.agents.role import Role
from auvfleet.agents.formation.graph import components, range_adjacency
from auvfleet.engine import run_inproc
from auvfleet.protocol.codec import decode_ack, decode_frame, encode
from auvfleet.protocol.messages import Fix, Rx, Start, Step, Timer, WaypointFrame
from auvfleet.protocol.scenario import Scenario, ScenarioError, load_scenario

from .conftest import EXAMPLES

EX3 = EXAMPLES / "example3.toml"
LEAD = {"leadership.takeover_rounds": 1}


def ex3(**overrides):
    return load_scenario(EX3, overrides={**LEAD, **overrides})


def leaders_by_round(record: dict, last_k: int) -> dict[int, set[int]]:
    """Who leads after the changes of each stop k, replayed from the record's leadership list."""
    changes = sorted(record["leadership"], key=lambda e: (e["k"], e["t"]))
    leading: set[int] = set()
    out: dict[int, set[int]] = {}
    n = 0
    for k in range(last_k + 1):
        while n < len(changes) and changes[n]["k"] <= k:
            e = changes[n]
            if e["leader"] == e["agent"]:
                leading.add(e["agent"])
            else:
                leading.discard(e["agent"])
            n += 1
        out[k] = set(leading)
    return out


def last_k(record: dict) -> int:
    return max(s["k"] for a in record["agents"].values() for s in a["stops"])


# ---------------------------------------------------------------- the scenario
def test_default_succession_is_followers_by_hop_depth_then_id() -> None:
    scn = ex3()
    depth = hop_depths(scn)
    assert succession_order(scn) == (1, 2, 3, 4, 5)
    assert [depth[i] for i in (2, 3, 4, 5)] == [1, 1, 2, 2]
    given = load_scenario(EX3, overrides={"leadership.succession": [5, 3, 2, 4]})
    assert succession_order(given) == (1, 5, 3, 2, 4)


@pytest.mark.parametrize(
    ("overrides", "says"),
    [
        ({"leadership.succession": [1, 2, 3, 4, 5]}, "the leader 1"),
        ({"leadership.succession": [2, 2, 3]}, "repeated [2]"),
        ({"leadership.succession": [2, 9]}, "unknown [9]"),
        ({"leadership.takeover_rounds": 0}, "takeover_rounds"),
        ({"radio.outages": [{"agent": 7, "from": 1.0, "to": 2.0}]}, "unknown agent 7"),
        ({"radio.outages": [{"agent": 1, "from": 3.0, "to": 2.0}]}, "is before from"),
    ],
)
def test_bad_leadership_and_outages_are_refused(overrides, says) -> None:
    with pytest.raises(ScenarioError, match=re.escape(says)):
        load_scenario(EX3, overrides=overrides)


# ---------------------------------------------------------------- a killed leader
def test_killed_leader_successor_takes_over_and_followers_arrive() -> None:
    rec = run_inproc(ex3(), seed=0, kill={1: 32.0})
    lead = rec["leadership"]
    assert lead[0] == {"k": 0, "t": 0.0, "agent": 1, "leader": 1, "reason": "scenario"}
    dead = [e for e in lead if e["reason"] == "dead"]
    assert [e["agent"] for e in dead] == [1]
    took = [e for e in lead if e["reason"].startswith("takeover")]
    assert took and took[0]["agent"] == 2  # the first of the succession order
    assert took[0]["k"] <= dead[0]["k"] + 1 + 1  # within takeover_rounds + 1 rounds of its last stop
    for i in "2345":
        a = rec["agents"][i]
        assert a["status"] == "arrived" and a["final_error"] <= 3 * rec["mission"]["epsilon"], (i, a["final_error"])


def test_one_leader_per_connected_group_after_the_leader_is_gone() -> None:
    """Without a1, example 3's chevron falls into {2, 4} and {3, 5}: each group has its own leader."""
    scn = ex3()
    rec = run_inproc(scn, seed=0, kill={1: 32.0})
    pos = nominal_positions(scn)
    rest = [n for n, i in enumerate(scn.ids) if i != 1]
    adj = range_adjacency(pos[rest], radio_range=scn.radio.range)
    groups = components([scn.ids[n] for n in rest], adj)
    leaders = leaders_by_round(rec, last_k(rec))[last_k(rec)]
    assert sorted(len(leaders & set(g)) for g in groups) == [1, 1]


def test_takeover_rounds_is_how_long_followers_wait() -> None:
    rec = run_inproc(ex3(**{"leadership.takeover_rounds": 2}), seed=0, kill={1: 32.0})
    dead = next(e for e in rec["leadership"] if e["reason"] == "dead")
    took = [e for e in rec["leadership"] if e["reason"].startswith("takeover")]
    assert took[0]["agent"] == 2 and took[0]["k"] == dead["k"] + 2  # lost for rounds k+1 and k+2
    assert "for 2 rounds" in took[0]["reason"]


def test_the_succession_order_decides_who_takes_over() -> None:
    rec = run_inproc(ex3(**{"leadership.succession": [3, 2, 4, 5]}), seed=0, kill={1: 32.0})
    took = [e for e in rec["leadership"] if e["reason"].startswith("takeover")]
    assert took[0]["agent"] == 3


def test_the_estimate_carries_on_across_the_takeover() -> None:
    """The successor resumes the estimate the leader's last frames carried: n keeps growing."""
    rec = run_inproc(ex3(), seed=0, kill={1: 32.0})
    hist = [(e["k"], e["n"], e["agent"]) for e in rec["estimate"]["history"]]
    took = next(e for e in rec["leadership"] if e["reason"].startswith("takeover"))
    before = max(n for k, n, a in hist if a == 1)
    after = [n for k, n, a in hist if a == took["agent"]]
    assert after and after[0] > before  # not started again from 0
    assert all(b >= a for a, b in zip(after, after[1:]))


def test_without_leadership_a_dead_leader_strands_the_followers() -> None:
    """The baseline (no [leadership] section): the test above can fail."""
    rec = run_inproc(load_scenario(EX3), seed=0, kill={1: 32.0})
    assert "leadership" not in rec
    assert min(rec["agents"][i]["final_error"] for i in "2345") > 3 * rec["mission"]["epsilon"]


@pytest.mark.parametrize(("dissemination", "n_seeds"), [("broadcast", 200), ("tree-bfs", 40)])
def test_killed_leader_over_many_seeds(dissemination: str, n_seeds: int) -> None:
    """Kills at stops 3-17 of 25: a successor within takeover_rounds + 1 rounds; >= 95 % of seeds end within 3 eps."""
    scn = ex3()
    eps = scn.mission.epsilon
    ok = 0
    seeds = range(n_seeds)
    for seed in seeds:
        t_kill = 4.0 * (3 + seed % 15) + 1.0  # just after the leader dived from stop 3 + seed % 15
        rec = run_inproc(scn, seed=seed, kill={1: t_kill}, dissemination=dissemination)
        dead = next(e for e in rec["leadership"] if e["reason"] == "dead")
        took = next(e for e in rec["leadership"] if e["reason"].startswith("takeover"))
        assert took["k"] <= dead["k"] + scn.leadership.takeover_rounds + 1, (seed, rec["leadership"])
        ok += all(rec["agents"][i]["final_error"] <= 3 * eps for i in "2345")
    assert ok >= 0.95 * len(seeds), ok


# ---------------------------------------------------------------- a partition that heals
@pytest.mark.parametrize("dissemination", ["broadcast", "tree-bfs", "tree-mst"])
# seeds on which no link breaks by drift after the outage (example 3's eps = 10 breaks the
# range bound: with seed 2 a3 loses a1 again at stop 12 and, rightly, takes over again);
# re-chosen when the current draws became one block per agent (issue 15)
@pytest.mark.parametrize("seed", [0, 1, 3])
def test_partitioned_leader_comes_back_and_ranks_decide(dissemination: str, seed: int) -> None:
    """a1's radio is out for stops 8 and 9: successors take over, then step down when a1 is heard again."""
    scn = ex3(**{"radio.outages": [{"agent": 1, "from": 31.0, "to": 39.0}]})
    rec = run_inproc(scn, seed=seed, dissemination=dissemination)
    assert rec["radio"]["dropped_outage"] > 0
    assert rec["radio"]["attempts"] == sum(
        v for k, v in rec["radio"].items() if k.startswith("dropped_") or k in ("frames_rx", "in_flight")
    )
    lead = rec["leadership"]
    assert any(e["reason"].startswith("takeover") for e in lead)
    assert any(e["reason"].startswith("step down") for e in lead)
    assert all(e["reason"] != "dead" for e in lead)
    by_k = leaders_by_round(rec, last_k(rec))
    assert len(by_k[9]) > 1 or by_k[9] != {1}  # during the outage someone else leads
    heal = next(e["k"] for e in lead if e["reason"].startswith("step down"))
    for k in range(heal, last_k(rec) + 1):
        assert by_k[k] == {1}, (k, by_k[k])
    for i, a in rec["agents"].items():
        assert a["status"] == "arrived" and a["final_error"] <= 3 * scn.mission.epsilon, (i, a["final_error"])


def test_an_outage_of_a_follower_is_counted_and_it_is_lost() -> None:
    scn = load_scenario(EX3, overrides={"radio.outages": [{"agent": 4, "from": 15.0, "to": 17.0},
                                                          {"agent": 4, "from": 39.0, "to": 41.0}]})
    rec = run_inproc(scn, seed=0)
    assert rec["radio"]["dropped_outage"] > 0
    assert rec["agents"]["4"]["lost_rounds"] == [4, 10]
    plain = run_inproc(load_scenario(EX3), seed=0)
    assert "dropped_outage" not in plain["radio"] and plain["agents"]["4"]["lost_rounds"] == []


def test_a_fault_free_run_with_leadership_flies_the_same_stops() -> None:
    """Nobody is lost in example 3: the [leadership] section changes no stop, only the frames' size."""
    for dissemination in ("broadcast", "tree-mst"):
        a = run_inproc(load_scenario(EX3), seed=3, dissemination=dissemination)
        b = run_inproc(ex3(), seed=3, dissemination=dissemination)
        assert b["leadership"] == [{"k": 0, "t": 0.0, "agent": 1, "leader": 1, "reason": "scenario"}]
        assert a["agents"] == b["agents"] and a["estimate"] == b["estimate"]
        assert b["radio"]["bytes_tx"] > a["radio"]["bytes_tx"]  # the estimate rides along


# ---------------------------------------------------------------- the core alone (radio only)
def _step(core: AgentCore, n: int, *events) -> list:
    ack = decode_ack(core.on_step_bytes(encode(Step(step=n, agent=core.cfg.agent_id, events=list(events)))))
    return ack.actions


def test_core_takes_over_from_silence_alone_and_steps_down_for_rank_0() -> None:
    scn = ex3(**{"comms.hold": 0.0})
    core = AgentCore(AgentConfig.from_scenario(scn, 2))
    assert not core.role.is_leader
    _step(core, 0, Start(t=0.0, x=scn.start(2)))
    assert core.mode is Mode.LISTENING
    # the window closes at stop 0 with no waypoint: a2 (rank 1) takes over at once
    acts = _step(core, 1, Timer(t=2.0, tag="window"))
    kinds = [a.type for a in acts]
    assert "lead" in kinds and core.role.is_leader and core.role.leader_id == 2
    lead = next(a for a in acts if a.type == "lead")
    assert lead.leader == 2 and lead.k == 0
    frames = [decode_frame(a.data) for a in acts if a.type == "tx"]
    assert frames and all(f.origin == 2 and f.basis == 2 for f in frames)
    listen = next(a for a in acts if a.type == "listen")
    assert listen.waypoints is True  # a claimant listens for a higher rank
    # at stop 1, a1's waypoint arrives: a2 steps down and follows a1 again
    _step(core, 2, Fix(t=4.0, x=(10.0, 50.0)))
    wp = WaypointFrame(src=1, origin=1, basis=1, round=2, w=(40.0, 0.0), arrival=8.0, est_n=3,
                       est_mu=(0.0, 0.0), est_sigma=((0.0, 0.0), (0.0, 0.0)))
    acts = _step(core, 3, Rx(t=4.0, src=1, data=encode(wp)))
    lead = [a for a in acts if a.type == "lead"]
    assert len(lead) == 1 and lead[0].leader == 1 and "step down" in lead[0].reason
    assert not core.role.is_leader and core.role.leader_id == 1


def test_core_follower_ignores_a_lower_ranked_claimant() -> None:
    scn = ex3()
    core = AgentCore(AgentConfig.from_scenario(scn, 4))
    _step(core, 0, Start(t=0.0, x=scn.start(4)))
    claim = WaypointFrame(src=3, origin=3, basis=3, round=1, w=(10.0, -50.0), arrival=4.0)
    acts = _step(core, 1, Rx(t=0.0, src=3, data=encode(claim)))
    assert core.mode is Mode.LISTENING and core.role.leader_id == 1 and not [a for a in acts if a.type == "dive"]
    real = WaypointFrame(src=1, origin=1, basis=1, round=1, w=(20.0, 0.0), arrival=4.0)
    _step(core, 2, Rx(t=0.0, src=1, data=encode(real)))
    assert core.mode in (Mode.HOLDING, Mode.DIVING)
    np.testing.assert_allclose(core.plan.waypoint, (20.0 - 100.0, 100.0))


def test_without_leadership_a_claimant_waypoint_is_rejected() -> None:
    scn = load_scenario(EX3)
    core = AgentCore(AgentConfig.from_scenario(scn, 4))
    _step(core, 0, Start(t=0.0, x=scn.start(4)))
    claim = WaypointFrame(src=3, origin=3, basis=3, round=1, w=(10.0, -50.0), arrival=4.0)
    _step(core, 1, Rx(t=0.0, src=3, data=encode(claim)))
    assert core.rejected == 1 and core.mode is Mode.LISTENING


def test_the_estimate_rides_along_only_within_the_frame_budget() -> None:
    """A budget that fits the waypoint but not the estimate: waypoints still go out, without it."""
    plain = run_inproc(load_scenario(EX3), seed=0)
    lead = run_inproc(ex3(), seed=0)
    n_tx = plain["radio"]["frames_tx"]
    wp_plain = len(encode(WaypointFrame(src=1, origin=1, basis=1, round=9, w=(123.456, -7.25), arrival=36.0,
                                        acked_to=8, acked=[b"\x1f"] * 4)))
    budget = wp_plain + 40  # the estimate adds about 80 bytes
    tight = run_inproc(ex3(**{"radio.max_frame_bytes": budget}), seed=0)
    assert tight["radio"]["dropped_length"] == plain["radio"]["dropped_length"] == 0
    assert tight["agents"] == lead["agents"] == plain["agents"]
    assert tight["radio"]["bytes_tx"] == plain["radio"]["bytes_tx"] < lead["radio"]["bytes_tx"]
    assert tight["radio"]["frames_tx"] == n_tx


def test_the_run_summary_says_who_took_over(tmp_path) -> None:
    from auvfleet.cli.common import out
    from auvfleet.cli.run import _print_summary

    rec = run_inproc(ex3(), seed=0, kill={1: 32.0})
    with out.capture() as cap:
        _print_summary(rec, tmp_path)
    line = next(s for s in cap.get().splitlines() if s.startswith("leadership:"))
    assert "a1 dead" in line and "a2 took over" in line
    with out.capture() as cap:
        _print_summary(run_inproc(load_scenario(EX3), seed=0), tmp_path)
    assert "leadership:" not in cap.get()


def grid_around_the_leader(**leadership) -> Scenario:
    """A 3 x 3 grid, 60 m apart, led from its centre: without a1 the ring is still connected."""
    import tomllib

    from auvfleet.protocol.scenario import parse_scenario

    data = tomllib.loads(EX3.read_text())
    offsets = [(x, y) for x in (-60.0, 0.0, 60.0) for y in (-60.0, 0.0, 60.0) if (x, y) != (0.0, 0.0)]
    data["agents"] = [{"id": 1, "role": "leader"}] + [{"id": i + 2, "offset": list(c)} for i, c in enumerate(offsets)]
    data["name"] = "grid3"
    data["leadership"] = {"takeover_rounds": 1, **leadership}
    return parse_scenario(data)


def test_a_successors_tree_leaves_out_the_leader_presumed_lost() -> None:
    scn = grid_around_the_leader()
    for tree in ("tree-bfs", "tree-mst"):
        cfg = AgentConfig.from_scenario(scn, 5, dissemination=tree)
        s = succession_order(scn)[1]
        role = Role.rooted_at(cfg, s)
        parents = role.tree_parent
        assert 1 not in parents and set(parents) == set(scn.ids) - {1}  # a tree of the ring without a1
        assert [j for j, p in parents.items() if p is None] == [s]
        assert all(p is None or p in parents for p in parents.values())
        assert Role.rooted_at(cfg, 1) == Role.initial(cfg)


@pytest.mark.parametrize("dissemination", ["broadcast", "tree-bfs", "tree-mst"])
def test_a_connected_formation_has_one_leader_after_a_kill(dissemination: str) -> None:
    """Trees rooted at the successor over the agents still there: no subtree is cut off behind the dead leader."""
    scn = grid_around_the_leader()
    for seed in range(5):
        rec = run_inproc(scn, seed=seed, kill={1: 33.0}, dissemination=dissemination)
        by_k = leaders_by_round(rec, last_k(rec))
        dead = next(e for e in rec["leadership"] if e["reason"] == "dead")
        # (a follower that lost a tree link may claim the lead before; ranks settle it)
        for k in range(dead["k"] + 2, last_k(rec) + 1):
            assert len(by_k[k]) == 1 and 1 not in by_k[k], (seed, k, by_k[k], rec["leadership"])


def test_a_successor_that_dies_too_is_succeeded_in_turn() -> None:
    """a1 and then a2 killed in example 3: {3, 5} and {4} (a2's group without it) each end with one leader."""
    rec = run_inproc(ex3(), seed=0, kill={1: 21.0, 2: 45.0})
    dead = [e["agent"] for e in rec["leadership"] if e["reason"] == "dead"]
    assert dead == [1, 2]
    leaders = leaders_by_round(rec, last_k(rec))[last_k(rec)]
    assert leaders == {3, 4}
    for i in "345":
        assert rec["agents"][i]["final_error"] <= 3 * rec["mission"]["epsilon"], (i, rec["agents"][i]["final_error"])


def test_core_follower_tells_a_lower_ranked_claimant_who_leads_once_a_round() -> None:
    scn = ex3()
    core = AgentCore(AgentConfig.from_scenario(scn, 4))
    _step(core, 0, Start(t=0.0, x=scn.start(4)))
    real = WaypointFrame(src=1, origin=1, basis=1, round=1, w=(20.0, 0.0), arrival=4.0)
    _step(core, 1, Rx(t=0.0, src=1, data=encode(real)))
    claim = WaypointFrame(src=3, origin=3, basis=3, round=1, w=(10.0, -50.0), arrival=4.0)
    acts = _step(core, 2, Rx(t=0.0, src=3, data=encode(claim)), Rx(t=0.0, src=3, data=encode(claim)))
    told = [a for a in acts if a.type == "tx"]
    assert len(told) == 1 and told[0].dst == 3  # once, to the claimant
    answer = decode_frame(told[0].data)
    assert (answer.origin, answer.src, answer.basis, answer.round) == (1, 4, 4, 1)
    np.testing.assert_allclose(answer.w, (20.0 - 100.0, 100.0))  # W^4, on its own basis
    # and the claimant, hearing it, steps down for a1
    claimant = AgentCore(AgentConfig.from_scenario(scn, 3))
    claimant._set_role(3)
    _step(claimant, 0, Start(t=0.0, x=scn.start(3)))
    acts = _step(claimant, 1, Rx(t=0.0, src=4, data=told[0].data))
    assert [a.leader for a in acts if a.type == "lead"] == [1] and claimant.role.leader_id == 1


@settings(max_examples=25, deadline=None, derandomize=True)
@given(
    order=st.permutations([2, 3, 4, 5]),
    stop=st.integers(min_value=2, max_value=15),
    dissemination=st.sampled_from(["broadcast", "tree-bfs", "tree-mst"]),
    seed=st.integers(min_value=0, max_value=10_000),
)
def test_any_succession_order_ends_with_one_leader_per_connected_group(order, stop, dissemination, seed) -> None:
    scn = ex3(**{"leadership.succession": list(order)})
    rec = run_inproc(scn, seed=seed, kill={1: 4.0 * stop + 1.0}, dissemination=dissemination)
    # {2, 4} and {3, 5}: example 3's chevron without a1
    leaders = leaders_by_round(rec, last_k(rec))[last_k(rec)]
    assert sorted(len(leaders & g) for g in ({2, 4}, {3, 5})) == [1, 1], (rec["leadership"])
    assert all(rec["agents"][i]["final_error"] <= 3 * scn.mission.epsilon for i in "2345")
