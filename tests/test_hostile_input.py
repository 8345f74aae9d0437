"""A running fleet attacked from outside: no input stalls it, changes its result, or goes uncounted.

The attacker is a separate process (tests/hostile_client.py, zenoh and msgpack only)
connected to the fleet's router as any outside client can be. On the code before the
fixes this test failed at once: the flood of BLOCK puts on one agent's step key blocked
the world's router for 5 s, every agent's lease expired and the run ended at t = 12 s
of 100 with five dead agents, recorded as complete.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from auvfleet.engine import run_inproc
from auvfleet.launcher import LaunchOptions, launch
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.record import comparable

from .conftest import EXAMPLES, pid_alive

HERE = Path(__file__).parent

#: no process of the fleet may exceed this resident size while it is attacked (MB);
#: measured: world 75-90 MB, agents 60-70 MB, unattacked about the same
RSS_BOUND_MB = 250

#: the link lease an auvfleet session announces (protocol/zenoh_config.py make_config): a router
#: silent for longer loses its clients' links, and what they had put and not yet delivered
LEASE_S = 1.0


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def _strip(rec: dict) -> dict:
    c = comparable(rec)
    c.pop("rejected_inputs", None)
    return c


def _launch_example3(tmp_path, **kw) -> tuple[threading.Thread, dict, dict]:
    """Example 3 over Zenoh in a thread: (the thread, its result dict, run.json) once the mission runs."""
    path = EXAMPLES / "example3.toml"
    scn = load_scenario(path)
    result: dict = {}
    opts = LaunchOptions(scenario_path=path, out_dir=tmp_path, **kw)
    runner = threading.Thread(target=lambda: result.update(rec=launch(scn, opts, say=lambda s: None)), daemon=True)
    runner.start()
    deadline = time.monotonic() + 60
    log = tmp_path / "world.log"
    while not (log.exists() and "mission starts" in log.read_text()):
        assert time.monotonic() < deadline, "mission did not start"
        assert runner.is_alive(), "the run ended before the mission started"
        time.sleep(0.05)
    return runner, result, json.loads((tmp_path / "run.json").read_text())


@pytest.mark.parametrize("per_process", [1, 2], ids=["one-agent-a-process", "packed"])
def test_attack_on_every_key_changes_nothing_and_is_counted(tmp_path, per_process):
    """Packed too (--agents-per-process 2): a flood on one agent's key shares its pack's session and inbox."""
    scn = load_scenario(EXAMPLES / "example3.toml")
    runner, result, info = _launch_example3(tmp_path, speed=4.0, agents_per_process=per_process)  # 100 s in 25 s
    peak: dict[str, float] = {}
    sampling = threading.Event()

    def sample() -> None:
        while not sampling.is_set():
            for name, pid in json.loads((tmp_path / "run.json").read_text())["pids"].items():
                mb = _rss_mb(pid)
                if mb is not None:
                    peak[name] = max(peak.get(name, 0.0), mb)
            time.sleep(0.05)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    attack_from = time.time()
    attacker = subprocess.run(
        [sys.executable, str(HERE / "hostile_client.py"), info["endpoint"], info["fleet"],
         "--agents", ",".join(map(str, scn.ids))],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert attacker.returncode == 0, attacker.stderr
    attack_to = time.time()
    report = json.loads(attacker.stdout)
    sent: dict[str, int] = report["sent"]
    runner.join(timeout=90)
    sampling.set()
    sampler.join(timeout=5)
    assert not runner.is_alive(), "the run did not finish"
    rec = result["rec"]

    # the mission ran to its end, every agent alive and arrived, exactly as undisturbed
    assert rec["complete"] and rec["aborted"] is None, rec.get("aborted")
    assert {a["status"] for a in rec["agents"].values()} == {"arrived"}
    assert _strip(rec) == _strip(run_inproc(scn))

    # every bad input that reached the fleet was counted by key (the world sees every key). What
    # reached it is what the attacker put, unless the world fell silent for longer than the link
    # lease it announces (1 s) meanwhile: a loaded machine that did not run it for that long (the
    # record's world_freezes, from over 0.5 s), or the attacker's link closing. Each put had only
    # returned (BLOCK waits for room in the sender's queue, not for arrival), and Zenoh loses what
    # was on the way. Measured, the world SIGSTOPped 1.6 s during the flood: 2,441, 13,048 and
    # 16,796 of 20,062 counted on agent/2/step in three runs, and in the run counted at the world's
    # subscriber callback too, the callback was given exactly the 13,048 the record counts (the
    # loss is in Zenoh, before the world's intake); stopped 0.6 s, all 20,062. Then the counts are
    # bounded by what was put, and a token is counted once for each link it came on.
    stalls = [f for f in rec.get("world_freezes", []) if f["for_s"] >= LEASE_S
              and attack_from - 1 <= f["at"] <= attack_to + f["for_s"] + 1]
    lost = report["links_lost"]
    by_key = rec["rejections"]["by_key"]
    for key, n in sent.items():
        counted = sum(by_key.get(key, {}).values())
        if stalls or lost:
            assert counted <= n, f"{key}: sent {n}, counted {counted} ({by_key.get(key)})"
        else:
            assert counted == n, f"{key}: sent {n}, counted {counted} ({by_key.get(key)}; no stall of the world, " \
                                 f"no link lost: {rec.get('world_freezes')})"
    for key in ("alive/agent/99", "alive/agent/abc"):  # the unknown agent's token, the non-numeric one
        assert 1 <= sum(by_key.get(key, {}).values()) <= 1 + len(lost) + len(stalls), by_key.get(key)
    assert by_key["agent/2/step"].get("too large", 0) >= 2  # 100 KB and 1 MB (50 MB never arrives)
    # the agent refused what reached it, too (many of the flood's puts are dropped at its queue;
    # after a stall of its router, perhaps all but the first bad inputs: 62 in the stalled run measured)
    assert rec["rejections"]["by_agent"].get("2", 0) > (0 if stalls or lost else 100)

    assert peak, "no process was sampled"
    assert max(peak.values()) < RSS_BOUND_MB, peak
    for name, p in rec["processes"].items():
        assert not pid_alive(p["pid"]), f"{name} is still running"


_HOLD_TOKEN = """
import json, sys, time, zenoh
conf = zenoh.Config()
for k, v in {"mode": "client", "connect/endpoints": [sys.argv[1]], "scouting/multicast/enabled": False}.items():
    conf.insert_json5(k, json.dumps(v))
