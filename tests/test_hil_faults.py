"""Faults at sea in HIL mode (docs/at-sea.md, "Faults at sea"): each played by the world on the bench vehicle's
real devices (world/hil/faults.py: a real gpsd fed from a pty, MAVLink over UDP on 127.0.0.1, the modem's pty),
met by the agent process's hardware shell as at sea.

Each test checks the shell's log line, the documented behaviour, a truthful record (the vehicle's own
record.jsonl / summary.json, the world's truth) and that the agent process and gpsd are gone afterwards (by
pid). The fleet ones fly tests/data/hardware/short3.toml (four dives of 4 s, about 21 s of wall time each),
the lone one tests/data/hardware/short.toml (about 20 s): about 62 s in all.
"""

from __future__ import annotations

import json
import math
import re
import time
from pathlib import Path

import pytest

from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.hil.devices import gpsd_available
from auvfleet.world.hil.faults import HilFaults, garbage
from auvfleet.world.hil.nmea import position_quantum
from tests.conftest import pid_alive
from tests.test_hil import SHORT, SHORT3, _fleet_against_simulation

pytestmark = pytest.mark.skipif(gpsd_available() is None, reason="gpsd is not installed (apt-get install gpsd)")

Q = math.hypot(*position_quantum(43.295))
ARM, SET_MODE = 400, 176  # MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE


def _gone(hil: dict) -> None:
    assert not pid_alive(hil["hil"]["pid"]) and not any(pid_alive(p) for p in hil["hil"]["gpsd_pids"])


def _own(tmp_path: Path, agent: int = 3) -> tuple[list[dict], dict, str]:
    d = tmp_path / f"vehicle-{agent}"
    rec = [json.loads(s) for s in (d / "record.jsonl").read_text().splitlines()]
    return rec, json.loads((d / "summary.json").read_text()), (tmp_path / f"agent-{agent}.log").read_text()


def test_hil_fault_autopilot_never_acknowledges_the_arming(tmp_path):
    """The autopilot's HEARTBEAT and telemetry go on but it never answers MAV_CMD_COMPONENT_ARM_DISARM: each
    arming is sent 3 times (autopilot.retries, 1 s apart), then the dive fails; no time is left for a second
    try in a 4 s dive, so the vehicle stays surfaced, its record says dive_failed, and its stops come at each
    dive's end; the formation goes on."""
    from auvfleet.hil import run_hil_fleet

    scn = load_scenario(SHORT3)
    hil = run_hil_fleet(scn, scenario_path=SHORT3, agent_id=3, out_dir=tmp_path, seed=1,
                        faults=HilFaults(ignore=frozenset({ARM})))
    rec, summary, log = _own(tmp_path)
    assert log.count("dive failed (arm: no COMMAND_ACK after 3 tries)") == 4
    assert "commanding it again" not in log
    failed = [r for r in rec if r["kind"] == "dive_failed"]
    assert [r["k"] for r in failed] == [0, 1, 2, 3] and all(r["tries"] == 1 for r in failed)
    assert summary["autopilot"]["sent"]["COMMAND_LONG"] == 1 + 12  # the guided mode once (acked), 4 x 3 armings
    a3 = hil["agents"]["3"]
    assert [s["k"] for s in a3["stops"]] == [0, 1, 2, 3, 4]
    assert all(s["x_true"] == [-30.0, -30.0] for s in a3["stops"])  # it never left its start
    assert all(s["current"] is None for s in a3["stops"][1:])  # the world saw no dive
    assert hil["agents"]["1"]["status"] == hil["agents"]["2"]["status"] == "arrived"
    _gone(hil)


