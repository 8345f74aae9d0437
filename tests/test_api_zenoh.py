"""``auvfleet.simulate(transport="zenoh")``: the processes of ``auvfleet run``, the same record as in process,
and every process ended when it returns, also after Ctrl-C (issue 23, item 3).

Loopback only (the launcher's router listens on 127.0.0.1), multicast scouting off (the
project's Zenoh configuration); the interrupted runs are scripts in a subprocess so that
their signals and the zygote's subreaper never touch the test process.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import auvfleet
from auvfleet.world.record import comparable

from .conftest import pid_alive

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE3 = ROOT / "examples" / "example3.toml"


def test_zenoh_and_inproc_give_the_same_record(tmp_path: Path) -> None:
    scn = auvfleet.load_scenario(EXAMPLE3).with_overrides({"mission.epsilon": 12.5})  # (not the file: scenario.toml)
    zen = auvfleet.simulate(scn, seed=3, transport="zenoh", out=tmp_path / "run")
    inp = auvfleet.simulate(scn, seed=3)
    assert (zen.transport, inp.transport) == ("zenoh", "inproc")
    assert zen.outcome == "complete"
    assert zen.comparable() == inp.comparable()
    assert comparable(zen.to_dict()) == comparable(json.loads((tmp_path / "run" / "summary.json").read_text()))
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert len(info["pids"]) == 6  # the world and five agents
    assert not [name for name, pid in info["pids"].items() if pid_alive(pid)]
    assert auvfleet.Record.load(tmp_path / "run") == zen


def test_zenoh_without_out_leaves_no_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    rec = auvfleet.simulate(EXAMPLE3, seed=1, transport="zenoh")
    assert rec.outcome == "complete" and rec.comparable() == auvfleet.simulate(EXAMPLE3, seed=1).comparable()
    assert list(tmp_path.iterdir()) == []


SCRIPT = textwrap.dedent('''
    import _thread, json, os, sys, threading, time
    from pathlib import Path
    import auvfleet

    out, how = Path(sys.argv[1]), sys.argv[2]

    def interrupt_when_running():
        log = out / "world.log"
        deadline = time.monotonic() + 90
        while not (log.exists() and "mission starts" in log.read_text()):
            if time.monotonic() > deadline:
                return
            time.sleep(0.05)
        print("RUNNING", flush=True)
        if how == "thread":
            time.sleep(2.0)
            _thread.interrupt_main()  # KeyboardInterrupt in the main thread, as Ctrl-C in a notebook

    threading.Thread(target=interrupt_when_running, daemon=True).start()
    said = {"interrupted": False}
    try:
        auvfleet.simulate("%s", seed=1, transport="zenoh", out=out, speed=5)
    except auvfleet.SimulationInterrupted as exc:
        said.update(interrupted=True, outcome=exc.record.outcome, aborted=exc.record.aborted,
                    stops=sum(a.n_stops for a in exc.record.agents.values()))
    me = str(os.getpid())
    children = []
    for e in Path("/proc").iterdir():
        try:
            stat = (e / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if e.name.isdigit() and stat[1] == me and stat[0] != "Z":
            children.append(int(e.name))
    said["children"] = children
    print("RESULT " + json.dumps(said), flush=True)
''' % EXAMPLE3)


@pytest.mark.parametrize("how", ["thread", "signal"])
def test_an_interrupted_zenoh_run_ends_every_process(tmp_path: Path, how: str) -> None:
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT, str(out), how], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 120
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("RUNNING") and how == "signal":
                time.sleep(2.0)
                proc.send_signal(signal.SIGINT)  # Ctrl-C
            if line.startswith("RESULT") or time.monotonic() > deadline:
                break
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        info = json.loads((out / "run.json").read_text()) if (out / "run.json").exists() else {"pids": {}}
        left = {name: pid for name, pid in info["pids"].items() if pid_alive(pid)}
        for pid in left.values():  # (never left behind, even when the test fails)
            try:
                import os

                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    result = next((json.loads(line[len("RESULT "):]) for line in lines if line.startswith("RESULT")), None)
    assert result is not None, "".join(lines)[-3000:]
    assert result["interrupted"], result
    assert result["outcome"] == "aborted" and result["aborted"].startswith("interrupted"), result
    assert result["stops"] > 5  # it was interrupted mid-mission, and the partial record holds what ran
    assert result["children"] == [], "child processes left running"
    assert len(info["pids"]) == 6 and not left, f"still running: {sorted(left)}"
    rec = json.loads((out / "summary.json").read_text())
    assert rec["outcome"] == "aborted"


def test_the_safety_net_ends_only_the_runs_own_processes(tmp_path: Path) -> None:
    """What the launcher's clean-up left (cut short by a second Ctrl-C) is ended, by run.json's pids, and only
    processes whose command line names the run's fleet: a pid the system reused is never touched."""
    from auvfleet.simulation import _end_processes

    sleep = [sys.executable, "-c", "import time; time.sleep(120)"]
    ours = subprocess.Popen([*sleep, "--fleet", "example3-5f1e2d"], start_new_session=True)
    other = subprocess.Popen([*sleep, "--fleet", "someone-else"], start_new_session=True)
    try:
        (tmp_path / "run.json").write_text(json.dumps({"fleet": "example3-5f1e2d",
                                                        "pids": {"world": ours.pid, "agent-1": other.pid}}))
        assert _end_processes(tmp_path) == [ours.pid]
        assert not pid_alive(ours.pid)  # (ended and reaped: _end_processes waits for its own children)
        assert other.poll() is None
        assert _end_processes(tmp_path) == []  # (gone: nothing to do)
    finally:
        for p in (ours, other):
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
