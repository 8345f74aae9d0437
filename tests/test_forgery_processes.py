"""Forgeries on a running plain-mode fleet over Zenoh are visible in its record (issue 24, rows 4-5).

``auvfleet run`` of example 3 as processes; an outside client (tests/forger_client.py,
zenoh and msgpack only) forges:

* row 4: agent 2 is stopped (SIGSTOP) while the world waits for it, the client puts a
  forged Ack (a dive at 4 u_max) for its pending step, then agent 2 resumes and sends
  its own: the record counts a ``conflicting ack``, agent 2 is ``diverged``, the run is
  ``degraded`` and ``auvfleet run`` exits 3 (before issue 24: ``complete``, exit 0);
* row 5: a forged Step to agent 2: its rejection says that agent 2 may act on it (not
  that it refused it), agent 2 is ``diverged``, and agent 2 counted the second, different
  step it saw with that number (``by_agent``), exit 3.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from auvfleet.world.record import EXIT_CODES

from .conftest import EXAMPLES, ROOT, pid_alive

HERE = Path(__file__).parent


def _start(out: Path, speed: float = 4.0) -> tuple[subprocess.Popen, dict]:
    cmd = [sys.executable, "-m", "auvfleet.cli", "run", str(EXAMPLES / "example3.toml"), "--out", str(out),
           "--speed", f"{speed:g}", "--no-plots"]
    run = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 90
    log = out / "world.log"
    while not (log.exists() and "mission starts" in log.read_text()):
        if run.poll() is not None or time.monotonic() > deadline:
            run.kill()
            raise AssertionError(f"the mission did not start: {run.communicate()[0][-3000:]}")
        time.sleep(0.05)
    return run, json.loads((out / "run.json").read_text())


def _forger(info: dict, mode: str, pid: int | None = None) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, str(HERE / "forger_client.py"), info["endpoint"], info["fleet"], "--agent", "2",
                          "--mode", mode, "--u", "60", *(["--pid", str(pid)] if pid else [])],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    return p


def _finish(run: subprocess.Popen, out: Path, *others: subprocess.Popen) -> tuple[int, dict]:
    try:
        text, _ = run.communicate(timeout=180)
    finally:
        for p in (run, *others):
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
    rec = json.loads((out / "summary.json").read_text())
    for name, p in rec["processes"].items():
        assert not pid_alive(p["pid"]), f"{name} is still running"
    return run.returncode, rec


def test_a_forged_ack_for_a_stopped_agent_is_a_conflict_and_the_run_degraded(tmp_path):
    out = tmp_path / "run"
    run, info = _start(out)
    pid = info["pids"]["agent-2"]
    forger = _forger(info, "ack", pid)  # it stops agent 2 (0.4 s) and answers its pending step for it
    try:
        time.sleep(1.0)  # a few stops in
        forger.stdin.write("go\n")
        forger.stdin.flush()
        said = forger.stdout.readline().strip()
        assert said.startswith("forged"), said
    finally:
        if pid_alive(pid):
            os.kill(pid, signal.SIGCONT)  # (the forger did; again in case it failed half-way)
    rc, rec = _finish(run, out, forger)
    a2 = rec["agents"]["2"]
    assert rec["rejections"]["by_key"]["agent/2/ack"].get("conflicting ack", 0) >= 1, rec["rejections"]
    assert a2["fault"] is not None and a2["fault"]["kind"] == "diverged", a2["fault"]
    assert a2["world_saturated"] >= 1  # the forged dive, cut to u_max
    assert rec["outcome"] == "degraded" and rc == EXIT_CODES["degraded"] == 3, (rc, rec["outcome"], rec["aborted"])


def test_a_forged_step_is_said_to_act_and_the_run_degraded(tmp_path):
    out = tmp_path / "run"
    run, info = _start(out)
    forger = _forger(info, "step")
    time.sleep(1.0)
    forger.stdin.write("go\n")
    forger.stdin.flush()
    assert forger.stdout.readline().strip().startswith("forged")
    rc, rec = _finish(run, out, forger)
    first = [r for r in rec["rejections"]["first"] if r["key"] == "agent/2/step"]
    assert first and all("refuses it too" not in r["why"] for r in first), first
    assert any("may act on it" in r["why"] for r in first), first
    assert rec["agents"]["2"]["fault"]["kind"] == "diverged", rec["agents"]["2"]["fault"]
    assert rec["rejections"]["by_agent"].get("2", 0) >= 1, rec["rejections"]  # agent 2 saw two different steps
    assert rec["outcome"] == "degraded" and rc == 3, (rc, rec["outcome"])
