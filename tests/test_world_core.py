"""The world core driven by hand: timers within one instant (patience order, cancellation), the receive filter, gathering.

Drives :class:`world.core.WorldCore` directly with hand-written acks, so what the
world hands each agent is observed batch by batch.
"""

from __future__ import annotations

from pathlib import Path

from auvfleet.protocol.codec import decode_step, encode
from auvfleet.protocol.messages import Ack, CancelTimer, SetTimer, Tx
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.core import Outgoing, WorldCore

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def started() -> tuple[WorldCore, list[Outgoing], dict[int, float]]:
    w = WorldCore(load_scenario(EXAMPLES / "example3.toml"))
    out = w.start()
    return w, out, {i: decode_step(data).events[0].t for i, data in out}


def answer(w: WorldCore, out: list[Outgoing], actions: dict[int, list]) -> None:
    for i, data in out:
        w.on_ack(i, encode(Ack(step=decode_step(data).step, agent=i, actions=actions.get(i, []))))


def events(out: list[Outgoing]) -> dict[int, list[tuple[str, object]]]:
    """agent -> [(event type, timer tag or frame source)] of one batch."""
    return {
        i: [(e.type, getattr(e, "tag", getattr(e, "src", None))) for e in decode_step(data).events]
        for i, data in out
    }


def test_end_of_instant_timers_fire_in_patience_order_each_after_the_radio_before_it() -> None:
    w, out, t = started()
    answer(w, out, {
        2: [SetTimer(at=t[2], tag="slow", patience=2)],
        3: [SetTimer(at=t[3], tag="quick", patience=0)],
        4: [SetTimer(at=t[4], tag="middle", patience=1)],
    })
    out = w.advance()
    assert events(out) == {3: [("timer", "quick")]}
    answer(w, out, {3: [Tx(dst=None, data=b"hello")]})
    # agent 3's frame reaches everyone in range before the next timer group fires
    out = w.advance()
    heard = events(out)
    assert heard and all(evs == [("rx", 3)] for evs in heard.values())
    answer(w, out, {})
    out = w.advance()
    assert events(out) == {4: [("timer", "middle")]}
    answer(w, out, {})
    out = w.advance()
    assert events(out) == {2: [("timer", "slow")]}
    assert all(v.t_surfaced == w.t for v in w.vehicles.values())  # all at the one instant t0


def test_a_cancelled_timer_does_not_fire_and_one_set_after_the_cancel_does() -> None:
    w, out, t = started()
    answer(w, out, {2: [
        SetTimer(at=t[2] + 0.5, tag="tick"), SetTimer(at=t[2] + 1.0, tag="flush"), SetTimer(at=t[2] + 1.0, tag="window"),
    ]})
    out = w.advance()
    assert events(out) == {2: [("timer", "tick")]}
    answer(w, out, {2: [CancelTimer(tag="flush"), SetTimer(at=t[2] + 1.0, tag="flush")]})
    out = w.advance()
    assert events(out) == {2: [("timer", "window"), ("timer", "flush")]}


def test_without_the_cancel_both_timers_fire() -> None:
    w, out, t = started()
    answer(w, out, {2: [SetTimer(at=t[2] + 1.0, tag="flush"), SetTimer(at=t[2] + 1.0, tag="flush")]})
    out = w.advance()
    assert events(out) == {2: [("timer", "flush"), ("timer", "flush")]}


def test_a_frame_the_receiver_does_not_listen_to_is_counted_delivered_but_costs_no_step() -> None:
    from auvfleet.protocol.messages import Listen, ReportEntry, ReportFrame, WaypointFrame

    w, out, t = started()
    wp = encode(WaypointFrame(src=1, origin=1, basis=1, round=1, w=(10.0, 0.0), arrival=10.0))
    rep = encode(ReportFrame(src=1, entries=[ReportEntry(origin=1, round=1, w_bar=(0.0, 0.0), dt=4.0)]))
    # example 3's chevron at range 90 m: 1 hears 2 and 3; 2 hears 1 and 4
    answer(w, out, {
        1: [Tx(dst=None, data=wp), Tx(dst=None, data=rep)],
        3: [Listen(reports=True, report_srcs=[4, 5])],    # reports only from 4 and 5
        4: [Listen(waypoints=False, reports=False)],      # hears neither
    })
    out = w.advance()
    got = events(out)
    assert got == {2: [("rx", 1), ("rx", 1)], 3: [("rx", 1)]}  # 2 has no filter; 3 drops 1's report
    answer(w, out, {2: [Tx(dst=None, data=wp)]})
    got = events(w.advance())
    assert got == {1: [("rx", 2)]}  # 4 heard it too, but costs no step
    radio = w.relay.counters
    assert radio.frames_rx == 6 and radio.rx_filtered == 2
    assert radio.outcomes() == radio.attempts


