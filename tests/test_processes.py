"""Multi-process tests over real Zenoh on loopback: they prove the shells, not the math.

Every test starts its own router (the world process, or the launcher, on a free
127.0.0.1 port, multicast scouting off), is bounded in time, and checks that no
process it started is left behind.
"""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import pytest

from auvfleet.engine import run_inproc
from auvfleet.launcher import LaunchOptions, launch
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.record import comparable

from .conftest import EXAMPLES, ROOT, pid_alive




def _run(path: Path, tmp: Path, **kw) -> dict:
    scn = load_scenario(path)
    opts = LaunchOptions(scenario_path=path, out_dir=tmp, **kw)
    return launch(scn, opts, say=lambda s: None)


def _all_gone(record: dict) -> None:
    for name, p in record["processes"].items():
        assert not pid_alive(p["pid"]), f"{name} (pid {p['pid']}) is still running"


def _strip(rec: dict) -> dict:
    c = comparable(rec)
    c.pop("rejected_inputs", None)
    return c


@pytest.mark.parametrize("strategy", ["h1", "h2"])
def test_example1_as_processes_matches_inproc(tmp_path, strategy):
    path = EXAMPLES / "example1.toml"
    rec = _run(path, tmp_path, strategy=strategy)
    assert rec["complete"] and rec["transport"] == "zenoh"
    procs = rec["processes"]
    assert set(procs) == {"world", "agent-1"}
    # one agent is not forked (auto): a zygote would only add an interpreter and copy-on-write faults
    assert json.loads((tmp_path / "run.json").read_text())["spawn"] == "exec"
    assert rec["agents"]["1"]["pid"] == procs["agent-1"]["pid"] != procs["world"]["pid"] != os.getpid()
    assert (tmp_path / "summary.json").exists() and (tmp_path / "events.jsonl").exists()
    agent_log = (tmp_path / "agent-1.log").read_text()
    # its CPU, before the first step and over the steps, is its last word
    cpu = re.search(r"cpu: [\d.]+ s to the first step; [\d.]+ s from it over (\d+) steps, \d+ us a step, "
                    r"[\d.]+ s of it in the core", agent_log)  # fmt: skip
    assert cpu and int(cpu[1]) >= len(rec["agents"]["1"]["stops"]), agent_log[-500:]
    ref = run_inproc(load_scenario(path), strategy=strategy)
    assert comparable(rec) == comparable(ref)
    assert rec["startup_s"] > 0 and rec["mission_s"] > 0
    _rebuilds_the_record(tmp_path, rec)
    _all_gone(rec)


def test_example3_six_processes_tree_matches_inproc(tmp_path):
    path = EXAMPLES / "example3.toml"
    rec = _run(path, tmp_path, strategy="h2", dissemination="tree-mst")
    assert rec["complete"]
    pids = {p["pid"] for p in rec["processes"].values()}
    assert len(pids) == 6
    assert all(a["status"] == "arrived" for a in rec["agents"].values())
    ref = run_inproc(load_scenario(path), strategy="h2", dissemination="tree-mst")
    assert comparable(rec) == comparable(ref)
    _rebuilds_the_record(tmp_path, rec)
    _all_gone(rec)


def test_sigkill_single_agent_mid_run(tmp_path):
    rec = _run(EXAMPLES / "example1.toml", tmp_path, speed=40.0, kill_after={1: 0.6})
    a = rec["agents"]["1"]
    assert a["status"] == "dead"
    # it died mid-run: some stops, not all 19
    assert 1 <= len(a["stops"]) < 19
    assert rec["processes"]["agent-1"]["returncode"] == -signal.SIGKILL
    _all_gone(rec)


def test_sigkill_follower_rest_arrive(tmp_path):
    rec = _run(EXAMPLES / "example3.toml", tmp_path, speed=40.0, kill_after={5: 0.8})
    agents = rec["agents"]
    assert agents["5"]["status"] == "dead"
    assert len(agents["5"]["stops"]) < 26
    for i in "1234":
        assert agents[i]["status"] == "arrived", (i, agents[i]["status"])
        assert len(agents[i]["stops"]) == 26
    assert rec["radio"]["dropped_dead"] > 0
    _rebuilds_the_record(tmp_path, rec)  # the death is a fact of the journal too
    _all_gone(rec)


