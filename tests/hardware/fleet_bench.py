"""A fleet of Vehicles (agents/hardware/vehicle.py) on one virtual clock: every agent on its hardware shell.

Each vehicle is an :class:`auvfleet.bench_vehicle.BenchVehicle`: the world's MAVLink
autopilot endpoint, gpsd-style TPVs of its true position while surfaced (every
``gps_period``, phases spread over the vehicles), and a serial modem; the sea
(world/hil/sea.py) moves each dive with the world's physics (the current draw of that
(seed, agent, dive), eq. 2.5) and passes a frame written by a vehicle whose antenna is
up, one tick later, to every other vehicle whose antenna is up within ``radio.range``.
The antenna goes under ``antenna_s`` after a dive starts, so frames sent as it leaves
still go out, as in simulation. Every vehicle surfaces in the same tick of the one clock,
so the GPS needs no time to fix again here (``acquire_s`` = 0: the sea's reason for it,
a real vehicle surfacing late, does not arise). The run can be held against the
simulated one (run_inproc) of the same scenario and seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime, timezone

from auvfleet.agents.hardware.shell import build_vehicle
from auvfleet.bench_vehicle import BenchVehicle
from auvfleet.protocol.scenario import Scenario
from auvfleet.world.hil.sea import Sea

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
        sea = Sea(scn, seed=self.seed, acquire_s=0.0, antenna_s=self.antenna_s)
        bvs = {i: BenchVehicle(build_vehicle(scn, i, hw), gps_period=self.gps_period,
                               phase=(n * 0.037) % self.gps_period) for n, i in enumerate(ids)}
        inbox: dict[int, bytearray] = {i: bytearray() for i in ids}
        done_at = None
        n = 0
        mono = 0.0
        while n * self.dt < limit:
            mono = n * self.dt
            n += 1
            for i, bv in bvs.items():
                ap = bv.autopilot
                sea.update(i, submerged=ap.submerged, velocity=ap.velocity[:2], now=mono, t=scn.mission.t0 + mono - 1.0)
            sent: list[tuple[int, bytes]] = []
            for i, bv in bvs.items():
                heard, inbox[i] = bytes(inbox[i]), bytearray()
                sent += [(i, f) for f in bv.serve(mono=mono, wall=EPOCH + mono, x=sea.position(i, mono),
                                                  sky=sea.sees_sky(i, mono), heard=heard)]
            for i, data in sent:
                for j in sea.air(i, data, mono):
                    inbox[j] += data
            if all(bv.vehicle.finished is not None for bv in bvs.values()):
                done_at = mono if done_at is None else done_at
                if mono - done_at >= 1.0:
                    break
        for bv in bvs.values():
            bv.shutdown("mission complete", mono=mono)
        self.vehicles = {i: bv.vehicle for i, bv in bvs.items()}
        self.records = {i: bv.records for i, bv in bvs.items()}
        self.log = {i: bv.log for i, bv in bvs.items()}
        self.sent = dict(sea.sent)
        self.x = {i: list(sea.position(i, mono)) for i in ids}
        return self

    def stops(self, i: int) -> list[dict]:
        return [r for r in self.records[i] if r["kind"] == "stop"]
