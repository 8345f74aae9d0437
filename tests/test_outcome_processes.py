"""Exit codes of ``auvfleet run`` over Zenoh processes, one per outcome, and what the record says.

Each test runs the real CLI as a subprocess on loopback, acts on the processes it
started (their pids from run.json), is bounded in time and leaves nothing behind.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

from auvfleet.world.record import EXIT_CODES

from .conftest import EXAMPLES, ROOT, pid_alive
from .test_outcome import UNREACHABLE, impossible


def _run_cli(args: list[str], out: Path, act: Callable[[dict], None] | None = None, timeout: float = 90) -> tuple[
        subprocess.Popen, dict, str]:
    """``auvfleet run ARGS --out OUT --no-plots``; ``act(run_json)`` once the mission runs. Returns (proc, record, stdout)."""
    proc = subprocess.Popen([sys.executable, "-m", "auvfleet.cli", "run", *args, "--out", str(out), "--no-plots"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    info: dict = {}
    try:
        if act is not None:
            log = out / "world.log"
            deadline = time.monotonic() + 60
            while not (log.exists() and "mission starts" in log.read_text()):
                assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
                assert time.monotonic() < deadline, "the mission did not start"
                time.sleep(0.05)
            info = json.loads((out / "run.json").read_text())
            act(info)
        text, _ = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        for pid in json.loads((out / "run.json").read_text())["pids"].values() if (out / "run.json").exists() else ():
            if pid_alive(pid):  # never expected; our own children only
                os.kill(pid, signal.SIGCONT)
                os.kill(pid, signal.SIGKILL)
    rec = json.loads((out / "summary.json").read_text())
    for name, p in rec["processes"].items():
        assert not pid_alive(p["pid"]), f"{name} (pid {p['pid']}) is still running"
    return proc, rec, text


def test_a_complete_run_exits_0(tmp_path):
    proc, rec, text = _run_cli([str(EXAMPLES / "example1.toml")], tmp_path)
    assert proc.returncode == EXIT_CODES["complete"] == 0, text
    assert rec["outcome"] == "complete" and rec["complete"] is True
    assert rec["agents"]["1"]["fault"] is None and rec["agents"]["1"]["status"] == "arrived"
    assert "outcome: complete" in text


def test_a_killed_follower_makes_the_run_degraded_exit_3(tmp_path):
    def kill(info: dict) -> None:
        time.sleep(0.5)
        os.kill(info["pids"]["agent-5"], signal.SIGKILL)

    proc, rec, text = _run_cli([str(EXAMPLES / "example3.toml"), "--speed", "20"], tmp_path, kill)
    assert proc.returncode == EXIT_CODES["degraded"] == 3, text
    assert rec["outcome"] == "degraded" and rec["complete"] is False and rec["aborted"] is None
    a5 = rec["agents"]["5"]
    assert a5["status"] == "dead"
    assert a5["fault"]["kind"] == "killed" and a5["fault"]["signal"] == "SIGKILL" and a5["fault"]["returncode"] == -9
    assert 0 < a5["fault"]["t"] < 100
    assert all(rec["agents"][i]["fault"] is None and rec["agents"][i]["status"] == "arrived" for i in "1234")
    # the summary table says it plainly
    assert "outcome: degraded" in text and "killed SIGKILL" in text and "agent 5: killed" in text


def test_a_follower_frozen_past_its_lease_is_recorded_lease_exit_3(tmp_path):
    """SIGSTOP a follower for 3 s (the Zenoh lease is 1 s), then SIGCONT: the world declared it
    dead within about a second, but the process lived on: kind ``lease``, not ``killed``."""
    frozen: dict = {}

    def freeze(info: dict) -> None:
        pid = info["pids"]["agent-4"]
        time.sleep(0.3)
        os.kill(pid, signal.SIGSTOP)
        frozen["pid"] = pid
        try:
            time.sleep(3.0)
        finally:
            os.kill(pid, signal.SIGCONT)

    proc, rec, text = _run_cli([str(EXAMPLES / "example3.toml"), "--speed", "10"], tmp_path, freeze)
    assert frozen, "the agent was never frozen"
    assert proc.returncode == EXIT_CODES["degraded"], text
    a4 = rec["agents"]["4"]
    # it came back after SIGCONT and was re-admitted (tests/test_rejoin.py): not dead, but restarted
    assert a4["status"] != "dead" and a4["restarts"] == 1, (a4["status"], a4["restarts"])
    assert a4["fault"]["kind"] == "lease", a4["fault"]
    assert "lease expired" in a4["fault"]["why"]
    assert rec["outcome"] == "degraded"
    assert "lease" in text


def test_an_interrupted_world_makes_the_run_aborted_exit_4(tmp_path):
    def interrupt(info: dict) -> None:
        time.sleep(0.5)
        os.kill(info["pids"]["world"], signal.SIGINT)

    proc, rec, text = _run_cli([str(EXAMPLES / "example3.toml"), "--speed", "10"], tmp_path, interrupt)
    assert proc.returncode == EXIT_CODES["aborted"] == 4, text
    assert rec["outcome"] == "aborted" and rec["complete"] is False
    assert "interrupted by signal" in rec["aborted"]
    assert "outcome: aborted" in text


def test_a_forced_impossible_mission_over_zenoh_misses_every_target(tmp_path):
    path = impossible(tmp_path)
    proc, rec, text = _run_cli([str(path), "--force"], tmp_path / "run")
    assert proc.returncode == EXIT_CODES["complete"], text
    assert rec["forced"] == [UNREACHABLE]
    assert all(a["status"] == "missed" and not a["reached"] for a in rec["agents"].values())