def test_the_receive_filter_changes_nothing_but_the_steps(monkeypatch) -> None:
    """Agents filter only what they would ignore: the record is the same without the filter."""
    import copy

    from auvfleet.agents.core import AgentCore
    from auvfleet.engine import run_inproc
    from auvfleet.world.record import comparable

    def run(path: Path, dissemination: str | None = None) -> dict:
        rec = copy.deepcopy(comparable(run_inproc(load_scenario(path), dissemination=dissemination)))
        return rec

    monkeypatch.setattr(AgentCore, "gather", False)  # Listen also carries the gather: compared apart below
    for path, diss in [(EXAMPLES / "example5.toml", "broadcast"), (EXAMPLES / "example3.toml", "tree-bfs"),
                       (Path(__file__).parent / "data" / "stress.toml", None)]:
        filtered = run(path, diss)
        with monkeypatch.context() as m:
            m.setattr(AgentCore, "_listen_update", lambda self: None)
            unfiltered = run(path, diss)
        if diss == "broadcast" or diss is None:
            assert filtered["mission"]["steps"] < unfiltered["mission"]["steps"]
            assert filtered["radio"]["rx_filtered"] > 0
        for rec in (filtered, unfiltered):
            rec["radio"].pop("rx_filtered")
            rec["mission"].pop("steps")
            rec["mission"].pop("batches")
        assert filtered == unfiltered, path.name


def line_surfaced(*, gather: list[int], waypoints: bool = False) -> tuple[WorldCore, list[Outgoing]]:
    """Three agents on a line (1 -- 2 -- 3, 40 m apart, range 60 m) all surfacing at t = 4.

    Agent 2 asks to gather the reports of ``gather`` and does not listen to waypoints
    (what a diving follower tells the radio). Returns the first batch at t = 4.
    """
    from auvfleet.protocol.messages import Dive, Listen
    from auvfleet.protocol.scenario import parse_scenario

    scn = parse_scenario({
        "name": "line3", "seed": 0,
        "mission": {"t0": 0.0, "t_target": 40.0, "epsilon": 10.0, "gamma": 2.5, "u_max": 20.0, "start": [0.0, 0.0],
                    "target": [100.0, 0.0]},
        "radio": {"range": 60.0},
        "agents": [{"id": 1, "role": "leader"}, {"id": 2, "offset": [40.0, 0.0]}, {"id": 3, "offset": [80.0, 0.0]}],
    }, source="line3")
    w = WorldCore(scn)
    out = w.start()
    dive = [Dive(u=(0.0, 0.0), until=4.0)]
    answer(w, out, {1: dive, 2: [Listen(waypoints=waypoints, gather=gather), *dive], 3: dive})
    return w, w.advance()


def test_a_gathering_agent_gets_its_fix_with_its_childrens_reports_in_one_step() -> None:
    from auvfleet.protocol.messages import ReportEntry, ReportFrame, WaypointFrame

    w, out = line_surfaced(gather=[3])
    assert w.t == 4.0
    assert events(out) == {1: [("fix", None)], 3: [("fix", None)]}  # 2's fix waits for 3's report
    wp = encode(WaypointFrame(src=1, origin=1, basis=1, round=1, w=(10.0, 0.0), arrival=8.0))
    rep = encode(ReportFrame(src=3, entries=[ReportEntry(origin=3, round=1, w_bar=(0.0, 0.0), dt=4.0)]))
    answer(w, out, {1: [Tx(dst=None, data=wp)], 3: [Tx(dst=None, data=rep)]})
    out = w.advance()
    # one step: the fix, then the frames in the order they arrived; the waypoint is not
    # filtered, since agent 2 has not seen its fix yet
    assert events(out) == {2: [("fix", None), ("rx", 1), ("rx", 3)]}
    assert w.relay.counters.rx_filtered == 0


def test_a_gather_that_cannot_complete_is_handed_over_when_the_radio_is_quiet_before_any_timer() -> None:
    from auvfleet.protocol.messages import WaypointFrame

    w, out = line_surfaced(gather=[3])
    wp = encode(WaypointFrame(src=1, origin=1, basis=1, round=1, w=(10.0, 0.0), arrival=8.0))
    answer(w, out, {1: [Tx(dst=None, data=wp), SetTimer(at=4.0, tag="flush", patience=0)]})  # 3 says nothing
    out = w.advance()
    assert events(out) == {2: [("fix", None), ("rx", 1)]}  # 3's report never came: released, still at t = 4
    assert w.t == 4.0
    answer(w, out, {})
    assert events(w.advance()) == {1: [("timer", "flush")]}


