"""``auvfleet run SCENARIO --hil N``: the mission with agent N on its hardware shell, on the bench.

The world core runs here, as in ``--transport inproc``; agent N runs as its own process,
``auvfleet agent SCENARIO --id N --hardware HW.toml``, and knows nothing of the world:
it reads fixes from a real gpsd, dives through MAVLink and talks on a serial line, all
played by the world (world/hil/devices.py, world/hil/bridge.py). The pace is the
vehicle's: real time (``--speed`` does not apply). A lone agent flies against the world
core itself (:func:`run_hil`); in a fleet (:func:`run_hil_fleet`) the other agents fly on
the same hardware shell in this process, their devices played directly, and the world is
the bench's sea, a real-time loop moving each dive with the world's own physics
(world/hil/sea.py, world/physics.py; docs/at-sea.md, "On the bench").

Everything it starts (the agent, gpsd) is ended by pid, and every pty closed, even on
failure (:func:`run_hil`'s ``finally``).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from auvfleet.mission.geo import Datum
from auvfleet.protocol.scenario import Scenario
from auvfleet.signals import end_process
from auvfleet.world.core import WorldCore
from auvfleet.world.hil.bridge import HilBridge, HilError
from auvfleet.world.hil.devices import VehicleDevices
from auvfleet.world.hil.faults import HilFaults
from auvfleet.world.hil.sea import ACQUIRE_S, ANTENNA_S, Sea
from auvfleet.world.record import build_record

__all__ = ["run_hil", "run_hil_fleet", "HilError", "HilFaults", "DEFAULT_DATUM", "hil_refusal"]

_SAME_TICK = 0.05  # s: a surfacing this close after a stop's fix time is the one that ended there (run_hil_fleet)

#: the bench's datum when the user gives none: off Marseille (any open water will do)
DEFAULT_DATUM = Datum(43.295, 5.372)


def hil_refusal(scenario: Scenario, agent_id: int) -> str | None:
    """Why ``--hil agent_id`` cannot fly this scenario (None: it can)."""
    if agent_id not in scenario.ids:
        return f"--hil {agent_id}: no such agent (agents {scenario.ids})"
    for a in scenario.agents:
        if a.clock.offset or a.clock.skew or a.clock.tau or a.clock.tau_std:
            return f"--hil: every vehicle's clock is its own (agent {a.id} has [agents.clock]); leave it out"
    if scenario.gps.noise_std:
        return "--hil: the fixes are the vehicle's true position to NMEA's precision: leave gps.noise_std out"
    if len(scenario.ids) > 1 and (scenario.radio.loss or scenario.radio.latency or scenario.radio.bitrate
                                  or scenario.radio.min_interval or scenario.radio.outages):
        return "--hil plays the radio's range only: leave radio.loss, latency, bitrate, min_interval and outages out"
    return None


def run_hil(
    scenario: Scenario, *, scenario_path: Path, agent_id: int, out_dir: Path, seed: int | None = None,
    datum: Datum = DEFAULT_DATUM, answer_timeout: float = 60.0, log_level: str = "info", strategy: str | None = None,
    faults: HilFaults | None = None,
) -> dict[str, Any]:
    """Fly the mission with agent ``agent_id`` on the bench; return the run record (as run_inproc's).

    ``faults``: the bench vehicle's fault schedule (world/hil/faults.py), its times from the world's first
    step; the record's ``hil.faults_played`` says what was played, ``hil.dives_failed`` the dives the
    vehicle could not start (acked to the world as u = 0: world/hil/bridge.py).
    """
    why = hil_refusal(scenario, agent_id)
    if why is not None or len(scenario.ids) != 1:
        raise ValueError(why or "run_hil flies a lone agent (run_hil_fleet a fleet)")
    out_dir.mkdir(parents=True, exist_ok=True)
    t_wall = time.perf_counter()
    world = WorldCore(scenario, seed=seed, strategy=strategy, transport="hil")
    max_payload = scenario.radio.max_frame_bytes or 65535
    dev = VehicleDevices(agent_id=agent_id, datum=datum, max_payload=max_payload, faults=faults or HilFaults())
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
        bridge = HilBridge(dev, agent_id, record_dir, alive=lambda: agent.poll() is None, timeout=answer_timeout,
                           pid=agent.pid)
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
        end_process(agent)
        dev.close()
    record = build_record(world)
    record["wall_s"] = time.perf_counter() - t_wall
    record["mission_s"] = mission_s
    record["hil"] = {
        "agent": agent_id, "pid": agent.pid if agent else None, "exit": agent.returncode if agent else None,
        "gpsd_pids": list(dev.pids), "datum": [datum.lat, datum.lon], "nmea_fixes": dev.nmea_written,
        "departure_latency_s": list(bridge.latencies), "dives_failed": list(bridge.dives_failed),
        "faults_played": dict(dev.faults_played),
        "mavlink_received": dict(sorted(dev.autopilot.received.items())),
    }
    return record


# ---------------------------------------------------------------------------------------------------------
# a fleet: agent N on its hardware shell and devices, the others simulated on theirs, in real time


def run_hil_fleet(
    scenario: Scenario, *, scenario_path: Path, agent_id: int, out_dir: Path, seed: int | None = None,
    datum: Datum = DEFAULT_DATUM, log_level: str = "info", strategy: str | None = None, lead_s: float = 3.0,
    tick: float = 0.005, gps_hz: float = 5.0, quiet: float = 0.3, antenna_s: float = ANTENNA_S,
    acquire_s: float = ACQUIRE_S, reject: frozenset[int] = frozenset(), gps_off: tuple[float, float] | None = None,
    gps_toml: str = "", faults: HilFaults | None = None,
) -> dict[str, Any]:
    """Fly a fleet in real time: agent ``agent_id`` as its own process on real devices (gpsd on a pty, MAVLink
    over UDP, a radio pty), every other agent's unchanged core on the same hardware shell in this process
    (:class:`~auvfleet.bench_vehicle.BenchVehicle`) with its devices played directly.

    The world here is the bench's sea (world/hil/sea.py), not the world core: each dive moves as the world's
    physics moves it (world/physics.py: eq. 2.5 with the current of (seed, agent, dive), the unicycle, a
    field); a vehicle's GPS fixes once it has been surfaced ``acquire_s``; a frame written by a vehicle whose
    antenna is up (surfaced, or less than ``antenna_s`` into a dive) reaches every other such vehicle within
    ``radio.range``. Every vehicle starts at a common UTC time ``lead_s`` from now (HW.toml
    ``mission.start_utc``). Returns ``{"agents": {id: {"status", "lost_rounds", "stops"}}, "radio":
    {"frames_tx"}, "hil": {...}}``; the stops are each vehicle's own (docs/at-sea.md, "The vehicle's record")
    with the truth added: ``x_true`` at the fix, ``current`` of the dive that ended there.

    Faults of the bench vehicle (docs/at-sea.md, "Faults at sea"): ``reject``, MAV_CMD numbers its autopilot
    answers MAV_RESULT_DENIED; ``gps_off``, (from, to) seconds after the start with no NMEA; ``gps_toml``,
    lines added to the ``[gps]`` table of its hardware file (e.g. ``no_fix_warn = 1.0``); ``faults``, the
    whole schedule (world/hil/faults.py: also a silent autopilot, garbage on the modem, a GPS time jump),
    its times from the mission's start; the record's ``hil.faults_played`` says what was played.
    """
    import json
    import math

    from auvfleet.agents.hardware.config import Hardware
    from auvfleet.agents.hardware.shell import build_vehicle
    from auvfleet.bench_vehicle import BenchVehicle, iso_utc
    from auvfleet.protocol.framing import encode_frame
    from auvfleet.world.field_io import field_for

    why = hil_refusal(scenario, agent_id)
    if why is not None:
        raise ValueError(why)
    seed = scenario.seed if seed is None else int(seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    ids = scenario.ids
    t0_mission = scenario.mission.t0
    start_at = time.time() + lead_s
    start_utc = iso_utc(start_at)
    mission_toml = f"[mission]\nstart_utc = \"{start_utc}\"\n"
    hw = Hardware.model_validate({"datum": {"lat": datum.lat, "lon": datum.lon}, "radio": {"device": "-", "quiet": quiet},
                                  "mission": {"start_utc": start_utc}})
    sea = Sea(scenario, seed=seed, field=field_for(scenario), acquire_s=acquire_s, antenna_s=antenna_s)
    sims = {i: BenchVehicle(build_vehicle(scenario, i, hw, strategy=strategy), gps_period=1.0 / gps_hz)
            for i in ids if i != agent_id}
    inbox: dict[int, bytearray] = {i: bytearray() for i in ids}
    record_dir = out_dir / f"vehicle-{agent_id}"
    dev = VehicleDevices(agent_id=agent_id, datum=datum, gps_hz=gps_hz,
                         max_payload=scenario.radio.max_frame_bytes or 65535)
    dev.autopilot.reject = frozenset(reject)
    dev.faults, dev.faults_t0 = faults or HilFaults(), lead_s  # (pump's clock starts now; the mission lead_s later)
    agent: subprocess.Popen | None = None
    t_wall = time.perf_counter()
    try:
        dev.open()
        hw_path = out_dir / f"hw-{agent_id}.toml"
        hw_path.write_text(dev.hardware_toml(record_dir=record_dir, quiet=quiet, linger=1.0, start_timeout=lead_s + 30,
                                             gps=gps_toml) + mission_toml)
        if gps_off is not None:  # (pump's clock starts now; the mission lead_s later)
            dev.gps_off = (lead_s + gps_off[0], lead_s + gps_off[1])
        with (out_dir / f"agent-{agent_id}.stderr").open("wb") as stderr:
            agent = subprocess.Popen(
                [sys.executable, "-m", "auvfleet.cli", "agent", str(scenario_path), "--id", str(agent_id), "--hardware",
                 str(hw_path), "--log-file", str(out_dir / f"agent-{agent_id}.log"), "--log-level", log_level,
                 *(["--strategy", strategy] if strategy else [])],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=stderr, start_new_session=True)
        t0 = time.monotonic()
        end_by = t0 + lead_s + (scenario.mission.t_target - scenario.mission.t0) + 30.0
        done_at: float | None = None
        last_mono: float | None = None
        max_tick = 0.0
        while time.monotonic() < end_by:
            mono = time.monotonic()
            wall = time.time()
            t = t0_mission + (wall - start_at)  # mission time
            for i in ids:
                ap = sims[i].autopilot if i in sims else dev.autopilot
                sea.update(i, submerged=ap.submerged, velocity=ap.velocity[:2], now=mono, t=t)
            max_tick = max(max_tick, 0.0 if last_mono is None else mono - last_mono)
            last_mono = mono
            sent: list[tuple[int, bytes]] = []
            # the vehicle on the bench
            for f in dev.pump(now=mono - t0, wall=wall, x=sea.position(agent_id, mono), sky=sea.sees_sky(agent_id, mono)):
                sent.append((agent_id, encode_frame(f.payload, src=f.src, dst=f.dst)))
            if inbox[agent_id]:
                dev.hear(bytes(inbox[agent_id]))
                inbox[agent_id].clear()
            # the simulated vehicles, on the same shell
            for i, bv in sims.items():
                heard, inbox[i] = bytes(inbox[i]), bytearray()
                sent += [(i, f) for f in bv.serve(mono=mono, wall=wall, x=sea.position(i, mono),
                                                  sky=sea.sees_sky(i, mono), heard=heard)]
            for i, data in sent:
                for j in sea.air(i, data, mono):
                    inbox[j] += data
            if all(bv.vehicle.finished is not None for bv in sims.values()) and agent.poll() is not None:
                done_at = done_at or mono
                if mono - done_at >= 0.5:
                    break
            if agent.poll() is not None and agent.returncode != 0:
                raise HilError(f"agent {agent_id} exited with {agent.returncode} (see {out_dir}/agent-{agent_id}.log)")
            time.sleep(tick)
        for bv in sims.values():
            bv.shutdown("mission complete", mono=time.monotonic())
    finally:
        end_process(agent)
        dev.close()
    own = [json.loads(s) for s in (record_dir / "record.jsonl").read_text().splitlines()] if (
        record_dir / "record.jsonl").exists() else []
    records = {i: bv.records for i, bv in sims.items()}
    records[agent_id] = own
    agents: dict[str, Any] = {}
    for i in ids:
        stops = [dict(r) for r in records[i] if r["kind"] == "stop"]
        # the truth at each stop: where the vehicle was at its fix (it does not move at the surface), and the
        # current of the dive that ended since the stop before (none: it did not dive)
        surfacings = sea.surfacings[i]
        start = scenario.start(i)
        prev_t = -math.inf
        for s in stops:
            # (a surfacing is seen on the wall clock, a stop's t is the vehicle's mission clock, set from a GPS
            # time given to the millisecond: a simulated vehicle's fix taken in the very tick its surfacing was
            # seen can read up to 1 ms before it; stops are seconds apart, so 50 ms tells them apart)
            ended = [e for e in surfacings if prev_t + _SAME_TICK < e[0] <= s["t"] + _SAME_TICK]
            before = [e for e in surfacings if e[0] <= s["t"] + _SAME_TICK]
            s["x_true"] = list(before[-1][1]) if before else [float(start[0]), float(start[1])]
            if s["k"]:
                s["current"] = list(ended[-1][2]) if ended else None
            prev_t = s["t"]
        fin = [r["status"] for r in records[i] if r["kind"] == "finish"]
        agents[str(i)] = {"status": fin[-1] if fin else "incomplete", "lost_rounds": [s["k"] for s in stops if s["lost"]],
                          "stops": stops, "departures": {r["k"]: r["t_local"] for r in records[i] if r["kind"] == "depart"},
                          "estimates": [r for r in records[i] if r["kind"] == "estimate"]}
    return {"scenario": scenario.name, "seed": seed, "agents": agents, "radio": {
                "frames_tx": sum(sea.sent.values()), "by_agent": {str(i): n for i, n in sea.sent.items()},
                "unheard": {str(i): n for i, n in sea.unheard.items()}},
            "wall_s": time.perf_counter() - t_wall,
            "hil": {"agent": agent_id, "pid": agent.pid if agent else None, "exit": agent.returncode if agent else None,
                    "gpsd_pids": list(dev.pids), "start_utc": start_utc, "nmea_fixes": dev.nmea_written,
                    "max_tick_s": max_tick, "radio_bytes_dropped": dev.radio_dropped, "acquire_s": acquire_s,
                    "faults_played": dict(dev.faults_played)}}
