"""The world as a vehicle's autopilot over MAVLink (pymavlink), sans-IO: for hardware in the loop.

It answers what the agent's hardware shell sends (docs/at-sea.md) as an ArduSub or
ArduRover style autopilot does in its guided mode:

- ``HEARTBEAT`` at 1 Hz with its ``custom_mode`` and the armed flag in ``base_mode``;
- ``COMMAND_LONG`` ``MAV_CMD_DO_SET_MODE`` and ``MAV_CMD_COMPONENT_ARM_DISARM``: done and
  answered with ``COMMAND_ACK`` ``MAV_RESULT_ACCEPTED`` (``reject`` names commands it
  answers ``MAV_RESULT_DENIED`` instead, ``ignore`` those it never answers; ``silent`` makes it
  answer nothing at all: the
  faults of docs/at-sea.md);
- ``SET_POSITION_TARGET_LOCAL_NED`` velocity targets: in the guided mode and armed, the
  latest one is the vehicle's commanded velocity (vx north, vy east, vz down);
- telemetry at ``rate_hz``: ``GLOBAL_POSITION_INT`` (position, relative_alt = -depth in mm)
  and ``VFR_HUD`` (alt = -depth), from the state the world gives it (:meth:`set_state`).

The world owns the dynamics: it reads :attr:`velocity` and :attr:`submerged` and moves
the vehicle with the current (eq. 2.5); this module only speaks for it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav

__all__ = ["AutopilotEndpoint"]

_GUIDED = {"ardusub": 4, "ardurover": 15}


@dataclass
class AutopilotEndpoint:
    """One vehicle's autopilot as the world plays it."""

    flavour: str = "ardusub"
    system: int = 1
    component: int = 1
    rate_hz: float = 5.0
    dive_depth: float = 5.0
    reject: frozenset[int] = frozenset()  # MAV_CMD numbers answered MAV_RESULT_DENIED
    ignore: frozenset[int] = frozenset()  # MAV_CMD numbers it never answers (nor does)
    silent: bool = False  # answer nothing (an autopilot that is off or cut off)
    mode: int = 0
    armed: bool = False
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)  # commanded (north, east, down), m/s
    depth: float = 0.0
    lat: float = 0.0
    lon: float = 0.0
    received: dict[str, int] = field(default_factory=dict)
    gcs_heartbeat: float | None = None
    _last_hb: float | None = None
    _last_tm: float | None = None
    _boot: float | None = None

    def __post_init__(self) -> None:
        self._mav = mav.MAVLink(None, srcSystem=self.system, srcComponent=self.component)
        self._mav.robust_parsing = True

    @property
    def guided(self) -> bool:
        return self.mode == _GUIDED[self.flavour]

    #: the world's dive is on: from a target going down (vz > 0) in the guided mode and armed, until
    #: one going up (vz < 0), a disarm or a change of mode; a level target (vz = 0) holds the depth
    submerged: bool = False

    def set_state(self, *, lat: float, lon: float, depth: float) -> None:
        self.lat, self.lon, self.depth = lat, lon, depth

    def feed(self, data: bytes, now: float) -> bytes:
        """Take the companion computer's bytes; return the answers to write at once."""
        out = bytearray()
        for msg in self._mav.parse_buffer(data) or []:
            name = msg.get_type()
            self.received[name] = self.received.get(name, 0) + 1
            if self.silent or name == "BAD_DATA":
                continue
            if name == "HEARTBEAT":
                self.gcs_heartbeat = now
            elif name == "COMMAND_LONG" and msg.target_system == self.system:
                if msg.command not in self.ignore:
                    out += self._command(msg)
            elif name == "SET_POSITION_TARGET_LOCAL_NED" and msg.target_system == self.system:
                if self.guided and self.armed and msg.coordinate_frame == mav.MAV_FRAME_LOCAL_NED:
                    self.velocity = (float(msg.vx), float(msg.vy), float(msg.vz))
                    if msg.vz > 0:
                        self.submerged = True
                    elif msg.vz < 0:
                        self.submerged = False
        return bytes(out)

    def _command(self, msg) -> bytes:
        result = mav.MAV_RESULT_ACCEPTED
        if msg.command in self.reject:
            result = mav.MAV_RESULT_DENIED
        elif msg.command == mav.MAV_CMD_DO_SET_MODE:
            self.mode = int(msg.param2)
            self.submerged = self.submerged and self.guided
        elif msg.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 == 1.0
            self.submerged = self.submerged and self.armed
        else:
            result = mav.MAV_RESULT_UNSUPPORTED
        return self._mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(),
                                            msg.get_srcComponent()).pack(self._mav)

    def poll(self, now: float) -> bytes:
        """Heartbeat and telemetry due at ``now``."""
        if self.silent:
            return b""
        if self._boot is None:
            self._boot = now
        out = bytearray()
        if self._last_hb is None or now - self._last_hb >= 1.0:
            self._last_hb = now
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            kind = mav.MAV_TYPE_SUBMARINE if self.flavour == "ardusub" else mav.MAV_TYPE_SURFACE_BOAT
            out += self._mav.heartbeat_encode(kind, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode,
                                              mav.MAV_STATE_ACTIVE).pack(self._mav)
        if self._last_tm is None or now - self._last_tm >= 1.0 / self.rate_hz:
            self._last_tm = now
            ms = int((now - self._boot) * 1000) & 0xFFFFFFFF
            out += self._mav.global_position_int_encode(
                ms, int(round(self.lat * 1e7)), int(round(self.lon * 1e7)), int(round(-self.depth * 1000)),
                int(round(-self.depth * 1000)), 0, 0, 0, 65535).pack(self._mav)
            out += self._mav.vfr_hud_encode(0.0, 0.0, 0, 0, -self.depth, 0.0).pack(self._mav)
        return bytes(out)
