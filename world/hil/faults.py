"""Faults the hardware-in-the-loop world plays on a vehicle's devices (docs/at-sea.md, "Faults at sea").

A :class:`HilFaults` is a small schedule a test (or a bench user) gives ``run_hil`` /
``run_hil_fleet``; :class:`~.devices.VehicleDevices` applies it on its real devices, so
the agent's hardware shell meets each fault exactly as at sea: through gpsd, MAVLink over
UDP and its modem's pty. Times are seconds of the mission (from its start, stop 0).
"""

from __future__ import annotations

import random
from dataclasses import dataclass

__all__ = ["HilFaults", "garbage"]


def garbage(n: int, seed: int = 0) -> bytes:
    """``n`` bytes of line noise, the same for the same ``seed`` (0x00 among them: broken frames)."""
    return random.Random(seed).randbytes(n)


@dataclass(frozen=True)
class HilFaults:
    """The fault schedule of one bench vehicle.

    Attributes
    ----------
    gps_off : (from, to) or None
        No NMEA to gpsd in this window (a receiver with no fix, an antenna awash).
    autopilot_silent : (from, to) or None
        The autopilot answers nothing (no HEARTBEAT, telemetry or COMMAND_ACK) and ignores
        what it is sent: off, rebooting, its cable cut.
    reject : frozenset of int
        MAV_CMD numbers the autopilot answers ``COMMAND_ACK`` ``MAV_RESULT_DENIED`` (e.g. 400,
        ``MAV_CMD_COMPONENT_ARM_DISARM``; 176, ``MAV_CMD_DO_SET_MODE``), all mission long.
    ignore : frozenset of int
        MAV_CMD numbers the autopilot never answers (no ``COMMAND_ACK``) nor carries out, all
        mission long, its HEARTBEAT and telemetry going on (a command lost on the link).
    radio_garbage : tuple of (t, bytes)
        Line noise written to the vehicle's modem at mission time t, between the frames it hears.
    gps_time_jump : (from, by) or None
        From mission time ``from`` on, the receiver's time (NMEA GGA/RMC) is ``by`` s off the
        true time: the GPS - vehicle clock offset jumps by ``by`` (a receiver's week rollover,
        a wrong leap second, a vehicle clock set by hand).
    """

    gps_off: tuple[float, float] | None = None
    autopilot_silent: tuple[float, float] | None = None
    reject: frozenset[int] = frozenset()
    ignore: frozenset[int] = frozenset()
    radio_garbage: tuple[tuple[float, bytes], ...] = ()
    gps_time_jump: tuple[float, float] | None = None

    @staticmethod
    def _in(window: tuple[float, float] | None, t: float) -> bool:
        return window is not None and window[0] <= t < window[1]

    def gps_silent_at(self, t: float) -> bool:
        return self._in(self.gps_off, t)

    def autopilot_silent_at(self, t: float) -> bool:
        return self._in(self.autopilot_silent, t)

    def gps_time_error_at(self, t: float) -> float:
        j = self.gps_time_jump
        return j[1] if j is not None and t >= j[0] else 0.0
