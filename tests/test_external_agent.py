"""Debugging one agent: `auvfleet run --external-agent ID` prints the exact command to start it."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
import time

from .conftest import EXAMPLES, ROOT, pid_alive


def test_external_agent_started_from_the_printed_line(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "auvfleet.cli", "run", str(EXAMPLES / "example3.toml"), "--out", str(out),
           "--external-agent", "3", "--no-plots", "--external-timeout", "60"]
    launcher = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    agent = None
    try:
        line = ""
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            line = launcher.stdout.readline()
            if line.startswith("start agent 3: "):
                break
            assert line, "launcher exited before printing the agent command"
        assert line.startswith("start agent 3: "), line
        agent_cmd = shlex.split(line[len("start agent 3: "):].strip())
        assert "--connect" in agent_cmd and "--fleet" in agent_cmd and "--id" in agent_cmd
        endpoint = agent_cmd[agent_cmd.index("--connect") + 1]
        assert endpoint.startswith("tcp/127.0.0.1:")
        time.sleep(1.0)  # the world is waiting for agent 3's token meanwhile
        agent = subprocess.Popen(agent_cmd + ["--log-level", "debug"], cwd=ROOT,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        rest, _ = launcher.communicate(timeout=60)
        agent.wait(timeout=10)
    finally:
        for p in (launcher, agent):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    assert launcher.returncode == 0, rest
    rec = json.loads((out / "summary.json").read_text())
    assert rec["complete"]
    assert rec["agents"]["3"]["pid"] == agent.pid
    assert all(a["status"] == "arrived" for a in rec["agents"].values())
    assert "agent-3" not in rec["processes"]  # the launcher did not start it
    # --log-level debug wrote every event handled and action taken to the agent's own log file
    log = (out / "agent-3.log").read_text()
    assert "in  step 0: start" in log and "out ack 0:" in log and "dive" in log
    for p in rec["processes"].values():
        assert not pid_alive(p["pid"])
    assert not pid_alive(agent.pid)


def test_external_agent_timeout_is_clear(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "auvfleet.cli", "run", str(EXAMPLES / "example1.toml"), "--out", str(out),
           "--external-agent", "1", "--no-plots", "--external-timeout", "2"]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode != 0
    assert "start agent 1: " in res.stdout
    assert "agents [1] did not come up within 2 s" in res.stdout
    rec = json.loads((out / "summary.json").read_text())
    assert rec["complete"] is False and rec["agents"]["1"]["status"] == "incomplete"
