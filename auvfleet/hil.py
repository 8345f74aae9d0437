"""``auvfleet run SCENARIO --hil N``: the mission with agent N on its hardware shell, on the bench.

The world core runs here, as in ``--transport inproc``; agent N runs as its own process,
``auvfleet agent SCENARIO --id N --hardware HW.toml``, and knows nothing of the world:
it reads fixes from a real gpsd, dives through MAVLink and talks on a serial line, all
played by the world (world/hil/devices.py, world/hil/bridge.py). The pace is the
vehicle's: real time (``--speed`` does not apply). Only a lone agent for now (the
scenario has one vehicle): see docs/at-sea.md, "Hardware in the loop".

Everything it starts (the agent, gpsd) is ended by pid, and every pty closed, even on
failure (:func:`run_hil`'s ``finally``).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from auvfleet.mission.geo import Datum
from auvfleet.protocol.scenario import Scenario
from auvfleet.world.core import WorldCore
from auvfleet.world.hil.bridge import HilBridge, HilError
from auvfleet.world.hil.devices import VehicleDevices
from auvfleet.world.record import build_record

__all__ = ["run_hil", "HilError", "DEFAULT_DATUM", "hil_refusal"]

#: the bench's datum when the user gives none: off Marseille (any open water will do)
DEFAULT_DATUM = Datum(43.295, 5.372)


def hil_refusal(scenario: Scenario, agent_id: int) -> str | None:
    """Why ``--hil agent_id`` cannot fly this scenario (None: it can)."""
    if agent_id not in scenario.ids:
        return f"--hil {agent_id}: no such agent (agents {scenario.ids})"
    if len(scenario.ids) != 1:
        return (f"--hil flies a lone agent for now: this scenario has {len(scenario.ids)} agents (radio between a "
                "real-time vehicle and simulated ones is not played; docs/at-sea.md)")
    a = scenario.agent(agent_id)
    if a.clock.offset or a.clock.skew or a.clock.tau or a.clock.tau_std:
        return "--hil: the vehicle's clock is its own; leave [agents.clock] out"
    return None


def run_hil(
    scenario: Scenario, *, scenario_path: Path, agent_id: int, out_dir: Path, seed: int | None = None,
    datum: Datum = DEFAULT_DATUM, answer_timeout: float = 60.0, log_level: str = "info", strategy: str | None = None,
) -> dict[str, Any]:
    """Fly the mission with agent ``agent_id`` on the bench; return the run record (as run_inproc's)."""
    why = hil_refusal(scenario, agent_id)
    if why is not None:
        raise ValueError(why)
    out_dir.mkdir(parents=True, exist_ok=True)
    t_wall = time.perf_counter()
    world = WorldCore(scenario, seed=seed, strategy=strategy, transport="hil")
    max_payload = scenario.radio.max_frame_bytes or 65535
    dev = VehicleDevices(agent_id=agent_id, datum=datum, max_payload=max_payload)
    agent: subprocess.Popen | None = None
    record_dir = out_dir / f"vehicle-{agent_id}"
    try:
        dev.open()
        hw = out_dir / f"hw-{agent_id}.toml"
        hw.write_text(dev.hardware_toml(record_dir=record_dir, linger=0.5, start_timeout=answer_timeout))
        stderr = (out_dir / f"agent-{agent_id}.stderr").open("wb")
        agent = subprocess.Popen(
            [sys.executable, "-m", "auvfleet.cli", "agent", str(scenario_path), "--id", str(agent_id), "--hardware",
             str(hw), "--log-file", str(out_dir / f"agent-{agent_id}.log"), "--log-level", log_level,
             *(["--strategy", strategy] if strategy else [])],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=stderr, start_new_session=True)
        stderr.close()
        bridge = HilBridge(dev, agent_id, record_dir, alive=lambda: agent.poll() is None, timeout=answer_timeout)
        t_mission = time.perf_counter()
        out = world.start()
        while True:
            for i, data in out:
                world.on_ack(i, bridge.answer(data))
            if world.done:
                break
            out = world.advance()
        for i, data in world.shutdown_steps():
            bridge.answer(data)
        mission_s = time.perf_counter() - t_mission
        end = time.monotonic() + 30.0
        while agent.poll() is None and time.monotonic() < end:  # it finishes by itself (record.linger)
            bridge.pump()
            time.sleep(0.01)
    finally:
        if agent is not None and agent.poll() is None:
            agent.send_signal(signal.SIGTERM)
            try:
                agent.wait(timeout=10)
            except subprocess.TimeoutExpired:
                agent.kill()
                agent.wait(timeout=10)
        dev.close()
    record = build_record(world)
    record["wall_s"] = time.perf_counter() - t_wall
    record["mission_s"] = mission_s
    record["hil"] = {
        "agent": agent_id, "pid": agent.pid if agent else None, "exit": agent.returncode if agent else None,
        "gpsd_pids": list(dev.pids), "datum": [datum.lat, datum.lon], "nmea_fixes": dev.nmea_written,
        "departure_latency_s": list(bridge.latencies),
        "mavlink_received": dict(sorted(dev.autopilot.received.items())),
    }
    return record