def test_hil_faults_silent_autopilot_garbage_and_a_gps_time_jump(tmp_path):
    """Three faults in one flight (at different times, on different devices; one flight of 21 s instead of
    three), each one the agent must ride out with its record the simulated run's, within the HIL tolerance:

    - the autopilot answers nothing from 0.2 s to 3.5 s (in the first dive): the shell logs the link lost and
      back; the dive goes on by the vehicle's clock (the autopilot holds its last target) and the climb is
      commanded at its end;
    - 300 bytes of line noise on the modem at each stop, between the frames it hears: counted and dropped by
      reason (summary.json, the log); every frame around them arrives (no lost round, every report);
    - from 6 s on, the receiver's time (NMEA) is 3600 s behind: the clock jump of the GPS - vehicle clock
      offset is logged, the mission clock (monotonic) is unaffected, and the later fixes (older by the
      receiver's time than the last one taken) are still taken.
    """
    noise = tuple((t, garbage(300, seed=i)) for i, t in enumerate((0.6, 4.6, 8.6, 12.6)))
    faults = HilFaults(autopilot_silent=(0.2, 3.5), radio_garbage=noise, gps_time_jump=(6.0, -3600.0))
    hil = _fleet_against_simulation(tmp_path, SHORT3, frames=20, reports=12, faults=faults)
    assert hil["hil"]["faults_played"] == {"autopilot silent": 1, "radio garbage": 4, "gps time jump": 1}
    rec, summary, log = _own(tmp_path)
    assert summary["status"] == "arrived" and summary["stops"] == 5 and summary["lost_rounds"] == []
    # the silent autopilot
    assert "autopilot: link lost (no HEARTBEAT for 3." in log
    assert log.index("autopilot: link lost") < log.index("autopilot: link back")
    # the garbage
    dropped = summary["radio"]["dropped"]
    assert sum(dropped.values()) >= 4 and set(dropped) <= {"not cobs", "partial", "length", "crc", "version",
                                                          "too large", "src"}, dropped
    assert "damaged frames dropped" in log
    # the GPS time jump
    jumps = [float(j) for j in re.findall(r"clock jump: GPS - vehicle clock offset changed by ([-+][0-9.]+) s", log)]
    assert len(jumps) == 1 and jumps[0] == pytest.approx(-3600.0, abs=0.1), jumps  # (the offset's own wander)
    assert "the mission clock (monotonic) is unaffected" in log
    assert summary["clock_offset"]["jumps"] == 1
    stops = [r for r in rec if r["kind"] == "stop"]
    assert [s["gps"]["clock_offset"] < -3599 for s in stops] == [False, False, True, True, True]
    # the mission's clock did not jump: each stop its fix's latency after its instant (the GPS's 0.4 s to fix
    # again after surfacing, its 5 Hz, the leader's gathering: under 1.5 s, as in _fleet_against_simulation)
    assert [s["k"] for s in stops] == [0, 1, 2, 3, 4]
    assert all(0.0 <= s["t"] - 4.0 * s["k"] < 1.5 for s in stops), [s["t"] for s in stops]


def test_hil_lone_agent_refused_dive_retries_then_stays_surfaced(tmp_path):
    """The lone-agent --hil path (the world core itself) with every arming denied: the vehicle commands each
    dive twice (autopilot.dive_retries = 1, 1 s apart), then stays surfaced and its record says dive_failed;
    the bridge acks the world at once with a dive of u = 0 (the world core has no surface drift: the vehicle
    drifts with the dive's current), so nothing waits for a dive that will not come (before, the bridge waited
    for the vehicle to go under and raised HilError after answer_timeout, 8 s here). The run ends complete,
    the world's record and the vehicle's agree, nothing is left running."""
    from auvfleet.hil import run_hil

    scn = load_scenario(SHORT)
    t = time.monotonic()
    hil = run_hil(scn, scenario_path=SHORT, agent_id=1, out_dir=tmp_path, seed=1, strategy="h1", answer_timeout=8.0,
                  faults=HilFaults(reject=frozenset({ARM})))
    took = time.monotonic() - t
    rec, summary, log = _own(tmp_path, agent=1)
    assert hil["outcome"] == "complete" and hil["hil"]["exit"] == 0
    assert [d["k"] for d in hil["hil"]["dives_failed"]] == [0, 1, 2, 3]
    assert all(d["tries"] == 2 and d["why"] == "arm: COMMAND_ACK MAV_RESULT_DENIED" for d in hil["hil"]["dives_failed"])
    assert log.count("dive failed (arm: COMMAND_ACK MAV_RESULT_DENIED)") == 8
    assert log.count("the vehicle stays surfaced") == 4
    h = hil["agents"]["1"]
    assert [s["k"] for s in h["stops"]] == [0, 1, 2, 3, 4]
    for k in range(1, 5):  # u = 0 in the world: each stop is the last one moved by the current only
        a, b = h["stops"][k - 1], h["stops"][k]
        dt = b["t"] - a["t"]
        assert b["x"] == pytest.approx([a["x"][0] + b["current"][0] * dt, a["x"][1] + b["current"][1] * dt], abs=1e-6)
        assert math.dist(b["x_fix"], b["x"]) <= Q  # and the vehicle's fix said so, through gpsd
    own = [r for r in rec if r["kind"] == "stop"]
    assert [r["k"] for r in own] == [0, 1, 2, 3, 4] and summary["counters"]["dives failed"] == 4
    assert took < 60.0, took  # 16 s of mission and the agent's start: no answer_timeout waited
    _gone(hil)