with zenoh.open(conf) as s:
    token = s.liveliness().declare_token(sys.argv[2])
    print("held", flush=True)
    sys.stdin.read()  # until the test closes our stdin
    token.undeclare()
"""


def test_a_death_masked_by_a_forged_token_is_found_by_the_answer_timeout(tmp_path):
    """Someone holds a copy of agent 2's liveliness token, then agent 2 is killed: Zenoh
    keeps the token alive (it counts holders), so only the unanswered step shows the death."""
    runner, result, info = _launch_example3(tmp_path, speed=5.0, answer_timeout=2.0)
    holder = subprocess.Popen([sys.executable, "-c", _HOLD_TOKEN, info["endpoint"], f"auv/{info['fleet']}/alive/agent/2"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        time.sleep(0.5)
        os.kill(info["pids"]["agent-2"], signal.SIGKILL)
        runner.join(timeout=90)
        assert not runner.is_alive(), "the run did not finish"
    finally:
        holder.stdin.close()
        holder.wait(timeout=10)
    rec = result["rec"]
    assert rec["outcome"] == "degraded", rec["outcome"]
    agent2 = rec["agents"]["2"]
    assert agent2["status"] == "dead" and agent2["fault"]["kind"] == "timeout", agent2["fault"]
    # the others flew on and arrived (the formation minus agent 2, and its child 4 perhaps lost for a while)
    assert all(a["status"] in ("arrived", "missed", "lost") for i, a in rec["agents"].items() if i != "2")
    assert rec["agents"]["1"]["status"] == "arrived"
    for name, p in rec["processes"].items():
        assert not pid_alive(p["pid"]), f"{name} is still running"