def _fuzz_payloads(rng: random.Random, n: int) -> list[bytes]:
    """Bytes of every bad kind: garbage, truncated msgpack, wrong shapes, NaN, bad ids."""
    out: list[bytes] = []
    shapes = [
        lambda: bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 64))),
        lambda: msgpack.packb({"step": rng.randint(0, 5), "agent": 1, "actions": "x"}),
        lambda: msgpack.packb({"step": 10**9, "agent": 1, "actions": []}),
        lambda: msgpack.packb({"step": 0, "agent": 2, "events": [{"type": "fix", "t": float("nan"), "x": [0, 0]}]}),
        lambda: msgpack.packb({"step": 3, "agent": 0, "actions": [{"type": "dive", "u": [1e308, 1], "until": 1}]}),
        lambda: msgpack.packb([1, 2, 3]),
        lambda: msgpack.packb({"step": 0, "agent": 1, "events": [{"type": "warp"}]}),
        lambda: msgpack.packb({"step": 5, "agent": 1, "actions": [{"type": "tx", "dst": None, "data": b"\x00\xff"}], "extra": 1})[:-2],
    ]
    for _ in range(n):
        out.append(rng.choice(shapes)())
    return out


def test_fuzzed_frames_leave_the_result_unchanged(tmp_path):
    from auvfleet.protocol import keys
    from auvfleet.protocol.transport import Bus
    from auvfleet.protocol.zenoh_config import make_config

    path = EXAMPLES / "example1.toml"
    result: dict = {}
    t = threading.Thread(target=lambda: result.update(rec=_run(path, tmp_path, speed=25.0)), daemon=True)
    t.start()
    run_json = tmp_path / "run.json"
    deadline = time.monotonic() + 30
    while not run_json.exists():
        assert time.monotonic() < deadline, "launcher did not start"
        time.sleep(0.05)
    info = json.loads(run_json.read_text())
    fleet = info["fleet"]
    # fuzz only once the mission runs (before that the world ignores acks)
    log = tmp_path / "world.log"
    while not (log.exists() and "mission starts" in log.read_text()):
        assert time.monotonic() < deadline, "mission did not start"
        time.sleep(0.05)
    rng = random.Random(1234)
    sent = 0
    with Bus(make_config(mode="client", connect=[info["endpoint"]])) as bus:
        payloads = _fuzz_payloads(rng, 3000)
        targets = [keys.ack_key(fleet, 1), keys.ack_key(fleet, 99), keys.step_key(fleet, 1)]
        for i, data in enumerate(payloads):
            bus.publish(targets[i % len(targets)], data)
            sent += 1
            if i % 100 == 0:
                time.sleep(0.01)
        time.sleep(0.3)
    t.join(timeout=60)
    assert not t.is_alive()
    rec = result["rec"]
    assert rec["complete"]
    # the fuzz was seen and counted, and changed nothing else
    assert rec["rejected_inputs"] > sent // 3, rec["rejected_inputs"]
    ref = run_inproc(load_scenario(path))
    assert _strip(rec) == _strip(ref)
    _all_gone(rec)


