"""Packed agent processes (``--agents-per-process K``, agents/pack.py) over real Zenoh on loopback.

A pack runs K agent cores behind one session; each keeps its keys, token and log, so the
world cannot tell: the record is the one of a process per agent and of run_inproc. A
SIGKILL of a pack ends exactly its K agents (fault killed, SIGKILL) and the run goes on.
Each test is bounded in time, and leaves no process behind even when it fails (the
fixture kills what it finds under the run's fleet name: only this test's processes).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from auvfleet.engine import run_inproc
from auvfleet.launcher import LaunchError, LaunchOptions, launch, pack_agents
from bench.bench_fleet import grid_scenario_dict, to_toml
from bench.bench_run import leftover_processes
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.record import comparable

from .conftest import EXAMPLES, ROOT, pid_alive

@pytest.fixture
def runs(tmp_path):
    """Run directories under tmp_path; afterwards every process of their fleets is gone (killed if need be)."""
    made: list[Path] = []

    def new(name: str) -> Path:
        made.append(tmp_path / name)
        return made[-1]

    yield new
    left = []
    for run_dir in made:
        try:
            info = json.loads((run_dir / "run.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        for pid in leftover_processes(info["pids"].values(), marker=info["fleet"]):
            left.append(pid)
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    assert not left, f"processes left behind (killed now): {left}"


def _run(path: Path, out: Path, **kw) -> dict:
    # bounded: the world gives up on agents not up in 120 s, and answers not given in 30 s
    return launch(load_scenario(path), LaunchOptions(scenario_path=path, out_dir=out, startup_timeout=120.0, **kw),
                  say=lambda s: None)


def _grid(tmp_path: Path, n: int = 25) -> Path:
    path = tmp_path / f"grid{n}.toml"
    path.write_text(to_toml(grid_scenario_dict(n, dissemination="broadcast")), encoding="utf-8")
    return path


def _packed(rec: dict, k: int, n: int) -> None:
    """The run had ceil(n / k) agent processes, each of up to k agents, and every agent's pid is its pack's."""
    procs = {name: p for name, p in rec["processes"].items() if name != "world"}
    assert len(procs) == -(-n // k), sorted(procs)
    for p in procs.values():
        assert 1 <= len(p["agents"]) <= k
        for i in p["agents"]:
            assert rec["agents"][str(i)]["pid"] == p["pid"]
    for p in rec["processes"].values():
        assert not pid_alive(p["pid"])


def test_pack_agents_groups_in_id_order():
    assert pack_agents([1, 2, 3], 1) == {"agent-1": [1], "agent-2": [2], "agent-3": [3]}
    assert pack_agents([1, 2, 3, 5, 8], 2) == {"pack-1": [1, 2], "pack-2": [3, 5], "pack-3": [8]}
    with pytest.raises(LaunchError, match="at least 1"):
        pack_agents([1], 0)


def test_example3_packed_matches_one_per_process_and_inproc(runs):
    path = EXAMPLES / "example3.toml"
    packed = _run(path, runs("k2"), agents_per_process=2)
    single = _run(path, runs("k1"))
    assert packed["complete"] and single["complete"]
    _packed(packed, 2, 5)
    assert len(single["processes"]) == 6
    assert comparable(packed) == comparable(single) == comparable(run_inproc(load_scenario(path)))


def test_grid25_packed_matches_one_per_process_and_inproc(tmp_path, runs):
    path = _grid(tmp_path)
    out = runs("k5")
    packed = _run(path, out, agents_per_process=5)
    single = _run(path, runs("k1"))
    assert packed["complete"] and single["complete"]
    _packed(packed, 5, 25)
    # each agent still logs on its own, and the pack's process CPU is said once, in its own log
    assert "shut down by the world" in (out / "agent-17.log").read_text()
    assert "pack cpu:" in (out / "pack-4.log").read_text()
    assert comparable(packed) == comparable(single) == comparable(run_inproc(load_scenario(path)))


def test_sigkill_of_a_pack_kills_exactly_its_agents(tmp_path, runs):
    path = _grid(tmp_path)
    out = runs("kill")
    # packs of 4: pack-6 is agents 21-24 (the grid's last column but one agent: 25 stays linked)
    rec = _run(path, out, agents_per_process=4, speed=20.0, kill_after={22: 1.0})
    assert json.loads((out / "run.json").read_text())["packs"]["pack-6"] == [21, 22, 23, 24]
    assert rec["processes"]["pack-6"]["returncode"] == -signal.SIGKILL
    assert rec["outcome"] == "degraded" and not rec.get("aborted")  # the run went on to its end
    full = len(rec["agents"]["1"]["stops"])
    for aid, agent in rec["agents"].items():
        if int(aid) in (21, 22, 23, 24):
            assert agent["status"] == "dead", (aid, agent["status"])
            assert agent["fault"]["kind"] == "killed" and agent["fault"]["signal"] == "SIGKILL", agent["fault"]
            assert len(agent["stops"]) < full
        else:
            assert agent["fault"] is None, (aid, agent["fault"])
            assert agent["status"] in ("arrived", "missed"), (aid, agent["status"])  # (missed: as without the kill)
            assert len(agent["stops"]) == full
    for p in rec["processes"].values():
        assert not pid_alive(p["pid"])


def test_secure_refuses_packs(tmp_path):
    path = EXAMPLES / "example3.toml"
    with pytest.raises(LaunchError, match="--agents-per-process must be 1 with --secure"):
        _run(path, tmp_path / "secure", agents_per_process=2, secure="tls")
    assert not (tmp_path / "secure" / "run.json").exists()  # refused before anything started
    proc = subprocess.run(
        [sys.executable, "-m", "auvfleet.cli", "agent", str(path), "--ids", "1-2", "--connect", "tcp/127.0.0.1:1",
         "--fleet", "f", "--secure", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2 and "--agents-per-process must be 1 with --secure" in proc.stderr, proc.stderr


def test_host_group_packs_its_agents_and_writes_each_agents_facts(tmp_path):
    """auvfleet agents --agents-per-process 2: no router anywhere, so the packs wait; SIGTERM stops both."""
    import time

    proc = subprocess.Popen([sys.executable, "-m", "auvfleet.cli", "agents", str(EXAMPLES / "example3.toml"),
                             "--ids", "2-5", "--agents-per-process", "2", "--connect", "tcp/127.0.0.1:9", "--fleet", "f",
                             "--out", str(tmp_path), "--spawn", "exec"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        while not all((tmp_path / f"agent-{i}.log").exists() for i in (2, 3, 4, 5)):
            assert time.monotonic() < deadline, "agents did not start"
            assert proc.poll() is None, proc.stdout.read().decode()
            time.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    facts = json.loads((tmp_path / "agents.json").read_text())["agents"]
    assert sorted(facts) == ["2", "3", "4", "5"]
    assert [facts[a]["process"] for a in ("2", "3", "4", "5")] == ["pack-1", "pack-1", "pack-2", "pack-2"]
    assert facts["2"]["pid"] == facts["3"]["pid"] != facts["4"]["pid"] == facts["5"]["pid"]
    for a in facts.values():
        assert a["stopped_by_supervisor"] and not pid_alive(a["pid"])
