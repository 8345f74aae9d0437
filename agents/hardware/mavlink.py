"""Diving and surfacing through an autopilot over MAVLink (pymavlink), sans-IO.

The agent's ``Dive(u, until)`` (docs/protocol.md) is a constant horizontal velocity
over the dive (eq. 2.5: x_{k+1} = x_k + (u + w) dt). The autopilot gets exactly that:

1. ``COMMAND_LONG`` ``MAV_CMD_DO_SET_MODE`` (176) to the guided mode (custom mode: ArduSub
   ``GUIDED`` 4, ArduRover ``GUIDED`` 15) unless its HEARTBEAT already says so, then
   ``MAV_CMD_COMPONENT_ARM_DISARM`` (400, param1 = 1) unless it is armed; each is checked
   by its ``COMMAND_ACK`` (``MAV_RESULT_ACCEPTED``), re-sent after ``ack_timeout`` with
   ``confirmation`` + 1, at most ``retries`` times.
2. ``SET_POSITION_TARGET_LOCAL_NED`` in ``MAV_FRAME_LOCAL_NED`` with a **velocity**
   target (type_mask 0x0DC7: position, acceleration, yaw and yaw rate ignored):
   vx = u_north, vy = u_east (the scenario's x is east, y north), vz = +``descent_rate``
   (down) until the telemetry's depth reaches ``dive_depth``, then 0. A velocity target,
   not a position one, because the thesis's control *is* a velocity held for the dive:
   a position target would let the autopilot choose its own speed and arrival time.
   ArduPilot drops a guided velocity target after 3 s without a new one, so it is
   re-sent every ``setpoint_period`` (1 s).
3. At the dive's end, the same message with vx = vy = 0 and vz = -``ascent_rate``
   until the depth is at most ``surface_depth``: surfaced. Depth is read from
   ``GLOBAL_POSITION_INT.relative_alt`` (mm, up; depth = -relative_alt) and
   ``VFR_HUD.alt`` (m), the latest of either; mode and armed state from ``HEARTBEAT``
   (``custom_mode``; ``base_mode`` & ``MAV_MODE_FLAG_SAFETY_ARMED``).

Both sides send a ``HEARTBEAT`` at 1 Hz (ours: ``MAV_TYPE_GCS``, ``MAV_AUTOPILOT_INVALID``,
as a companion computer does); no heartbeat from the autopilot for ``heartbeat_timeout``
seconds is a lost link (an event, logged; a heartbeat back is another).

:class:`Autopilot` takes bytes (:meth:`feed`) and the vehicle clock (:meth:`poll`) and
returns the bytes to write and :class:`ApEvent` s; the shell does the I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav

__all__ = ["Autopilot", "ApEvent", "GUIDED_MODES", "VELOCITY_MASK", "SURFACE_CLIMB"]

#: the guided mode's custom_mode number for each autopilot flavour (ArduPilot's mode tables)
GUIDED_MODES = {"ardusub": 4, "ardurover": 15}
#: SET_POSITION_TARGET_LOCAL_NED's type_mask for a velocity-only target
VELOCITY_MASK = (
    mav.POSITION_TARGET_TYPEMASK_X_IGNORE | mav.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_Z_IGNORE | mav.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
SURFACE_CLIMB = "surface"


@dataclass(frozen=True)
class ApEvent:
    """What happened at the autopilot: ``kind`` is one of ``dive started``, ``dive failed``,
    ``surfaced``, ``link lost``, ``link back``; ``why`` says more."""

    kind: str
    why: str = ""


@dataclass
class _Command:
    command: int
    params: tuple[float, ...]
    name: str
    sent_at: float | None = None
    tries: int = 0


@dataclass
class Autopilot:
    """The autopilot link's state machine: idle -> commanding -> diving -> surfacing -> idle."""

    flavour: str = "ardusub"
    target_system: int = 1
    target_component: int = 1
    own_system: int = 255
    own_component: int = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
    dive_depth: float = 5.0
    descent_rate: float = 0.5
    ascent_rate: float = 0.5
    surface_depth: float = 0.5
    ack_timeout: float = 1.0
    retries: int = 3
    heartbeat_timeout: float = 3.0
    setpoint_period: float = 1.0
    # state
    state: str = "idle"
    mode: int | None = None
    armed: bool | None = None
    depth: float | None = None
    last_heartbeat: float | None = None
    linked: bool = False
    bad_data: int = 0
    sent: dict[str, int] = field(default_factory=dict)
    received: dict[str, int] = field(default_factory=dict)
    _u: tuple[float, float] = (0.0, 0.0)
    _queue: list[_Command] = field(default_factory=list)
    _last_setpoint: float | None = None
    _last_own_heartbeat: float | None = None

    def __post_init__(self) -> None:
        if self.flavour not in GUIDED_MODES:
            raise ValueError(f"autopilot flavour {self.flavour!r} is not one of {sorted(GUIDED_MODES)}")
        self._mav = mav.MAVLink(None, srcSystem=self.own_system, srcComponent=self.own_component)
        self._mav.robust_parsing = True  # garbage becomes BAD_DATA, counted, instead of an exception

    @property
    def guided(self) -> int:
        return GUIDED_MODES[self.flavour]

    # ------------------------------------------------------------ bytes out
    def _pack(self, msg) -> bytes:
        name = msg.get_type()
        self.sent[name] = self.sent.get(name, 0) + 1
        return msg.pack(self._mav)

    def heartbeat(self) -> bytes:
        return self._pack(self._mav.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                                     mav.MAV_STATE_ACTIVE))

    def _setpoint(self, vn: float, ve: float, vd: float) -> bytes:
        return self._pack(self._mav.set_position_target_local_ned_encode(
            0, self.target_system, self.target_component, mav.MAV_FRAME_LOCAL_NED, VELOCITY_MASK,
            0.0, 0.0, 0.0, vn, ve, vd, 0.0, 0.0, 0.0, 0.0, 0.0))

    def _command_bytes(self, c: _Command) -> bytes:
        p = c.params + (0.0,) * (7 - len(c.params))
        return self._pack(self._mav.command_long_encode(self.target_system, self.target_component, c.command,
                                                        c.tries - 1, *p))

    # ------------------------------------------------------------ the agent's commands
    def dive(self, u: tuple[float, float], now: float) -> tuple[bytes, list[ApEvent]]:
        """Start a dive with horizontal velocity ``u`` (m/s, east, north); returns bytes to write now."""
        self._u = (float(u[0]), float(u[1]))
        self._queue = []
        if not self.linked:  # its last HEARTBEAT's mode and armed state say nothing now: do not dive blind
            self.state = "failed"
            return b"", [ApEvent("dive failed", "no autopilot link (no HEARTBEAT)")]
        if self.mode != self.guided:
            self._queue.append(_Command(mav.MAV_CMD_DO_SET_MODE, (float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                                                                  float(self.guided)), "set mode guided"))
        if not self.armed:
            self._queue.append(_Command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "arm"))
        self.state = "commanding"
        return self.poll(now)

    def surface(self, now: float) -> tuple[bytes, list[ApEvent]]:
        """End the dive: climb to the surface (or, if the dive never started, nothing to do)."""
        if self.state in ("commanding", "failed", "idle"):
            self._queue = []
            self.state = "idle"
            return b"", []
        self.state = "surfacing"
        self._last_setpoint = now
        return self._setpoint(0.0, 0.0, -self.ascent_rate), []

    # ------------------------------------------------------------ the clock
    def poll(self, now: float) -> tuple[bytes, list[ApEvent]]:
        """What is due at vehicle time ``now``: heartbeat, command (re-)sends, setpoints, time-outs."""
        out = bytearray()
        events: list[ApEvent] = []
        if self._last_own_heartbeat is None or now - self._last_own_heartbeat >= 1.0:
            self._last_own_heartbeat = now
            out += self.heartbeat()
        if self.linked and self.last_heartbeat is not None and now - self.last_heartbeat > self.heartbeat_timeout:
            self.linked = False
            events.append(ApEvent("link lost", f"no HEARTBEAT for {now - self.last_heartbeat:.1f} s"))
        if self.state == "commanding":
            if not self._queue:
                self.state = "diving"
                events.append(ApEvent("dive started", f"mode {self.mode}, armed {self.armed}"))
                self._last_setpoint = now
                out += self._dive_setpoint()
            else:
                c = self._queue[0]
                if c.sent_at is None or now - c.sent_at >= self.ack_timeout:
                    if c.tries >= self.retries:
                        self.state = "failed"
                        self._queue = []
                        events.append(ApEvent("dive failed", f"{c.name}: no COMMAND_ACK after {c.tries} tries"))
                    else:
                        c.tries += 1
                        c.sent_at = now
                        out += self._command_bytes(c)
        elif self.state in ("diving", "surfacing"):
            if self._last_setpoint is None or now - self._last_setpoint >= self.setpoint_period:
                self._last_setpoint = now
                out += self._dive_setpoint() if self.state == "diving" else self._setpoint(0.0, 0.0, -self.ascent_rate)
        return bytes(out), events

    def _dive_setpoint(self) -> bytes:
        vd = self.descent_rate if self.depth is None or self.depth < self.dive_depth else 0.0
        return self._setpoint(self._u[1], self._u[0], vd)

    # ------------------------------------------------------------ bytes in
    def feed(self, data: bytes, now: float) -> list[ApEvent]:
        """Take bytes from the autopilot's link; return what they caused."""
        events: list[ApEvent] = []
        for msg in self._mav.parse_buffer(data) or []:
            name = msg.get_type()
            if name == "BAD_DATA":
                self.bad_data += 1
                continue
            if msg.get_srcSystem() != self.target_system:
                continue
            self.received[name] = self.received.get(name, 0) + 1
            if name == "HEARTBEAT" and msg.type != mav.MAV_TYPE_GCS:
                self.last_heartbeat = now
                self.mode = int(msg.custom_mode)
                self.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
                if not self.linked:
                    self.linked = True
                    events.append(ApEvent("link back" if self.received[name] > 1 else "link up",
                                          f"mode {self.mode}, armed {self.armed}"))
            elif name == "GLOBAL_POSITION_INT":
                self.depth = -msg.relative_alt / 1000.0
            elif name == "VFR_HUD":
                self.depth = -float(msg.alt)
            elif name == "COMMAND_ACK":
                events += self._on_ack(msg)
            if self.state == "surfacing" and self.depth is not None and self.depth <= self.surface_depth:
                self.state = "idle"
                events.append(ApEvent("surfaced", f"depth {self.depth:.2f} m"))
        return events

    def _on_ack(self, msg) -> list[ApEvent]:
        if self.state != "commanding" or not self._queue or msg.command != self._queue[0].command:
            return []
        c = self._queue[0]
        if msg.result == mav.MAV_RESULT_ACCEPTED:
            self._queue.pop(0)
            if c.command == mav.MAV_CMD_DO_SET_MODE:
                self.mode = self.guided
            elif c.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = True
            return []
        if msg.result == mav.MAV_RESULT_IN_PROGRESS:
            c.sent_at = None if c.sent_at is None else c.sent_at  # keep waiting for the final answer
            return []
        self.state = "failed"
        self._queue = []
        names = {v: k for k, v in vars(mav).items() if k.startswith("MAV_RESULT_") and isinstance(v, int)}
        return [ApEvent("dive failed", f"{c.name}: COMMAND_ACK {names.get(msg.result, msg.result)}")]