def _ctrl_c_run(args: list[str], *, ready, what: str, timeout: float, settle: float,
                sig: int = signal.SIGINT) -> subprocess.Popen:
    """``auvfleet run ARGS`` as a subprocess, Ctrl-C'd (or sent ``sig``) ``settle`` s after ``ready()`` holds; waited for."""
    proc = subprocess.Popen([sys.executable, "-m", "auvfleet.cli", "run", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)  # fmt: skip
    try:
        deadline = time.monotonic() + timeout
        while not ready():
            assert time.monotonic() < deadline, what
            time.sleep(0.05)
        time.sleep(settle)
        proc.send_signal(sig)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc


def test_ctrl_c_leaves_no_process_and_a_partial_record(tmp_path):
    out = tmp_path / "run"
    log = out / "world.log"
    # Ctrl-C 2 s into the mission (5x: 100 s of virtual time would take 20 s)
    proc = _ctrl_c_run(
        [str(EXAMPLES / "example3.toml"), "--out", str(out), "--speed", "5", "--no-plots"],
        ready=lambda: log.exists() and "mission starts" in log.read_text(), what="mission did not start",
        timeout=30, settle=2.0,
    )
    info = json.loads((out / "run.json").read_text())
    rec = json.loads((out / "summary.json").read_text())
    assert rec["complete"] is False
    assert "interrupt" in (rec["aborted"] or "")
    assert set(rec["agents"]) == {"1", "2", "3", "4", "5"}
    assert any(len(a["stops"]) > 1 for a in rec["agents"].values())
    for name, pid in info["pids"].items():
        assert not pid_alive(pid), f"{name} still running"
    assert proc.returncode != 0


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_or_sighup_to_the_launcher_stops_the_fleet_as_ctrl_c_does(tmp_path, sig):
    """``kill PID``, a closed terminal, a service manager's stop: left to their default action these
    ended the launcher alone, with the world and five agents still running and no record from it."""
    out = tmp_path / "run"
    log = out / "world.log"
    proc = _ctrl_c_run(
        [str(EXAMPLES / "example3.toml"), "--out", str(out), "--speed", "5", "--no-plots"],
        ready=lambda: log.exists() and "mission starts" in log.read_text(), what="mission did not start",
        timeout=30, settle=1.5, sig=sig,
    )
    info = json.loads((out / "run.json").read_text())
    left = {name: pid for name, pid in info["pids"].items() if pid_alive(pid)}
    for pid in left.values():  # (the run's own processes, started by our child: not left behind on failure)
        os.kill(pid, signal.SIGKILL)
    assert not left, f"still running after the launcher stopped: {sorted(left)}"
    rec = json.loads((out / "summary.json").read_text())
    assert rec["outcome"] == "aborted" and proc.returncode == 4, (proc.returncode, proc.stdout.read()[-2000:])
    assert rec["aborted"].startswith(f"interrupted ({signal.Signals(sig).name})"), rec["aborted"]
    assert any(len(a["stops"]) > 1 for a in rec["agents"].values())


def test_ctrl_c_during_the_start_up_handshake_stops_every_agent_cleanly(tmp_path):
    """Ctrl-C while the world waits for an agent (here one left external, never started): the
    launched agents are shut down before their first fix, and each exits cleanly, no traceback."""
    out = tmp_path / "run"
    logs = [out / f"agent-{i}.log" for i in (1, 2, 3, 4)]
    # Ctrl-C once their tokens reach the world, which still waits for agent 5
    proc = _ctrl_c_run(
        [str(EXAMPLES / "example3.toml"), "--out", str(out), "--external-agent", "5", "--no-plots", "--spawn", "fork"],
        ready=lambda: all(f.exists() and "ready:" in f.read_text() for f in logs),
        what="the launched agents did not come up", timeout=60, settle=0.3,
    )
    rec = json.loads((out / "summary.json").read_text())
    assert rec["complete"] is False and "interrupt" in (rec["aborted"] or "")
    agents = {n: p for n, p in rec["processes"].items() if n != "world"}
    assert set(agents) == {"agent-1", "agent-2", "agent-3", "agent-4"}
    for name, p in agents.items():
        assert not pid_alive(p["pid"]), f"{name} still running"
        assert p["returncode"] in (0, 130), (name, p["returncode"], (out / f"{name}.stderr").read_text()[-2000:])
        assert "Traceback" not in (out / f"{name}.stderr").read_text()
    assert proc.returncode != 0


@pytest.mark.parametrize("spawn", ["fork", "exec"])
def test_an_agent_that_dies_at_start_up_stops_the_run_quickly(tmp_path, monkeypatch, spawn):
    """An agent process that cannot even start (here: an unknown flag) is reported at once, forked or not."""
    import auvfleet.launcher as launcher

    real = launcher.agent_args

    def broken(opts, agent_id, **kw):
        args = real(opts, agent_id, **kw)
        return args + ["--no-such-flag"] if agent_id == 2 else args

    monkeypatch.setattr(launcher, "agent_args", broken)
    said: list[str] = []
    scn = load_scenario(EXAMPLES / "example3.toml")
    t0 = time.monotonic()
    rec = launch(scn, LaunchOptions(scenario_path=EXAMPLES / "example3.toml", out_dir=tmp_path, spawn=spawn),
                 say=said.append)  # fmt: skip
    assert time.monotonic() - t0 < 20  # not the 30 s start-up timeout
    assert rec["complete"] is False
    assert "agent-2 exited with code 2 before the mission started" in rec["aborted"]
    assert any("agent-2 exited" in s for s in said)
    _all_gone(rec)


def test_stress_scenario_same_record_over_both_transports(tmp_path):
    """Loss, latency, holds with re-sends, clock errors and GPS noise: still one record."""
    path = Path(__file__).parent / "data" / "stress.toml"
    rec = _run(path, tmp_path)
    assert rec["complete"]
    r = rec["radio"]
    assert r["dropped_loss"] > 0 and r["dropped_submerged"] > 0  # the options really acted
    assert comparable(rec) == comparable(run_inproc(load_scenario(path)))
    _rebuilds_the_record(tmp_path, rec)
    _all_gone(rec)


def test_a_router_in_the_launcher_gives_the_same_record_and_survives_a_kill(tmp_path):
    """router = "launcher" (the world a client like the agents, as in docker-compose)."""
    path = Path(__file__).parent / "data" / "stress.toml"
    rec = _run(path, tmp_path / "stress", router="launcher")
    assert rec["complete"]
    assert comparable(rec) == comparable(run_inproc(load_scenario(path)))
    _all_gone(rec)
    rec = _run(EXAMPLES / "example3.toml", tmp_path / "kill", router="launcher", speed=40.0, kill_after={5: 0.8})
    assert rec["agents"]["5"]["status"] == "dead"
    assert all(rec["agents"][i]["status"] == "arrived" for i in "1234")
    _all_gone(rec)


def test_a_world_router_that_cannot_start_is_reported_at_once(tmp_path, monkeypatch):
    import auvfleet.launcher as launcher

    real = launcher.world_command
    monkeypatch.setattr(launcher, "world_command", lambda opts, **kw: real(opts, **kw) + ["--no-such-flag"])
    said: list[str] = []
    t0 = time.monotonic()
    rec = launch(load_scenario(EXAMPLES / "example3.toml"),
                 LaunchOptions(scenario_path=EXAMPLES / "example3.toml", out_dir=tmp_path, router="world"),
                 say=said.append)
    assert time.monotonic() - t0 < 15  # not the 30 s start-up timeout
    assert rec["complete"] is False
    assert "world exited with code 2 without a record" in rec["aborted"]
    _all_gone(rec)


def test_a_run_over_before_the_launcher_connects_to_the_world_is_complete(tmp_path, monkeypatch):
    """The world (the router) can finish a short run before the launcher's session is up."""
    import auvfleet.launcher as launcher

    real = launcher._connect_to_world

    def late(world, *args, **kw):
        world.wait(timeout=60)  # connect only once the world has finished
        return real(world, *args, **kw)

    monkeypatch.setattr(launcher, "_connect_to_world", late)
    rec = _run(EXAMPLES / "example1.toml", tmp_path)
    assert rec["complete"], rec.get("aborted")
    assert comparable(rec) == comparable(run_inproc(load_scenario(EXAMPLES / "example1.toml")))
    _all_gone(rec)


def test_the_launcher_hears_how_far_start_up_got(tmp_path):
    """While the world waits for its agents it says how many are up (once a second, and on each
    change): here 4 of 5 until the external agent 3 is started, then the mission's progress."""
    import shlex

    path = EXAMPLES / "example3.toml"
    seen: list[dict] = []
    said: list[str] = []
    four_up = threading.Event()

    def on_progress(p: dict) -> None:
        seen.append(p)
        if p["starting"] and p["live"] == 4:
            four_up.set()

    result: dict = {}
    opts = LaunchOptions(scenario_path=path, out_dir=tmp_path, external=[3], external_timeout=60.0)
    runner = threading.Thread(target=lambda: result.update(rec=launch(load_scenario(path), opts, say=said.append,
                                                                         on_progress=on_progress)))
    runner.start()
    agent = None
    try:
        assert four_up.wait(timeout=45), f"no start-up progress with 4 agents up: {seen[-3:]}"
        line = next(s for s in said if s.startswith("start agent 3: "))
        agent = subprocess.Popen(shlex.split(line[len("start agent 3: "):]), cwd=ROOT,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        runner.join(timeout=60)
        assert not runner.is_alive()
        agent.wait(timeout=10)
    finally:
        if agent is not None and agent.poll() is None:
            agent.kill()
            agent.wait()
    rec = result["rec"]
    assert rec["complete"]
    starting = [p for p in seen if p["starting"]]
    mission = [p for p in seen if not p["starting"]]
    assert starting and mission and seen.index(mission[0]) > seen.index(starting[-1])  # start-up first
    assert all(p["agents"] == 5 and 0 <= p["live"] <= 5 and p["stops"] == 0 for p in starting)
    assert [p["live"] for p in starting] == sorted(p["live"] for p in starting)  # never counts down
    assert mission[-1]["done"]
    _all_gone(rec)
    assert not pid_alive(agent.pid)


def _can_set_autogroup() -> bool:
    """Whether this environment lets a process lower a child's autogroup priority (a probe child)."""
    probe = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"], start_new_session=True)
    try:
        with open(f"/proc/{probe.pid}/autogroup", "w", encoding="ascii") as fh:
            fh.write("1")
        return True
    except OSError:
        return False
    finally:
        probe.kill()
        probe.wait()


def test_launched_agents_yield_the_cpu_to_the_world():
    """yield_to_world lowers a child's priority (its process nice, and its autogroup's where Linux has them)."""
    from auvfleet.launcher import AGENT_NICE, yield_to_world

    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"], start_new_session=True)
    try:
        yield_to_world(child.pid)
        # nice AGENT_NICE, or this process's own if that is lower already (nobody may raise priority)
        assert os.getpriority(os.PRIO_PROCESS, child.pid) == max(AGENT_NICE, os.getpriority(os.PRIO_PROCESS, 0))
        group = Path(f"/proc/{child.pid}/autogroup")
        if group.exists() and Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1" \
                and _can_set_autogroup():
            assert group.read_text().split()[-1] == str(AGENT_NICE)
        yield_to_world(999_999_999)  # no such process: ignored
    finally:
        child.kill()
        child.wait()


def _rebuilds_the_record(run_dir: Path, rec: dict) -> None:
    """events.jsonl, replayed, gives the record on disk (wall-clock fields excepted; a
    fault the launcher refined from the process's exit is kept from summary.json)."""
    from auvfleet.world.events import rebuild_run

    rebuilt, notes = rebuild_run(run_dir)
    assert notes == []
    assert comparable(rebuilt) == comparable(json.loads((run_dir / "summary.json").read_text()))
    assert rec["aborted"] is None


def _facts(journal: list[dict]) -> list[dict]:
    """The facts of a journal that do not depend on the transport or on when it was drained."""
    return [e for e in journal if e["kind"] not in ("header", "totals", "rejection")
            and not (e["kind"] == "vehicle" and set(e) == {"kind", "t", "agent", "pid"})]  # fmt: skip


def test_sigkill_of_the_world_at_half_time_leaves_every_instant_before_it(tmp_path):
    """SIGKILL of the world half-way: events.jsonl holds every fact up to the kill, and the
    launcher's partial record, rebuilt from it, has the stops of the same seed's complete run."""
    from auvfleet.world.events import read_events

    path = EXAMPLES / "example3.toml"
    result: dict = {}
    # 25x wall time: about 4 s of mission
    t = threading.Thread(target=lambda: result.update(rec=_run(path, tmp_path, speed=25.0)), daemon=True)
    t.start()
    log = tmp_path / "world.log"
    deadline = time.monotonic() + 60
    while not (log.exists() and "mission starts" in log.read_text()):
        assert time.monotonic() < deadline and t.is_alive(), "mission did not start"
        time.sleep(0.02)
    time.sleep(2.0)
    info = json.loads((tmp_path / "run.json").read_text())
    os.kill(info["pids"]["world"], signal.SIGKILL)
    t.join(timeout=60)
    assert not t.is_alive(), "the launcher did not end after the world's death"
    rec = result["rec"]
    assert rec["processes"]["world"]["returncode"] == -signal.SIGKILL
    _all_gone(rec)
    for name, pid in info["pids"].items():
        assert not pid_alive(pid), f"{name} still running"

    ref_journal: list[dict] = []
    ref = run_inproc(load_scenario(path), journal=ref_journal)
    # the journal on disk is the complete run's, cut at the kill
    journal, cut = read_events(tmp_path / "events.jsonl")
    assert journal[0]["kind"] == "header" and journal[0]["transport"] == "zenoh"
    facts, ref_facts = _facts(journal), _facts(ref_journal)
    assert 0 < len(facts) < len(ref_facts)
    assert facts == ref_facts[:len(facts)]
    # the partial record: what the world knew, marked aborted
    assert rec["complete"] is False and rec["outcome"] == "aborted"
    assert "world was killed by SIGKILL" in rec["aborted"] and "events.jsonl" in rec["aborted"]
    t_end = rec["mission"]["t_end"]
    assert 20.0 < t_end < 80.0, t_end  # about half of the 100 s mission
    assert rec["schedule"] == ref["schedule"]
    assert {k: v for k, v in rec["mission"].items() if k not in ("t_end", "steps", "batches")} == \
        {k: v for k, v in ref["mission"].items() if k not in ("t_end", "steps", "batches")}
    assert rec["connectivity"] and rec["connectivity"] == ref["connectivity"][:len(rec["connectivity"])]
    assert rec["connectivity"][-1]["t"] <= t_end
    stops = 0
    for i, a in rec["agents"].items():
        full = ref["agents"][i]["stops"]
        assert a["status"] == "incomplete" and a["pid"] == info["pids"][f"agent-{i}"]
        assert 0 < len(a["stops"]) < len(full)
        for s, s_ref in zip(a["stops"], full):
            if s["t_depart"] is None:  # it had not left when the world died
                assert s is a["stops"][-1] and s_ref["t_depart"] >= t_end
                s = {**s, "t_depart": s_ref["t_depart"]}
            assert s == s_ref
        stops += len(a["stops"])
    assert stops == sum(1 for e in facts if e["kind"] == "stop")
    # every step an agent answered is on disk, but for the batch the world had in hand at the kill
    resent = (tmp_path / "world.log").read_text().count("re-sending")  # (a re-sent step is answered twice)
    for i in rec["agents"]:
        said = re.search(r"over (\d+) steps", (tmp_path / f"agent-{i}.log").read_text())
        assert said, f"agent {i} said nothing of its steps"
        journaled = sum(1 for e in facts if e["kind"] == "actions" and e["agent"] == int(i))
        assert journaled <= int(said[1]) <= journaled + 1 + resent, (i, said[1], journaled)


def test_sigkill_of_the_leader_over_zenoh_a_successor_takes_over(tmp_path):
    """Issue 12 item 4 over real processes: a1 killed by signal at about t = 32 of example 3."""
    path = tmp_path / "example3-leadership.toml"
    path.write_text((EXAMPLES / "example3.toml").read_text() + "\n[leadership]\ntakeover_rounds = 1\n")
    rec = _run(path, tmp_path / "out", speed=10.0, kill_after={1: 3.2})
    agents = rec["agents"]
    assert agents["1"]["status"] == "dead" and rec["outcome"] == "degraded"
    assert agents["1"]["fault"]["kind"] == "killed" and agents["1"]["fault"]["signal"] == "SIGKILL"
    assert rec["processes"]["agent-1"]["returncode"] == -signal.SIGKILL
    lead = rec["leadership"]
    dead = [e for e in lead if e["reason"] == "dead"]
    assert [e["agent"] for e in dead] == [1], lead
    took = [e for e in lead if e["reason"].startswith("takeover")]
    assert took and took[0]["agent"] == 2 and took[0]["k"] <= dead[0]["k"] + 2, lead
    eps = rec["mission"]["epsilon"]
    for i in "2345":
        assert agents[i]["status"] in ("arrived", "missed") and agents[i]["final_error"] <= 3 * eps, (i, agents[i]["final_error"])
    _all_gone(rec)
