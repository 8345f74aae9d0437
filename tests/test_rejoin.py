"""An agent can come back (issue 12, item 5): frozen past its lease and resumed, or restarted.

The world re-admits an agent whose liveliness token reappears after it was counted dead:
it hands it a Resync (its vehicle's fix, its clock, the fleet's round), and the agent
rejoins at the next waypoint it hears. The record keeps the fault (the run is
``degraded``) and says ``restarts`` and ``rejoins``.
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from auvfleet.engine import run_inproc
from auvfleet.protocol.codec import decode_step, encode
from auvfleet.protocol.messages import Resync, Step
from auvfleet.protocol.scenario import load_scenario

from .conftest import EXAMPLES, ROOT, pid_alive

EX3 = EXAMPLES / "example3.toml"


# ----------------------------------------------------------------- in process (sans-IO)
@pytest.mark.parametrize("how", ["resume", "restart"])
def test_an_agent_back_within_a_round_flies_on_as_if_nothing_happened(how):
    """Killed at t = 30 during the dive to stop 8, back at t = 31 before it surfaced: the
    world resynchronises it at its surfacing, and it ends where the undisturbed agent does."""
    scn = load_scenario(EX3)
    base = run_inproc(scn)
    rec = run_inproc(scn, kill={3: 30.0}, revive={3: (31.0, how)})
    a3 = rec["agents"]["3"]
    assert rec["outcome"] == "degraded" and a3["fault"]["kind"] == "vanished"
    assert a3["restarts"] == 1 and [r["k"] for r in a3["rejoins"]] == [8]
    assert a3["status"] == base["agents"]["3"]["status"] == "arrived"
    resync = [s for s in a3["stops"] if s.get("resync")]
    assert [s["k"] for s in resync] == [8] and resync[0]["drift"] is None and resync[0]["u"] is None
    # the same vehicle, the same currents, the waypoints of the same leader: the same end
    assert a3["final_error"] == pytest.approx(base["agents"]["3"]["final_error"], abs=1e-9)
    assert [s["k"] for s in a3["stops"]] == [s["k"] for s in base["agents"]["3"]["stops"]]
    for i in "1245":  # nobody else noticed
        assert rec["agents"][i]["stops"] == base["agents"][i]["stops"]


def test_an_agent_gone_for_four_rounds_drifts_and_navigates_alone_to_the_end():
    scn = load_scenario(EX3)
    rec = run_inproc(scn, kill={3: 30.0}, revive={3: (45.0, "restart")})
    a3 = rec["agents"]["3"]
    (back,) = a3["rejoins"]
    assert back["k"] == 11 and back["t"] == 44.0
    # it finished its dive (stop 8 at t = 32) and drifted, surfaced, with that dive's current
    stop8_x = run_inproc(scn)["agents"]["3"]["stops"][8]["x"]
    current = run_inproc(scn)["agents"]["3"]["stops"][8]["current"]
    expected = [stop8_x[d] + current[d] * (44.0 - 32.0) for d in range(2)]
    assert back["x"] == pytest.approx(expected, abs=1e-9)  # (no GPS noise in example 3)
    ks = [s["k"] for s in a3["stops"]]
    assert ks[ks.index(11) - 1] == 7 and ks[-1] == 25  # stops 8-10 never happened for it
    # three rounds behind and out of range: lost at first, it flies to its slot of the
    # formation's line (eq. 2.37) each round, until it hears waypoints again, and arrives
    lost, rejoined = a3["lost_rounds"], a3["rejoined_rounds"]
    assert lost and lost[0] == 11 and lost == list(range(11, lost[-1] + 1))
    assert rejoined == [lost[-1] + 1] and lost[-1] + 1 < 25
    assert a3["status"] == "arrived" and a3["final_error"] < 2 * scn.mission.epsilon
    slots = [s for s in a3["stops"] if lost[0] < s["k"] <= lost[-1] + 1]
    line = _line(scn, 3)
    for s in slots:  # each dive of its lost rounds aimed at the line's stop
        assert s["waypoint"] == pytest.approx(line(s["k"]), abs=1e-9)


def _line(scn, agent: int):
    """Agent ``agent``'s slot of the formation's ideal line at stop i (eq. 2.37)."""
    from auvfleet.agents.config import AgentConfig

    cfg = AgentConfig.from_scenario(scn, agent)
    x0, xt, n = np.asarray(cfg.x_0, float), np.asarray(cfg.x_target, float), cfg.schedule.n_waypoints
    return lambda i: list(x0 + (i / n) * (xt - x0))


@pytest.mark.parametrize("agent", [2, 4, 5])
def test_a_follower_back_after_rounds_away_comes_back_within_range_and_arrives(agent):
    """Gone from t = 16 s to 23 s (rounds 4 and 5 missed), each follower of example 3, the
    leaves behind a relay included, is back in the formation and arrives."""
    scn = load_scenario(EX3)
    rec = run_inproc(scn, kill={agent: 16.0}, revive={agent: (23.0, "resume")})
    a = rec["agents"][str(agent)]
    assert [r["k"] for r in a["rejoins"]] == [5]
    assert a["status"] == "arrived" and len(a["lost_rounds"]) <= 2
    assert a["final_error"] < 2 * scn.mission.epsilon
    assert {i: x["status"] for i, x in rec["agents"].items()} == dict.fromkeys("12345", "arrived")


def test_the_line_plan_puts_the_next_waypoint_on_the_ideal_line_and_the_last_on_the_target():
    from auvfleet.agents.config import AgentConfig
    from auvfleet.agents.planner import Planner

    scn = load_scenario(EX3)
    cfg = AgentConfig.from_scenario(scn, 4)
    planner = Planner(cfg, lambda line: None)
    sch, line = cfg.schedule, _line(scn, 4)
    for k in (0, 7, sch.n_waypoints - 1):
        plan = planner.line_plan(k=k, t=sch.time(k) + 2.0)
        assert plan.round == k + 1 and plan.arrival == sch.time(k + 1)
        assert list(plan.waypoint) == pytest.approx(line(k + 1), abs=1e-12)
        assert plan.final == (k + 1 == sch.last_stop)
    # surfaced after stop 8's time: stop 8 is skipped, the plan is for stop 9's time and place
    plan = planner.line_plan(k=7, t=sch.time(8) + 0.5)
    assert plan.arrival == sch.time(9) and list(plan.waypoint) == pytest.approx(line(9), abs=1e-12)


def test_a_resync_restarts_the_step_sequence_and_an_unexpected_one_is_ignored_once_finished():
    from auvfleet.agents.config import AgentConfig
    from auvfleet.agents.core import AgentCore
    from auvfleet.agents.modes import Mode

    scn = load_scenario(EX3)
    core = AgentCore(AgentConfig.from_scenario(scn, 3, strategy="h1", dissemination="broadcast"))
    ack = core.on_step_bytes(encode(Step(step=17, agent=3, events=[Resync(t=40.0, x=(100.0, -20.0), k=10)])))
    assert ack is not None and core.mode is Mode.LISTENING and core.k == 10
    assert core.on_step_bytes(encode(Step(step=18, agent=3, events=[Resync(t=40.0, x=(0.0, 0.0), k=10)]))) is not None
    assert core.on_step_bytes(encode(Step(step=25, agent=3, events=[Resync(t=44.0, x=(0.0, 0.0), k=11)]))) is not None
    assert core.k == 11
    assert decode_step(encode(Step(step=0, agent=3, events=[Resync(t=1.0, x=(1.0, 2.0), k=0)]))).events[0].k == 0


# ----------------------------------------------------------------- over Zenoh processes
def _start_run(args: list[str], out) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "auvfleet.cli", "run", *args, "--out", str(out), "--no-plots"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip


def _wait_mission(out, proc: subprocess.Popen, timeout: float = 60) -> dict:
    deadline = time.monotonic() + timeout
    log = out / "world.log"
    while not (log.exists() and "mission starts" in log.read_text()):
        assert time.monotonic() < deadline and proc.poll() is None, "the mission did not start"
        time.sleep(0.05)
    return json.loads((out / "run.json").read_text())


def _stop(*procs: subprocess.Popen | None) -> None:
    for p in procs:
        if p is not None and p.poll() is None:
            p.kill()
            p.wait()


def test_a_follower_frozen_past_its_lease_resumes_and_rejoins(tmp_path):
    """Example 5 (t_eps = 13.3 s) at 5x: frozen 1.6 s (8 s of mission, the lease is 1 s)."""
    out = tmp_path / "run"
    run = _start_run([str(EXAMPLES / "example5.toml"), "--speed", "5"], out)
    pid = None
    try:
        info = _wait_mission(out, run)
        pid = info["pids"]["agent-5"]
        time.sleep(1.0)
        os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(1.8)  # the lease is 1 s: the world counts it dead meanwhile
        finally:
            os.kill(pid, signal.SIGCONT)
        text, _ = run.communicate(timeout=90)
    finally:
        _stop(run)
    assert run.returncode == 3, text  # degraded
    rec = json.loads((out / "summary.json").read_text())
    a5 = rec["agents"]["5"]
    assert a5["fault"]["kind"] == "lease" and a5["restarts"] == 1, (a5["fault"], a5["restarts"])
    (back,) = a5["rejoins"]
    after = [s for s in a5["stops"] if s["k"] > back["k"]]
    assert after and not all(s["lost"] for s in after), "it never heard a waypoint again"
    assert a5["status"] in ("arrived", "missed") and a5["final_error"] < 3 * rec["mission"]["epsilon"]
    assert "re-admitted" in (out / "world.log").read_text()
    for p in rec["processes"].values():
        assert not pid_alive(p["pid"])


def test_a_killed_agent_started_again_with_rejoin_is_readmitted(tmp_path):
    """The debugging loop: an external agent is killed (the user stops it to edit code) and
    started again with the printed command plus --rejoin, without restarting the fleet."""
    out = tmp_path / "run"
    run = _start_run([str(EX3), "--speed", "5", "--external-agent", "3", "--external-timeout", "60"], out)
    first = second = None
    try:
        line = ""
        deadline = time.monotonic() + 30
        while not line.startswith("start agent 3: "):
            line = run.stdout.readline()
            assert line and time.monotonic() < deadline, "no agent command printed"
        cmd = shlex.split(line[len("start agent 3: "):].strip())
        first = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        _wait_mission(out, run)
        time.sleep(1.5)
        first.kill()
        first.wait()
        time.sleep(1.0)
        second = subprocess.Popen(cmd + ["--rejoin"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        text, _ = run.communicate(timeout=90)
        second.wait(timeout=15)
    finally:
        _stop(run, first, second)
    assert run.returncode == 3, text
    rec = json.loads((out / "summary.json").read_text())
    a3 = rec["agents"]["3"]
    assert a3["restarts"] == 1 and a3["fault"] is not None and a3["pid"] == second.pid
    (back,) = a3["rejoins"]
    after = [s for s in a3["stops"] if s["k"] > back["k"]]
    assert after and not all(s["lost"] for s in after), "it never heard a waypoint again"
    assert a3["status"] in ("arrived", "missed", "lost")
    assert second.returncode == 0
    for p in rec["processes"].values():
        assert not pid_alive(p["pid"])


def test_a_readmitted_process_is_version_checked_too():
    """A restarted process is a new process: its answer to the Resync states its protocol version."""
    import msgpack

    from auvfleet.protocol.codec import decode_ack

    from auvfleet.world.core import WorldCore
    from auvfleet.world.record import build_record
    from auvfleet.engine import build_agents

    scn = load_scenario(EX3)
    world = WorldCore(scn, seed=1, strategy="h1", dissemination="broadcast")
    agents = build_agents(scn, strategy="h1", dissemination="broadcast")
    out, killed, back = world.start(), False, False
    while not world.done:
        for i, data in out:
            if world.vehicles[i].status == "dead":
                continue
            ack = agents[i].on_step_bytes(data)
            if i == 3 and back and decode_step(data).events[0].type == "resync":
                raw = msgpack.unpackb(ack, raw=False)
                raw["protocol"] = 2  # an agent of another protocol came back
                ack = msgpack.packb(raw, use_bin_type=True)
                assert decode_ack(ack).protocol == 2
            world.on_ack(i, ack)
        if not killed and world.t >= 30.0:
            world.on_agent_dead(3)
            killed = True
        elif killed and not back and world.t >= 40.0:
            agents[3] = build_agents(scn, strategy="h1", dissemination="broadcast", ids=[3])[3]
            assert world.on_agent_back(3)
            back = True
        if world.ready:
            out = world.advance()
    rec = build_record(world)
    a3 = rec["agents"]["3"]
    assert a3["status"] == "dead" and a3["restarts"] == 1
    assert a3["fault"]["kind"] == "vanished"  # its first fault is kept
    assert rec["rejections"]["by_key"]["agent/3/ack"]["protocol version"] == 1
