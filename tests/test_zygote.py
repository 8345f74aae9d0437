"""The zygote: agent processes forked from one interpreter, adopted and reaped by the launcher.

Each test forks real processes through ``python -m auvfleet.zygote`` (loopback only
where a child listens), bounds every wait, and kills whatever it started.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from auvfleet.launcher import LaunchError, LaunchOptions, agent_preload, launch
from auvfleet.forking import PRELOAD, TREE_PRELOAD, Adopted, fork_agents, set_child_subreaper
from bench.bench_run import leftover_processes
from auvfleet.protocol.scenario import load_scenario
from auvfleet.protocol.zenoh_config import free_loopback_port
from auvfleet.world.record import comparable

from .conftest import EXAMPLES, ROOT, pid_alive

pytestmark = pytest.mark.skipif(not set_child_subreaper(False), reason="needs Linux's PR_SET_CHILD_SUBREAPER")

_ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(ROOT))


def _fork(jobs, tmp_path, *, fleet="zyg-test", preload=("auvfleet.cli",)):
    started: dict[str, Adopted] = {}
    left = fork_agents(
        list(jobs), fleet=fleet, preload=list(preload), out_dir=tmp_path,
        env=_ENV, timeout=60.0, started=started, nice=5,
    )
    return started, left


def _cleanup(procs):
    for p in procs.values():
        p.kill()
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:  # pragma: no cover - reported by the assertion below
            pass
    assert not [p.pid for p in procs.values() if pid_alive(p.pid)]


def test_forked_children_are_adopted_with_their_exit_codes_and_logs(tmp_path):
    bogus = tmp_path / "missing.toml"
    jobs = [
        ("agent-1", ["plan", str(EXAMPLES / "example1.toml")]),
        ("agent-2", ["agent", str(bogus), "--id", "1", "--connect", "tcp/127.0.0.1:9", "--fleet", "zyg-test"]),
    ]
    started, left = _fork(jobs, tmp_path)
    try:
        assert left == [] and set(started) == {"agent-1", "agent-2"}
        codes = {name: p.wait(timeout=60) for name, p in started.items()}
        # plan succeeds; a scenario that is not there is the CLI's exit 2, through the zygote
        assert codes == {"agent-1": 0, "agent-2": 2}
        assert "t_eps" in (tmp_path / "agent-1.stderr").read_text() or "eps" in (tmp_path / "agent-1.stderr").read_text()
        assert "missing.toml" in (tmp_path / "agent-2.stderr").read_text()
        assert len({p.pid for p in started.values()} | {os.getpid()}) == 3
    finally:
        _cleanup(started)


def test_adopted_child_is_its_own_session_niced_titled_and_killable(tmp_path):
    port = free_loopback_port()
    argv = ["router", "--listen", f"tcp/127.0.0.1:{port}"]  # runs until killed
    started, left = _fork([("agent-7", argv)], tmp_path, fleet="zyg-marker-42")
    try:
        assert left == []
        child = started["agent-7"]
        assert child.poll() is None
        assert os.getsid(child.pid) == child.pid  # setsid: its own session, as start_new_session gives
        assert os.getpriority(os.PRIO_PROCESS, child.pid) >= 5  # it yields to the world
        cmdline = Path(f"/proc/{child.pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        assert "router" in cmdline and f"127.0.0.1:{port}" in cmdline  # ps shows what it stands for
        # re-parented to this process: it is our child now, so its exit status is ours to read
        ppid = int(Path(f"/proc/{child.pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
        assert ppid == os.getpid()
        with pytest.raises(subprocess.TimeoutExpired):
            child.wait(timeout=0.2)
        child.send_signal(signal.SIGKILL)
        assert child.wait(timeout=10) == -signal.SIGKILL
        assert not pid_alive(child.pid)
    finally:
        _cleanup(started)


def test_children_the_zygote_forked_but_did_not_announce_in_time_are_killed(tmp_path):
    # three agents that wait for a router nobody runs, and a launcher that stops listening at once
    port = free_loopback_port()
    jobs = [
        (f"agent-{i}", ["agent", str(EXAMPLES / "example3.toml"), "--id", str(i), "--connect",
                               f"tcp/127.0.0.1:{port}", "--fleet", "zyg-stray-7", "--world-timeout", "60"])
        for i in (1, 2, 3)
    ]  # fmt: skip
    started: dict[str, Adopted] = {}
    left = fork_agents(jobs, fleet="zyg-stray-7", preload=["auvfleet.cli"], out_dir=tmp_path, env=_ENV,
                       timeout=1e-6, started=started)  # fmt: skip
    try:
        # every job is either adopted or handed back for the caller to start another way ...
        assert sorted([*started, *(name for name, _ in left)]) == ["agent-1", "agent-2", "agent-3"]
        # ... and no forked child that was not adopted is left running: found and killed
        adopted = {p.pid for p in started.values()}
        deadline = time.monotonic() + 10
        while (strays := [pid for pid in leftover_processes((), marker="zyg-stray-7") if pid not in adopted]) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not strays
    finally:
        _cleanup(started)


def test_a_failing_zygote_hands_every_job_back(tmp_path):
    jobs = [("agent-1", ["plan", str(EXAMPLES / "example1.toml")])]
    started, left = _fork(jobs, tmp_path, preload=["auvfleet.no_such_module"])
    assert started == {} and [name for name, _ in left] == ["agent-1"]
    assert "no_such_module" in (tmp_path / "zygote.log").read_text()


def test_the_zygote_never_forks_with_zenoh_loaded(tmp_path):
    # docs/zenoh.md, fact 13: never fork after zenoh is loaded; the fleet's own preload must not load it
    jobs = [("agent-1", ["plan", str(EXAMPLES / "example1.toml")])]
    started, left = _fork(jobs, tmp_path, preload=["auvfleet.protocol.transport"])
    assert started == {} and [name for name, _ in left] == ["agent-1"]
    assert "loaded zenoh" in (tmp_path / "zygote.log").read_text()
    code = "import sys, importlib; from auvfleet.forking import PRELOAD, TREE_PRELOAD\n" \
           "[importlib.import_module(m) for m in PRELOAD + TREE_PRELOAD]\nsys.exit('zenoh' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=_ENV, timeout=120).returncode == 0


def test_zygote_refuses_malformed_jobs():
    out = subprocess.run(
        [sys.executable, "-m", "auvfleet.zygote"], input=json.dumps([{"name": 1}]), capture_output=True, text=True,
        cwd=ROOT, env=_ENV, timeout=60,
    )
    assert out.returncode == 2 and "job 0" in out.stderr and out.stdout == ""


def test_preload_takes_scipy_only_for_trees():
    scn = load_scenario(EXAMPLES / "example3.toml")
    flood = agent_preload(scn, LaunchOptions(scenario_path=Path("x"), out_dir=Path("y"), dissemination="broadcast"))
    tree = agent_preload(scn, LaunchOptions(scenario_path=Path("x"), out_dir=Path("y"), dissemination="tree-mst"))
    assert flood == list(PRELOAD) and tree == [*PRELOAD, *TREE_PRELOAD]
    assert not any(m.startswith("scipy") for m in flood)


def test_auto_forks_only_when_the_agents_outnumber_the_cores():
    from auvfleet.launcher import resolve_spawn

    assert resolve_spawn("auto", 1, cores=2) == "exec"
    assert resolve_spawn("auto", 2, cores=2) == "exec"
    assert resolve_spawn("auto", 3, cores=2) == "fork"
    assert resolve_spawn("auto", 100, cores=16) == "fork"
    assert resolve_spawn("fork", 1, cores=2) == "fork" and resolve_spawn("exec", 100, cores=2) == "exec"


def test_auto_does_not_fork_where_nothing_can_adopt_the_children(monkeypatch):
    from auvfleet.launcher import resolve_spawn

    monkeypatch.setattr(sys, "platform", "darwin")
    assert resolve_spawn("auto", 100, cores=2) == "exec"
    assert resolve_spawn("fork", 100, cores=2) == "fork"  # asked for: tried, and handed back with a note


def test_unknown_spawn_mode_is_refused(tmp_path):
    scn = load_scenario(EXAMPLES / "example1.toml")
    with pytest.raises(LaunchError, match="spawn 'vfork'"):
        launch(scn, LaunchOptions(scenario_path=EXAMPLES / "example1.toml", out_dir=tmp_path, spawn="vfork"),
               say=lambda s: None)  # fmt: skip


def test_forked_and_exec_fleets_give_the_same_record(tmp_path):
    path = EXAMPLES / "example3.toml"
    scn = load_scenario(path)
    recs = {}
    for spawn in ("fork", "exec"):
        t0 = time.perf_counter()
        rec = launch(scn, LaunchOptions(scenario_path=path, out_dir=tmp_path / spawn, spawn=spawn,
                                        dissemination="tree-bfs"), say=lambda s: None)  # fmt: skip
        assert rec["complete"], rec.get("aborted")
        assert json.loads((tmp_path / spawn / "run.json").read_text())["spawn"] == spawn
        pids = [p["pid"] for p in rec["processes"].values()]
        assert len(set(pids)) == 6 and all(not pid_alive(pid) for pid in pids)
        assert all(p["returncode"] == 0 for p in rec["processes"].values()), rec["processes"]
        for i in scn.ids:
            assert rec["agents"][str(i)]["pid"] == rec["processes"][f"agent-{i}"]["pid"]
        recs[spawn] = rec
        print(spawn, f"{time.perf_counter() - t0:.2f} s")
    assert comparable(recs["fork"]) == comparable(recs["exec"])
