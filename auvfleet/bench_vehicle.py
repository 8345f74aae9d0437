"""A simulated vehicle on the bench: an agent's unchanged core on its hardware shell, its devices played directly.

In a fleet on the bench (``auvfleet.hil.run_hil_fleet``, tests/hardware/fleet_bench.py)
every vehicle but the one on real devices is a :class:`BenchVehicle`: the same
:class:`~auvfleet.agents.hardware.vehicle.Vehicle` the vehicle's computer runs, with the
world's autopilot endpoint (world/hil/autopilot.py) answering its MAVLink bytes, gpsd
style TPV reports of its true position while its GPS sees the sky (world/hil/sea.py),
and its modem's bytes framed and unframed as a serial radio would carry them
(protocol/framing.py). The loop's clock is the caller's (real or virtual).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

from auvfleet.agents.hardware.vehicle import Vehicle
from auvfleet.protocol.framing import FrameDecoder, encode_frame
from auvfleet.world.hil.autopilot import AutopilotEndpoint

__all__ = ["BenchVehicle", "iso_utc"]


def iso_utc(t: float) -> str:
    """A UTC time as gpsd writes it in a TPV report (ms)."""
    return datetime.fromtimestamp(t, tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


@dataclass
class BenchVehicle:
    """One simulated vehicle: its shell, its autopilot as the world plays it, its GPS every ``gps_period`` s
    (from ``phase`` s of the caller's clock on), its modem."""

    vehicle: Vehicle
    autopilot: AutopilotEndpoint = field(default_factory=lambda: AutopilotEndpoint(rate_hz=10.0))
    gps_period: float = 0.2
    phase: float = 0.0
    eph: float = 4.5  # m: the TPV's horizontal error estimate (passes the fix rule)
    records: list[dict[str, Any]] = field(default_factory=list)
    log: list[str] = field(default_factory=list)
    _answers: bytes = b""
    _last_gps: float = -1e9
    _modem: FrameDecoder = field(default_factory=FrameDecoder)

    def serve(self, *, mono: float, wall: float, x: tuple[float, float], sky: bool, heard: bytes = b"") -> list[bytes]:
        """One tick at ``mono`` (wall clock ``wall``), the vehicle at ``x``: the autopilot's and the modem's bytes in,
        a TPV if due and ``sky``, the shell's timers; returns the frames its modem sent (framed, as on the air)."""
        v, ap = self.vehicle, self.autopilot
        lat, lon = v.datum.to_latlon(*x)
        ap.set_state(lat=lat, lon=lon, depth=ap.dive_depth if ap.submerged else 0.0)
        outs = [v.on_autopilot_bytes(self._answers + ap.poll(mono), mono=mono)]
        self._answers = b""
        if heard:
            outs.append(v.on_radio_bytes(heard, mono=mono))
        if sky and mono - self._last_gps >= self.gps_period - 1e-9 and mono >= self.phase:
            self._last_gps = mono
            outs.append(v.on_tpv({"class": "TPV", "mode": 3, "time": iso_utc(wall), "lat": lat, "lon": lon,
                                  "eph": self.eph}, mono=mono, wall=wall))
        outs.append(v.tick(mono=mono, wall=wall))
        frames: list[bytes] = []
        for out in outs:
            if out.autopilot:
                self._answers += ap.feed(bytes(out.autopilot), mono)
            self.records += out.records
            self.log += out.log
            if out.radio:
                frames += [encode_frame(f.payload, src=f.src, dst=f.dst) for f in self._modem.feed(bytes(out.radio))]
        return frames

    def shutdown(self, reason: str, *, mono: float) -> None:
        out = self.vehicle.shutdown(reason, mono=mono)
        self.records += out.records
        self.log += out.log
