"""A fleet of Vehicles (agents/hardware/vehicle.py) on one virtual clock: every agent on its hardware shell.

Each vehicle has the world's MAVLink autopilot endpoint, gpsd-style TPVs of its true
position while surfaced (every ``gps_period``, phases spread over the vehicles), and a
serial modem on a shared air: a frame written by a vehicle whose antenna is up reaches,
one tick later, every other vehicle whose antenna is up within ``radio.range`` (true
positions), as bytes on its line. The antenna goes under ``antenna_s`` after a dive
starts (a vehicle descending at 0.5 m/s), so frames sent as it leaves still go out, as
in simulation, where a vehicle diving at an instant still talks until the instant ends. Each dive moves with the commanded velocity plus the world's current draw for
that (seed, agent, dive) (world/currents.py), so the run can be held against the
simulated one (run_inproc) of the same scenario and seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import datetime, timezone

from auvfleet.agents.hardware.shell import build_vehicle
from auvfleet.protocol.framing import FrameDecoder, encode_frame
from auvfleet.protocol.scenario import Scenario
from auvfleet.world.currents import current_velocity
from auvfleet.world.hil.autopilot import AutopilotEndpoint

from .bench import EPOCH, hardware


@dataclass
class FleetBench:
    scenario: Scenario
    seed: int = 1
    dt: float = 0.01
    gps_period: float = 0.2
    quiet: float = 0.3
    antenna_s: float = 0.5
    log: dict[int, list[str]] = field(default_factory=dict)
    records: dict[int, list[dict]] = field(default_factory=dict)

    def run(self, *, limit: float = 300.0) -> "FleetBench":
        scn = self.scenario
        ids = scn.ids
        # a fleet starts together: stop 0 at a UTC time, by GPS (HW.toml mission.start_utc)
        start_at = datetime.fromtimestamp(EPOCH + 1.0, tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.000Z")
        hw = hardware(radio={"device": "/dev/null", "quiet": self.quiet}, mission={"start_utc": start_at})
        vs = {i: build_vehicle(scn, i, hw) for i in ids}
        aps = {i: AutopilotEndpoint(rate_hz=10.0) for i in ids}
        offs = scn.offsets()
        start = scn.mission.start
        x = {i: [start[0] + offs[i][0], start[1] + offs[i][1]] for i in ids}
        dives = {i: 0 for i in ids}
        w = {i: (0.0, 0.0) for i in ids}
        was_sub = {i: False for i in ids}
        dived_at = {i: -1e9 for i in ids}
        air = {i: FrameDecoder() for i in ids}
        inbox: dict[int, bytearray] = {i: bytearray() for i in ids}
        answers: dict[int, bytes] = {i: b"" for i in ids}
        last_gps = {i: -1e9 for i in ids}
        phase = {i: (n * 0.037) % self.gps_period for n, i in enumerate(ids)}
        rng = scn.radio.range
        self.log = {i: [] for i in ids}
        self.records = {i: [] for i in ids}
        self.sent = {i: 0 for i in ids}
        done_at = None
        n = 0
        while n * self.dt < limit:
            mono = n * self.dt
            n += 1
            for i in ids:
                ap = aps[i]
                if ap.submerged and not was_sub[i]:
                    dives[i] += 1  # (the world counts dives from 1: world/dives.py)
                    c = current_velocity(scn.current, seed=self.seed, agent_id=i, dive=dives[i])
                    w[i] = (float(c[0]), float(c[1]))
                    dived_at[i] = mono
                was_sub[i] = ap.submerged
                if ap.submerged:
                    vn, ve, _ = ap.velocity
                    x[i][0] += (ve + w[i][0]) * self.dt
                    x[i][1] += (vn + w[i][1]) * self.dt
            up = {i: not aps[i].submerged or mono - dived_at[i] < self.antenna_s for i in ids}
            outs: dict[int, list] = {}
            for i in ids:
                v, ap = vs[i], aps[i]
                lat, lon = v.datum.to_latlon(*x[i])
                ap.set_state(lat=lat, lon=lon, depth=ap.dive_depth if ap.submerged else 0.0)
                o = [v.on_autopilot_bytes(answers[i] + ap.poll(mono), mono=mono)]
                answers[i] = b""
                if inbox[i]:
                    o.append(v.on_radio_bytes(bytes(inbox[i]), mono=mono))
                    inbox[i].clear()
                if not ap.submerged and mono - last_gps[i] >= self.gps_period - 1e-9 and mono >= phase[i]:
                    last_gps[i] = mono
                    t = EPOCH + mono
                    iso = datetime.fromtimestamp(t, tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"
                    o.append(v.on_tpv({"class": "TPV", "mode": 3, "time": iso, "lat": lat, "lon": lon, "eph": 4.5},
                                      mono=mono, wall=t))
                o.append(v.tick(mono=mono, wall=EPOCH + mono))
                outs[i] = o
            for i in ids:
                for out in outs[i]:
                    if out.autopilot:
                        answers[i] += aps[i].feed(bytes(out.autopilot), mono)
                    self.records[i] += out.records
                    self.log[i] += out.log
                    if out.radio and up[i]:
                        for f in air[i].feed(bytes(out.radio)):
                            self.sent[i] += 1
                            for j in ids:
                                if j != i and up[j] and math.dist(x[i], x[j]) <= rng:
                                    inbox[j] += encode_frame(f.payload, src=f.src, dst=f.dst)
            if all(vs[i].finished is not None for i in ids):
                done_at = mono if done_at is None else done_at
                if mono - done_at >= 1.0:
                    break
        for i in ids:
            self.records[i] += vs[i].shutdown("mission complete", mono=mono).records
        self.vehicles = vs
        self.x = x
        return self

    def stops(self, i: int) -> list[dict]:
        return [r for r in self.records[i] if r["kind"] == "stop"]
