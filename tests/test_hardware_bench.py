"""``auvfleet agent SCENARIO --id N --hardware HW.toml`` end to end, on real devices, in real time.

The agent runs as its own process with its hardware shell. Its devices are played by
world.hil.devices: a real gpsd (Debian's, -N -n on a free 127.0.0.1 port) reading NMEA
from a pty, the autopilot as a MAVLink endpoint on 127.0.0.1 UDP, the radio modem a pty.
The player moves the vehicle with its commanded velocity and a constant current while
it is submerged (eq. 2.5). tests/data/hardware/short.toml: 4 dives of 4 s (16 s).
Afterwards the agent and gpsd are gone (by pid) and every pty is closed.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from auvfleet.mission.geo import Datum
from auvfleet.world.hil.devices import VehicleDevices, gpsd_available
from auvfleet.world.hil.nmea import position_quantum
from tests.conftest import pid_alive

pytestmark = pytest.mark.skipif(gpsd_available() is None, reason="gpsd is not installed (apt-get install gpsd)")

SHORT = Path(__file__).parent / "data" / "hardware" / "short.toml"
CURRENT = (-0.5, 0.4)


def _fly(tmp_path: Path, *, extra_toml: str = "", limit: float = 60.0, radio_noise: bool = False):
    datum = Datum(43.295, 5.372)
    record = tmp_path / "vehicle"
    log = tmp_path / "agent.log"
    with VehicleDevices(agent_id=1, datum=datum) as dev:
        hw = tmp_path / "hw.toml"
        hw.write_text(dev.hardware_toml(record_dir=record, linger=0.5) + extra_toml)
        agent = subprocess.Popen([sys.executable, "-m", "auvfleet.cli", "agent", str(SHORT), "--id", "1",
                                  "--hardware", str(hw), "--log-file", str(log)],
                                 stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        x = [0.0, 0.0]
        truth: list[tuple[float, tuple[float, float], bool]] = []
        t_start = time.monotonic()
        last = t_start
        noise_at = 6.0
        try:
            while agent.poll() is None and time.monotonic() - t_start < limit:
                now = time.monotonic()
                dt, last = now - last, now
                ap = dev.autopilot
                if ap.submerged:
                    vn, ve, _ = ap.velocity
                    x[0] += (ve + CURRENT[0]) * dt
                    x[1] += (vn + CURRENT[1]) * dt
                dev.pump(now=now - t_start, wall=time.time(), x=(x[0], x[1]))
                truth.append((now - t_start, (x[0], x[1]), ap.submerged))
                if radio_noise and now - t_start > noise_at:
                    dev.hear(os.urandom(200) + b"\x00")
                    noise_at += 3.0
                time.sleep(0.005)
        finally:
            if agent.poll() is None:
                agent.kill()
            agent.wait(timeout=10)
            err = agent.stderr.read().decode(errors="replace")
            agent.stderr.close()
        gpsd_pids = list(dev.pids)
        nmea = dev.nmea_written
        endpoint = dev.autopilot
    return {"rc": agent.returncode, "pid": agent.pid, "gpsd_pids": gpsd_pids, "record": record, "err": err,
            "log": log.read_text() if log.exists() else "", "x": tuple(x), "truth": truth, "nmea": nmea,
            "endpoint": endpoint}


def test_the_agent_flies_a_mission_on_real_gpsd_mavlink_and_a_serial_modem(tmp_path):
    r = _fly(tmp_path)
    assert r["rc"] == 0, r["err"][-2000:] + r["log"][-3000:]
    stops = [json.loads(s) for s in (r["record"] / "stops.jsonl").read_text().splitlines()]
    summary = json.loads((r["record"] / "summary.json").read_text())
    assert [s["k"] for s in stops] == [0, 1, 2, 3, 4] and summary["status"] == "arrived"
    assert summary["gpsd"]["version"].startswith("3.")  # a real gpsd 3.x answered (3.22 on Debian 12)
    assert summary["autopilot"]["sent"]["COMMAND_LONG"] == 2  # set mode, arm: once, both acknowledged
    assert summary["autopilot"]["received"]["COMMAND_ACK"] == 2
    assert summary["autopilot"]["sent"]["SET_POSITION_TARGET_LOCAL_NED"] >= 8
    assert r["endpoint"].received["HEARTBEAT"] >= 10  # the agent's 1 Hz heartbeat, over ~16 s
    assert abs(summary["clock_offset"]["last"]) < 0.5  # GPS time is this machine's clock, plus the way through gpsd
    # every fix is the true position at the surface, to NMEA's precision (1e-6 arc-minute)
    qx, qy = position_quantum(43.295)
    for s in stops:
        t_fix = s["gps"]["time"]
        assert s["gps"]["eph"] == pytest.approx(17.1)  # gpsd's eph for HDOP 0.9
        # the truth while surfaced around the fix: the vehicle does not move at the surface
        near = [x for t, x, sub in r["truth"] if not sub]
        assert min(math.dist(s["x"], x) for x in near) <= math.hypot(qx, qy)
        assert t_fix is not None
    # the law (h1, eq. 2.27) reaches the target within epsilon against the current
    assert math.dist(stops[-1]["x"], (40.0, 30.0)) < 10.0
    assert math.dist(r["x"], (40.0, 30.0)) < 10.0
    # each stop's clock reading: after its schedule time t_k = 4k, by the surfacing and one GPS period
    for s in stops[1:]:
        assert 4.0 * s["k"] <= s["t"] <= 4.0 * s["k"] + 1.0
    # nothing is left: the agent, gpsd
    assert not pid_alive(r["pid"]) and not any(pid_alive(p) for p in r["gpsd_pids"])


def test_garbage_on_the_modem_on_the_real_serial_line(tmp_path):
    r = _fly(tmp_path, radio_noise=True)
    assert r["rc"] == 0, r["err"][-2000:] + r["log"][-3000:]
    summary = json.loads((r["record"] / "summary.json").read_text())
    assert summary["status"] == "arrived"
    assert sum(summary["radio"]["dropped"].values()) >= 2 and summary["radio"]["frames"] == 0
    assert "damaged frames dropped" in r["log"]
    assert not any(pid_alive(p) for p in r["gpsd_pids"])
