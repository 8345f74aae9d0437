"""An in-process bench for the Vehicle (agents/hardware/vehicle.py): devices played on a virtual clock.

One vehicle, its autopilot played by world.hil.autopilot.AutopilotEndpoint, its GPS by
gpsd-style TPV reports of the true position (while at the surface only), no radio
peers (bytes written to the modem are kept; bytes can be injected). The vehicle moves
with the commanded velocity plus a constant current while the endpoint says submerged.
Faults: ``reject`` (MAV_CMD numbers the autopilot denies), ``silent_from`` (the
autopilot stops answering at that time), ``gps_off`` ((from, to) monotonic seconds
with no fix), ``wall_jump`` ((at, by): the vehicle's wall clock steps).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime, timezone

from auvfleet.agents.hardware.config import Hardware
from auvfleet.agents.hardware.shell import build_vehicle
from auvfleet.protocol.scenario import Scenario
from auvfleet.world.hil.autopilot import AutopilotEndpoint

EPOCH = 1_798_000_000.0  # the bench's GPS time at mono 0 (December 2026)


def hardware(**over) -> Hardware:
    base = {"datum": {"lat": 43.295, "lon": 5.372}, "radio": {"device": "/dev/null"},
            "gps": {"max_error": 20.0, "no_fix_warn": 5.0}, "record": {"linger": 1.0}}
    for k, v in over.items():
        base.setdefault(k, {}).update(v)
    return Hardware.model_validate(base)


@dataclass
class Bench:
    scenario: Scenario
    agent_id: int = 1
    hw: Hardware = field(default_factory=hardware)
    dt: float = 0.01
    gps_period: float = 0.2
    current: tuple[float, float] = (0.0, 0.0)
    reject: frozenset[int] = frozenset()
    silent_from: float | None = None
    gps_off: tuple[float, float] | None = None
    wall_jump: tuple[float, float] | None = None
    log: list[str] = field(default_factory=list)
    records: list[dict] = field(default_factory=list)
    radio_out: bytearray = field(default_factory=bytearray)

    def run(self, *, limit: float = 400.0, inject: dict[float, bytes] | None = None):
        v = build_vehicle(self.scenario, self.agent_id, self.hw)
        ap = AutopilotEndpoint(flavour=self.hw.autopilot.flavour, rate_hz=10.0, reject=self.reject)
        x = list(self.scenario.offsets()[self.agent_id])
        start = self.scenario.mission.start
        x = [start[0] + x[0], start[1] + x[1]]
        depth = 0.0
        inject = dict(inject or {})
        last_gps = -1e9
        answers = b""
        n = 0
        while n * self.dt < limit:
            mono = n * self.dt
            n += 1
            wall = EPOCH + mono + (self.wall_jump[1] if self.wall_jump and mono >= self.wall_jump[0] else 0.0)
            if self.silent_from is not None and mono >= self.silent_from:
                ap.silent = True
            # the world's dynamics (eq. 2.5), depth at once: the thesis's dives are 2D
            if ap.submerged:
                vn, ve, _ = ap.velocity
                x[0] += (ve + self.current[0]) * self.dt
                x[1] += (vn + self.current[1]) * self.dt
                depth = self.hw.autopilot.dive_depth
            else:
                depth = 0.0
            lat, lon = v.datum.to_latlon(*x)
            ap.set_state(lat=lat, lon=lon, depth=depth)
            outs = [v.on_autopilot_bytes(answers + ap.poll(mono), mono=mono)]
            answers = b""
            for at in [t for t in inject if t <= mono]:
                outs.append(v.on_radio_bytes(inject.pop(at), mono=mono))
            off = self.gps_off is not None and self.gps_off[0] <= mono < self.gps_off[1]
            if depth <= 0.0 and not off and mono - last_gps >= self.gps_period - 1e-9:
                last_gps = mono
                t = EPOCH + mono
                iso = datetime.fromtimestamp(t, tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"
                outs.append(v.on_tpv({"class": "TPV", "device": "/dev/pts/9", "mode": 3, "time": iso, "lat": lat,
                                      "lon": lon, "eph": 4.5}, mono=mono, wall=wall))
            outs.append(v.tick(mono=mono, wall=wall))
            for out in outs:
                if out.autopilot:
                    answers += ap.feed(bytes(out.autopilot), mono)
                self.radio_out += out.radio
                self.records += out.records
                self.log += out.log
            if v.finished is not None and v.finished_at is not None and mono - v.finished_at >= self.hw.record.linger:
                out = v.shutdown("mission complete", mono=mono)
                self.records += out.records
                self.log += out.log
                break
            if v.phase == "done" and v.finished is not None and v.core.mode.value == "stopped":
                break
        self.vehicle = v
        self.x_end = tuple(x)
        return self

    @property
    def stops(self) -> list[dict]:
        return [r for r in self.records if r["kind"] == "stop"]
