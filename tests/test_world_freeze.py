"""The world's own freeze (SIGSTOP, a debugger, a paused machine) is not its agents' death.

While the world is stopped its agents' leases expire and their links close; when it runs
again it sees every token vanish at once. world/freeze.py notices the freeze, and the
shell holds those losses for HOLD_S: agents that reconnect go on, one that does not is
dead after all.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.freeze import GAP_S, FreezeWatch
from auvfleet.world.events import read_events
from auvfleet.world.record import comparable
from auvfleet.world.replay import rebuild_record

from .conftest import EXAMPLES, ROOT, pid_alive


def test_the_heartbeat_notes_a_gap_and_holds_for_a_while():
    watch = FreezeWatch(hold_s=5.0, start=False)
    try:
        t = time.monotonic()
        watch._beat(t)
        watch._beat(t + 0.05)
        assert not watch.recent(t + 0.06) and watch.freezes == []
        watch._beat(t + 0.05 + GAP_S + 2.0)  # stopped 2.5 s
        assert len(watch.freezes) == 1 and abs(watch.freezes[0][1] - (GAP_S + 2.0)) < 1e-9
        now = t + 0.05 + GAP_S + 2.0
        held = []
        while now < t + 9.0:  # beating again every 0.05 s: recent for the hold (5 s), then not
            now += 0.05
            watch._beat(now)
            held.append(watch.recent(now))
        assert len(watch.freezes) == 1
        assert 4.9 / 0.05 <= sum(held) <= 5.0 / 0.05 and held[0] and not held[-1]
    finally:
        watch.close()


def test_a_world_whose_heartbeat_has_not_run_yet_counts_as_frozen():
    watch = FreezeWatch()  # its thread beats every BEAT_S
    try:
        time.sleep(0.2)
        assert not watch.recent()
        assert watch.recent(time.monotonic() + GAP_S + 0.1)  # (as if the process had been stopped since)
    finally:
        watch.close()


def _run(out, *, during_freeze=None, freeze_s=3.0):
    """example 3 at 5x as ``auvfleet run``; the world SIGSTOPped ``freeze_s`` s, 1.5 s into the mission."""
    proc = subprocess.Popen([sys.executable, "-m", "auvfleet.cli", "run", str(EXAMPLES / "example3.toml"),
                             "--out", str(out), "--speed", "5", "--no-plots"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)  # fmt: skip
    pids: dict[str, int] = {}
    world = None
    try:
        log = out / "world.log"
        deadline = time.monotonic() + 60
        while not (log.exists() and "mission starts" in log.read_text()):
            assert time.monotonic() < deadline and proc.poll() is None, "the mission did not start"
            time.sleep(0.05)
        pids = json.loads((out / "run.json").read_text())["pids"]
        world = pids["world"]
        time.sleep(1.5)
        os.kill(world, signal.SIGSTOP)
        if during_freeze:
            during_freeze(pids)
        time.sleep(freeze_s)
        os.kill(world, signal.SIGCONT)
        proc.wait(timeout=60)
    finally:
        if world is not None and pid_alive(world):
            os.kill(world, signal.SIGCONT)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in pids.values():  # (what the run started, if it did not stop it)
            if pid_alive(pid):
                os.kill(pid, signal.SIGKILL)
    return proc, json.loads((out / "summary.json").read_text())


def test_a_frozen_world_resumes_with_every_agent_and_the_same_record(tmp_path):
    proc, rec = _run(tmp_path / "run")
    assert proc.returncode == 0, proc.stdout.read()[-3000:]
    assert rec["outcome"] == "complete", {a: v["fault"] for a, v in rec["agents"].items()}
    assert comparable(rec) == comparable(run_inproc(load_scenario(EXAMPLES / "example3.toml")))
    assert [f["for_s"] >= 2.5 for f in rec["world_freezes"]] == [True]
    assert 0 < rec["world_freezes"][0]["t"] < 100
    assert "freeze of this world" in (tmp_path / "run" / "world.log").read_text()
    # journaled: the record rebuilt from events.jsonl has it too
    journal, _ = read_events(tmp_path / "run" / "events.jsonl")
    assert [e["freeze"] for e in journal if e["kind"] == "freeze"] == rec["world_freezes"]
    assert rebuild_record(journal)["world_freezes"] == rec["world_freezes"]


def test_an_agent_killed_while_the_world_was_frozen_is_dead_after_the_hold(tmp_path):
    proc, rec = _run(tmp_path / "run", during_freeze=lambda pids: os.kill(pids["agent-3"], signal.SIGKILL))
    assert proc.returncode == 3, proc.stdout.read()[-3000:]
    assert rec["outcome"] == "degraded"
    agents = rec["agents"]
    assert agents["3"]["status"] == "dead" and agents["3"]["fault"]["kind"] == "killed", agents["3"]["fault"]
    assert all(agents[a]["fault"] is None for a in ("1", "2", "4", "5")), {a: v["fault"] for a, v in agents.items()}
    assert len(rec["world_freezes"]) == 1


def test_a_link_hold_holds_while_the_link_is_down_and_briefly_after_it_is_back():
    from auvfleet.world.freeze import LinkHold

    hold = LinkHold(hold_s=10.0, back_s=2.0)
    assert not hold.holding(0.0) and hold.poll(0.0, linked=True) is None  # nothing lost: nothing held
    assert hold.went(100.0) and not hold.went(100.1)  # one outage, however many tokens go with it
    assert hold.holding(105.0) and hold.poll(105.0, linked=False) is None  # still down
    assert hold.poll(106.0, linked=True) == pytest.approx(6.0)  # back: the outage, once
    assert hold.poll(106.5, linked=True) is None
    assert hold.holding(107.9) and not hold.holding(108.1)  # tokens had 2 s to come back
    hold.clear()
    assert hold.down_since is None and hold.went(200.0)  # a new outage
    assert hold.holding(209.9) and not hold.holding(210.0)  # never past hold_s, link back or not
