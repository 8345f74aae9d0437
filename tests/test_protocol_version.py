"""The protocol version in the handshake: the world states its own in Start, refuses an agent that states another or none."""

from __future__ import annotations

import msgpack

from auvfleet.agents.config import AgentConfig
from auvfleet.agents.core import AgentCore
from auvfleet.protocol.codec import decode_ack, decode_step, encode
from auvfleet.protocol.messages import PROTOCOL_VERSION, Ack, version_mismatch
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.core import WorldCore
from auvfleet.world.record import build_record

from .conftest import EXAMPLES


def _answer_all_but(w: WorldCore, out, who: int, payload: bytes) -> None:
    for i, data in out:
        w.on_ack(i, payload if i == who else encode(Ack(step=decode_step(data).step, agent=i)))


def test_start_states_the_world_version_and_auvfleet_agents_state_theirs():
    scn = load_scenario(EXAMPLES / "example3.toml")
    w = WorldCore(scn)
    out = w.start()
    start = decode_step(out[0][1]).events[0]
    assert start.type == "start" and start.protocol == PROTOCOL_VERSION == 1
    core = AgentCore(AgentConfig.from_scenario(scn, out[0][0]))
    raw = msgpack.unpackb(core.on_step_bytes(out[0][1]))
    assert raw["protocol"] == PROTOCOL_VERSION  # on the wire, not only a default of the model


def test_an_agent_stating_another_version_is_refused_and_told_why():
    w = WorldCore(load_scenario(EXAMPLES / "example3.toml"))
    out = w.start()
    _answer_all_but(w, out, 3, encode(Ack(step=0, agent=3, protocol=7)))
    why = "protocol version mismatch: agent 3 speaks protocol version 7, the world speaks protocol version 1"
    assert w.vehicles[3].status == "dead" and w.vehicles[3].fault["kind"] == "protocol"
    assert w.vehicles[3].fault["why"] == why
    assert w.rejected_by == {"agent/3/ack": {"protocol version": 1}}
    assert all(w.vehicles[i].status != "dead" for i in (1, 2, 4, 5))  # the others go on
    [(i, data)] = w.refused
    step = decode_step(data)
    assert i == 3 and step.step == 1 and step.events[0].type == "shutdown" and step.events[0].reason == why
    # its answer to the shutdown is not one more refusal
    w.on_ack(3, encode(Ack(step=1, agent=3, protocol=7)))
    assert w.rejected_world == 1


def test_an_agent_that_states_no_version_is_refused():
    w = WorldCore(load_scenario(EXAMPLES / "example1.toml"))
    out = w.start()
    _answer_all_but(w, out, 1, msgpack.packb({"step": 0, "agent": 1, "actions": []}))
    assert "agent 1 did not state its protocol version" in w.vehicles[1].fault["why"]
    assert "the world speaks protocol version 1" in w.vehicles[1].fault["why"]
    assert w.done and build_record(w)["outcome"] == "degraded"


def test_the_version_is_checked_on_the_first_answer_only():
    w = WorldCore(load_scenario(EXAMPLES / "example1.toml"))
    out = w.start()
    w.on_ack(1, encode(Ack(step=0, agent=1)))
    assert w.vehicles[1].fault is None
    ack = decode_ack(msgpack.packb({"step": 5, "agent": 1, "actions": []}))
    assert ack.protocol == PROTOCOL_VERSION and "protocol" not in ack.model_fields_set


def test_version_mismatch_names_both():
    assert version_mismatch(agent_id=2, agent=1) is None
    assert version_mismatch(agent_id=2, agent=3, world=1) == (
        "protocol version mismatch: agent 2 speaks protocol version 3, the world speaks protocol version 1")


def test_auvfleet_agent_told_of_a_mismatch_exits_5_with_the_message(tmp_path):
    """auvfleet's agent process, driven by a stand-in world: it states its version on the wire, and exits 5 when refused."""
    import subprocess
    import sys
    import time

    from auvfleet.protocol import keys
    from auvfleet.protocol.messages import Shutdown, Start, Step
    from auvfleet.protocol.transport import Bus
    from auvfleet.protocol.zenoh_config import free_loopback_port, loopback_endpoint, make_config

    from .conftest import ROOT, pid_alive

    endpoint, fleet = loopback_endpoint(free_loopback_port()), "version-test"
    log = tmp_path / "agent-1.log"
    agent = None
    with Bus(make_config(mode="router", listen=[endpoint])) as bus:
        bus.subscribe(keys.ack_key(fleet, 1), "ack")
        bus.watch_liveliness(keys.agent_token(fleet, 1), "token")
        bus.declare_token(keys.world_token(fleet))
        try:
            agent = subprocess.Popen(
                [sys.executable, "-m", "auvfleet.cli", "agent", str(EXAMPLES / "example1.toml"), "--id", "1",
                 "--connect", endpoint, "--fleet", fleet, "--log-file", str(log)],
                cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            deadline = time.monotonic() + 30

            def next_item(tag):
                while time.monotonic() < deadline:
                    item = bus.inbox.get(timeout=0.5)
                    if item is not None and item.tag == tag:
                        return item
                raise AssertionError(f"no {tag} from the agent")

            next_item("token")  # it is subscribed: step 0 cannot be lost
            start = Step(step=0, agent=1, events=[Start(t=0.0, x=(0.0, 0.0), protocol=PROTOCOL_VERSION)])
            bus.publish(keys.step_key(fleet, 1), encode(start))
            ack = msgpack.unpackb(next_item("ack").payload)
            assert ack["step"] == 0 and ack["protocol"] == PROTOCOL_VERSION
            why = version_mismatch(agent_id=1, agent=1, world=2)
            bus.publish(keys.step_key(fleet, 1), encode(Step(step=1, agent=1, events=[Shutdown(reason=why)])))
            _, err = agent.communicate(timeout=30)
        finally:
            if agent is not None and agent.poll() is None:
                agent.kill()
                agent.wait()
    assert agent.returncode == 5, err
    assert f"refused by the world: {why}" in log.read_text()
    assert not pid_alive(agent.pid)


def test_a_refusal_is_journaled_and_rebuilt():
    from auvfleet.world.replay import rebuild_record
    from auvfleet.world.record import comparable

    w = WorldCore(load_scenario(EXAMPLES / "example3.toml"))
    out = w.start()
    _answer_all_but(w, out, 3, encode(Ack(step=0, agent=3, protocol=2)))
    journal = w.drain_journal()
    w.abort("stopped here")
    journal += w.drain_journal()
    rebuilt = rebuild_record(journal)
    assert rebuilt["agents"]["3"]["fault"]["kind"] == "protocol"
    assert comparable(rebuilt) == comparable(build_record(w))
