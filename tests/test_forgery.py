"""Forgeries plain mode cannot stop are visible in the record (issue 24, rows 4-5): in process, sans-IO.

A forged Ack for agent 2's pending dive step is given to the world before agent 2's own
(as when the agent is stopped for a moment and an outsider answers for it); the agent's
own Ack then arrives late and differs: counted ("conflicting ack"), agent 2 ``diverged``,
the run ``degraded``. A forged Ack without its timers, the agent's own lost, leaves the
agent alive but stuck at the surface: ``stalled``. On the code before issue 24 all three
records said ``complete``.
"""

from __future__ import annotations

from auvfleet.engine import build_agents, run_inproc
from auvfleet.protocol.codec import decode_ack, encode
from auvfleet.protocol.messages import Ack, Dive, Fix, Step
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.core import WorldCore
from auvfleet.world.record import build_record, comparable, exit_code
from auvfleet.world.replay import rebuild_record

from .conftest import EXAMPLES


def _fly(*, forged_actions, own: str, nth_dive: int = 5, agent: int = 2) -> tuple[dict, list]:
    """Example 3 in process; agent ``agent``'s ``nth_dive`` answer replaced by a forged Ack.

    ``own``: what becomes of the agent's own ack: "late" (given to the world after the
    next advance) or "lost". Returns the record and the journal.
    """
    scn = load_scenario(EXAMPLES / "example3.toml")
    world = WorldCore(scn)
    agents = build_agents(scn, strategy=scn.strategy, dissemination=scn.dissemination)
    out = world.start()
    dives, held, forged = 0, [], False
    journal: list = []
    while True:
        for i, data in out:
            if world.vehicles[i].status == "dead":
                continue
            ack = agents[i].on_step_bytes(data)
            if i == agent and not forged:
                mine = decode_ack(ack)
                dive = [a for a in mine.actions if a.type == "dive"]
                dives += bool(dive)
                if dive and dives == nth_dive:
                    forged = True
                    world.on_ack(i, encode(Ack(step=mine.step, agent=i, actions=forged_actions(scn, dive[0]),
                                               pid=mine.pid)))
                    held.append(ack)
                    continue
            world.on_ack(i, ack)
        if held and own == "late" and world.ready:
            world.on_ack(agent, held.pop())
        journal.extend(world.drain_journal())
        if world.done:
            break
        out = world.advance()
    journal.extend(world.drain_journal())
    return build_record(world), journal


def _saturating(scn, dive):
    return [Dive(u=[4 * scn.mission.u_max, 0.0], until=dive.until)]


def test_a_forged_ack_then_the_agents_own_is_a_conflict_and_the_agent_diverged():
    rec, journal = _fly(forged_actions=_saturating, own="late")
    a2 = rec["agents"]["2"]
    assert a2["fault"]["kind"] == "diverged", a2["fault"]
    assert "two different acks for step" in a2["fault"]["why"]
    assert rec["rejections"]["by_key"] == {"agent/2/ack": {"conflicting ack": 1}}
    assert a2["world_saturated"] == 1  # the forged dive was cut to u_max, as before
    assert rec["outcome"] == "degraded" and exit_code(rec["outcome"]) == 3
    # the journal has it: a rebuilt record says the same
    assert comparable(rebuild_record(journal)) == comparable(rec)


def test_a_forged_ack_without_timers_leaves_the_agent_stalled():
    rec, journal = _fly(forged_actions=lambda scn, dive: [], own="lost")
    a2 = rec["agents"]["2"]
    assert a2["fault"]["kind"] == "stalled", a2["fault"]
    assert a2["stalled"]["since"] < a2["stalled"]["t"] and "without a dive" in a2["stalled"]["why"]
    assert a2["status"] == "incomplete"
    assert rec["outcome"] == "degraded"
    assert comparable(rebuild_record(journal)) == comparable(rec)


def test_stuck_and_conflicting_both_show():
    """The agent's own ack late after a forged one without timers: diverged (first), and stalled."""
    rec, _ = _fly(forged_actions=lambda scn, dive: [], own="late")
    a2 = rec["agents"]["2"]
    assert a2["fault"]["kind"] == "diverged"
    assert a2["stalled"] is not None
    assert rec["outcome"] == "degraded"


def test_the_same_ack_twice_is_a_duplicate_not_a_conflict():
    """An agent answering a re-sent step sends the same bytes: no rejection, no fault."""
    scn = load_scenario(EXAMPLES / "example1.toml")
    world = WorldCore(scn)
    agents = build_agents(scn, strategy=scn.strategy, dissemination=scn.dissemination)
    out = world.start()
    while not world.done:
        for i, data in out:
            ack = agents[i].on_step_bytes(data)
            world.on_ack(i, ack)
            world.on_ack(i, agents[i].on_step_bytes(data))  # the re-sent step, answered again
        if not world.done:
            out = world.advance()
    rec = build_record(world)
    assert rec["rejected_inputs"] == 0 and rec["outcome"] == "complete"
    assert comparable(rec) == comparable(run_inproc(scn))


def _step_to(world, agent: int, number: int) -> bytes:
    v = world.vehicles[agent]
    return encode(Step(step=number, agent=agent, events=[Fix(t=v.clock.local(world.t), x=[0.0, 0.0])]))


def test_a_forged_step_the_agent_would_take_says_so():
    scn = load_scenario(EXAMPLES / "example3.toml")
    world = WorldCore(scn)
    world.start()
    v = world.vehicles[2]
    world.on_forged_step(2, "agent/2/step", _step_to(world, 2, v.outstanding + 1))
    first = world.rejections[-1]
    assert first["reason"] == "not from the world"
    assert "may act on it" in first["why"] and "refuses it too" not in first["why"]
    assert v.fault["kind"] == "diverged" and "forged step" in v.fault["why"]
    # one it would refuse (an old number, or junk) is said to be refused, and is no fault
    w = WorldCore(scn)
    w.start()
    w.on_forged_step(3, "agent/3/step", _step_to(w, 3, 10**6))
    w.on_forged_step(3, "agent/3/step", b"\x00junk")
    assert all("refuses it too" in r["why"] for r in w.rejections[-2:])
    assert w.vehicles[3].fault is None


def test_the_agent_counts_a_second_different_step_with_the_same_number():
    scn = load_scenario(EXAMPLES / "example3.toml")
    world = WorldCore(scn)
    agents = build_agents(scn, strategy=scn.strategy, dissemination=scn.dissemination)
    out = dict(world.start())
    a2 = agents[2]
    a2.on_step_bytes(out[2])
    assert a2.rejected == 0
    a2.on_step_bytes(out[2])  # the world's re-send: the same bytes
    assert a2.rejected == 0
    forged = _step_to(world, 2, 0)
    a2.on_step_bytes(forged)
    assert a2.rejected == 1 and "differs from the step 0 already answered" in a2.log[-1]


def test_undisturbed_examples_have_no_stall_key():
    for path in sorted(EXAMPLES.glob("*.toml")):
        rec = run_inproc(load_scenario(path))
        assert all("stalled" not in a for a in rec["agents"].values()), path
        assert rec["outcome"] == "complete", (path, rec["outcome"])