def test_without_a_gather_the_fix_comes_at_once_and_the_mode_filter_applies() -> None:
    from auvfleet.protocol.messages import WaypointFrame

    w, out = line_surfaced(gather=[])
    assert events(out) == {1: [("fix", None)], 2: [("fix", None)], 3: [("fix", None)]}
    wp = encode(WaypointFrame(src=1, origin=1, basis=1, round=1, w=(10.0, 0.0), arrival=8.0))
    answer(w, out, {1: [Tx(dst=None, data=wp)]})
    assert w.advance() == []  # 2 filters the waypoint: no step for it
    assert w.relay.counters.rx_filtered == 1


def test_gathering_changes_no_outcome_and_saves_steps(monkeypatch) -> None:
    """The same events in the same order in fewer steps: every agent, stop and estimate is the same.

    Only the step and batch counts change, and the bytes: the leader's receipt is
    stamped when its waypoint leaves, which with gathering is after the whole round's
    reports, so fewer reports are re-sent. Frames sent and delivered are the same.
    """
    import copy

    from auvfleet.agents.core import AgentCore
    from auvfleet.engine import run_inproc
    from auvfleet.world.record import comparable

    def run(path: Path, dissemination: str | None = None) -> dict:
        return copy.deepcopy(comparable(run_inproc(load_scenario(path), dissemination=dissemination)))

    for path, diss in [(EXAMPLES / "example5.toml", "broadcast"), (EXAMPLES / "example3.toml", "tree-mst"),
                       (EXAMPLES / "example4.toml", "tree-bfs"), (Path(__file__).parent / "data" / "stress.toml", None)]:
        gathered = run(path, diss)
        with monkeypatch.context() as m:
            m.setattr(AgentCore, "gather", False)
            apart = run(path, diss)
        g, a = gathered["mission"], apart["mission"]
        if path.name == "stress.toml":  # latency: nothing arrives at the instant of surfacing
            assert g["steps"] <= a["steps"]
        else:
            assert g["steps"] < a["steps"], path.name
        assert gathered["radio"]["bytes_tx"] <= apart["radio"]["bytes_tx"], path.name
        for rec in (gathered, apart):
            for key in ("steps", "batches"):
                rec["mission"].pop(key)
            for key in ("bytes_tx", "bytes_rx", "rx_filtered"):
                rec["radio"].pop(key)
        assert gathered == apart, path.name


def test_the_mission_loop_imports_nothing():
    """What the world and agent processes import at start-up covers the mission: an import
    in the loop (numpy.random at the first draw was one) costs the timed mission ~5 ms."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    code = (
        "import sys\n"
        "import auvfleet.world.shell, auvfleet.agents.shell\n"
        "from auvfleet.engine import run_inproc\n"
        "from auvfleet.protocol.scenario import load_scenario\n"
        "from auvfleet.agents.config import AgentConfig\n"
        "from auvfleet.agents.core import AgentCore\n"
        "from auvfleet.world.core import WorldCore\n"
        "scns = [load_scenario(f'examples/{n}.toml') for n in ('example1', 'example5')]\n"
        "for s in scns:  # what each process does before its mission\n"
        "    WorldCore(s, transport='zenoh')\n"
        "    [AgentCore(AgentConfig.from_scenario(s, i), pid=1) for i in s.ids]\n"
        "before = set(sys.modules)\n"
        "for s in scns:\n"
        "    run_inproc(s)\n"
        "print(sorted(set(sys.modules) - before))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    # nothing at all: the record module (built after the mission) is loaded with world.shell,
    # which maps the record's outcome to the process's exit code
    assert out.stdout.strip() == "[]"


def test_an_agent_shut_down_before_its_first_fix_finishes_stopped_without_a_stop():
    """A run aborted during the readiness handshake (Ctrl-C at start-up) shuts agents down before
    any fix: each finishes "stopped" with no stop record (it used to fail an assertion, exit 1)."""
    from auvfleet.agents.config import AgentConfig
    from auvfleet.agents.core import AgentCore
    from auvfleet.agents.modes import Mode
    from auvfleet.protocol.codec import decode_ack, encode
    from auvfleet.protocol.messages import Finish, Shutdown, StopRecord, Step

    s = load_scenario(EXAMPLES / "example3.toml")
    for i in s.ids:
        core = AgentCore(AgentConfig.from_scenario(s, i), pid=1)
        ack = decode_ack(core.on_step_bytes(encode(Step(step=0, agent=i, events=[Shutdown(reason="aborted")]))))
        finishes = [a for a in ack.actions if isinstance(a, Finish)]
        assert [f.status for f in finishes] == ["stopped"]
        assert not any(isinstance(a, StopRecord) for a in ack.actions)
        assert core.mode is Mode.STOPPED and core.shutdown_received
