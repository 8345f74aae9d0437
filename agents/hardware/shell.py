"""The agent's hardware shell: the I/O loop around :class:`~.vehicle.Vehicle` (docs/at-sea.md).

``auvfleet agent SCENARIO --id N --hardware HW.toml`` runs this. It opens the three
devices the hardware file names (gpsd's TCP socket, the autopilot's MAVLink link over UDP
or a serial line, the radio modem's serial line, with pyserial), polls them with
:mod:`selectors`, hands what they say to the Vehicle with the monotonic and wall clocks,
writes what it returns, and keeps the vehicle's own record in ``record.dir``:

- ``stops.jsonl``: one line per stop, the simulation's stop schema (``x`` is the fix here);
- ``record.jsonl``: every stop, departure, estimate, leadership change and the finish;
- ``summary.json`` at the end: status, stops, the drivers' counters, the clock offsets.

Exit codes: 0 the mission finished (after ``record.linger`` s of relaying), 2 a bad
hardware file or device, 3 no first fix or no autopilot within ``record.start_timeout``,
130 interrupted (SIGINT, SIGTERM: the core finishes ``stopped``).
"""

from __future__ import annotations

import json
import logging
import os
import selectors
import signal
import socket
import time
from pathlib import Path
from typing import Any

from auvfleet.mission.geo import Datum
from auvfleet.protocol.framing import FrameDecoder
from auvfleet.protocol.scenario import Scenario

from ..config import AgentConfig
from ..core import AgentCore
from .config import Hardware, parse_endpoint
from .gpsd import WATCH, ClockOffset, FixRule, GpsdStream, parse_time
from .mavlink import Autopilot
from .vehicle import Output, Vehicle

__all__ = ["run_hardware_agent", "build_vehicle", "DeviceError"]

log = logging.getLogger("auvfleet.agent.hardware")

EXIT_NO_START = 3
EXIT_SIGNAL = 130


class DeviceError(OSError):
    """A device of the hardware file cannot be opened (the message names it)."""


def build_vehicle(scenario: Scenario, agent_id: int, hw: Hardware, *, pid: int | None = None,
                  strategy: str | None = None, dissemination: str | None = None) -> Vehicle:
    """The Vehicle for agent ``agent_id`` with the hardware file's parameters (no I/O)."""
    cfg = AgentConfig.from_scenario(scenario, agent_id, strategy=strategy, dissemination=dissemination)
    ap = hw.autopilot
    max_payload = hw.radio.max_frame_bytes or scenario.radio.max_frame_bytes or 65535
    return Vehicle(
        core=AgentCore(cfg, pid=pid),
        datum=Datum(hw.datum.lat, hw.datum.lon),
        rule=FixRule(modes=frozenset(hw.gps.modes), max_error=hw.gps.max_error),
        autopilot=Autopilot(flavour=ap.flavour, target_system=ap.system, target_component=ap.component,
                            own_system=ap.own_system, dive_depth=ap.dive_depth, descent_rate=ap.descent_rate,
                            ascent_rate=ap.ascent_rate, surface_depth=ap.surface_depth, ack_timeout=ap.ack_timeout,
                            retries=ap.retries, heartbeat_timeout=ap.heartbeat_timeout,
                            setpoint_period=ap.setpoint_period),
        radio=FrameDecoder(max_payload=max_payload),
        t0=scenario.mission.t0,
        quiet=hw.radio.quiet,
        no_fix_warn=hw.gps.no_fix_warn,
        no_fix_give_up=hw.gps.no_fix_give_up,
        partial_timeout=hw.radio.partial_timeout,
        start_utc=parse_time(hw.mission.start_utc) if hw.mission.start_utc else None,
        max_fix_age=hw.mission.max_fix_age,
        dive_retries=ap.dive_retries,
        clock=ClockOffset(jump=hw.gps.clock_jump),
    )


class _Udp:
    """A MAVLink link over UDP: ``udpin`` listens and answers the last sender, ``udpout`` sends."""

    def __init__(self, kind: str, host: str, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.peer: tuple[str, int] | None = None
        if kind == "udpin":
            self.sock.bind((host, port))
        else:
            self.peer = (host, port)
        self.sock.setblocking(False)

    def fileno(self) -> int:
        return self.sock.fileno()

    def read(self) -> bytes:
        out = bytearray()
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return bytes(out)
            except ConnectionRefusedError:  # an ICMP for an earlier send: nobody there yet
                continue
            self.peer = addr
            out += data

    def write(self, data: bytes) -> None:
        if self.peer is not None and data:
            try:
                self.sock.sendto(data, self.peer)
            except OSError as exc:
                log.debug("autopilot link: %s", exc)

    def close(self) -> None:
        self.sock.close()


class _Serial:
    """A serial line with pyserial, non-blocking (a radio modem, or an autopilot's telemetry port)."""

    def __init__(self, device: str, baud: int, what: str) -> None:
        import serial

        try:
            self.port = serial.Serial(device, baud, timeout=0, write_timeout=1.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceError(f"{what}: cannot open {device}: {exc}") from None

    def fileno(self) -> int:
        return self.port.fileno()

    def read(self) -> bytes:
        n = self.port.in_waiting
        return self.port.read(n or 1)

    def write(self, data: bytes) -> None:
        if data:
            import serial

            try:
                self.port.write(data)
            except serial.SerialTimeoutException:  # the line took nothing for write_timeout: the bytes are lost
                log.warning("%s: write timed out, %d bytes not sent", self.port.port, len(data))

    def close(self) -> None:
        self.port.close()


class _Gpsd:
    """gpsd's TCP socket, reconnected when it goes (logged)."""

    def __init__(self, host: str, port: int) -> None:
        self.addr = (host, port)
        self.sock: socket.socket | None = None
        self.stream = GpsdStream()
        self.next_try = 0.0

    def ensure(self, sel: selectors.BaseSelector, mono: float) -> None:
        if self.sock is not None or mono < self.next_try:
            return
        try:
            s = socket.create_connection(self.addr, timeout=1.0)
        except OSError as exc:
            self.next_try = mono + 1.0
            log.warning("gpsd at %s:%d: %s (retrying)", *self.addr, exc)
            return
        s.sendall(WATCH)
        s.setblocking(False)
        self.sock = s
        self.stream = GpsdStream()
        sel.register(s, selectors.EVENT_READ, "gps")
        log.info("gpsd at %s:%d: connected, watching", *self.addr)

    def read(self, sel: selectors.BaseSelector) -> list[dict[str, Any]]:
        assert self.sock is not None
        try:
            data = self.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            data = b""
        if not data:
            log.warning("gpsd closed the connection: reconnecting")
            sel.unregister(self.sock)
            self.sock.close()
            self.sock = None
            return []
        return self.stream.feed(data)

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()


class _Record:
    """The vehicle's own record files, flushed line by line (a crash loses nothing written)."""

    def __init__(self, out_dir: Path) -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        self.dir = out_dir
        self.stops = (out_dir / "stops.jsonl").open("a", encoding="utf-8")
        self.all = (out_dir / "record.jsonl").open("a", encoding="utf-8")
        self.n_stops = 0

    def write(self, rec: dict[str, Any]) -> None:
        line = json.dumps(rec, separators=(",", ":"))
        self.all.write(line + "\n")
        self.all.flush()
        if rec.get("kind") == "stop":
            stop = {k: v for k, v in rec.items() if k != "kind"}
            self.stops.write(json.dumps(stop, separators=(",", ":")) + "\n")
            self.stops.flush()
            self.n_stops += 1

    def close(self, summary: dict[str, Any]) -> None:
        self.stops.close()
        self.all.close()
        (self.dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")


def _summary(v: Vehicle, gps: _Gpsd, status: str | None, rc: int) -> dict[str, Any]:
    return {
        "agent": v.me, "status": status, "exit": rc, "stops": v.core.k + 1 if v.m0 is not None else 0,
        "lost_rounds": list(v.core.lost_rounds), "rejected": v.core.rejected,
        "counters": dict(sorted(v.counters.items())),
        "radio": {"frames": v.radio.frames, "dropped": dict(sorted(v.radio.dropped.items()))},
        "gpsd": {"reports": gps.stream.reports, "dropped": dict(sorted(gps.stream.dropped.items())),
                 "version": (gps.stream.version or {}).get("release")},
        "autopilot": {"sent": dict(sorted(v.autopilot.sent.items())),
                      "received": dict(sorted(v.autopilot.received.items())), "bad_data": v.autopilot.bad_data},
        "clock_offset": {"first": v.clock.first, "last": v.clock.last, "n": v.clock.n, "jumps": v.clock.jumps},
    }


def run_hardware_agent(*, scenario: Scenario, agent_id: int, hw: Hardware, poll: float = 0.02,
                       strategy: str | None = None, dissemination: str | None = None) -> int:
    """Fly agent ``agent_id`` with the devices of ``hw`` until its mission ends; returns the exit code."""
    v = build_vehicle(scenario, agent_id, hw, pid=os.getpid(), strategy=strategy, dissemination=dissemination)
    kind, where, port = parse_endpoint(hw.autopilot.endpoint)
    ap_link = _Udp(kind, where, port) if kind != "serial" else _Serial(where, port, "autopilot")
    radio = _Serial(hw.radio.device, hw.radio.baud, "radio")
    gps = _Gpsd(hw.gps.host, hw.gps.port)
    record = _Record(hw.record.dir)
    sel = selectors.DefaultSelector()
    sel.register(ap_link, selectors.EVENT_READ, "autopilot")
    sel.register(radio, selectors.EVENT_READ, "radio")
    stop = {"sig": None}

    def on_signal(signum, frame):  # noqa: ARG001 - signal API
        stop["sig"] = signum

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, on_signal)
    log.info("agent %d on hardware: gpsd %s:%d, autopilot %s (%s), radio %s at %d Bd, record in %s", agent_id,
             hw.gps.host, hw.gps.port, hw.autopilot.endpoint, hw.autopilot.flavour, hw.radio.device, hw.radio.baud,
             hw.record.dir)
    t_open = time.monotonic()
    rc = 0

    def emit(out: Output) -> None:
        if out.autopilot:
            ap_link.write(bytes(out.autopilot))
        if out.radio:
            radio.write(bytes(out.radio))
        for rec in out.records:
            record.write(rec)
        for line in out.log:
            log.info("%s", line)

    try:
        while True:
            mono, wall = time.monotonic(), time.time()
            if stop["sig"] is not None:
                log.warning("signal %s: ending the mission", stop["sig"])
                emit(v.shutdown(f"signal {stop['sig']}", mono=mono))
                rc = EXIT_SIGNAL
                break
            if v.m0 is None and hw.record.start_timeout and mono - t_open > hw.record.start_timeout:
                log.error("no start after %.0f s: %s", mono - t_open,
                          "no autopilot HEARTBEAT" if not v.autopilot.linked else "no fix passing the rule")
                rc = EXIT_NO_START
                break
            if v.finished is not None and v.finished_at is not None and mono - v.finished_at >= hw.record.linger:
                emit(v.shutdown("mission complete", mono=mono))
                break
            gps.ensure(sel, mono)
            for key, _ in sel.select(timeout=poll):
                mono, wall = time.monotonic(), time.time()
                if key.data == "gps":
                    for rep in gps.read(sel):
                        if rep.get("class") == "TPV":
                            emit(v.on_tpv(rep, mono=mono, wall=wall))
                        elif rep.get("class") == "VERSION":
                            log.info("gpsd %s (protocol %s.%s)", rep.get("release"), rep.get("proto_major"),
                                     rep.get("proto_minor"))
                elif key.data == "autopilot":
                    emit(v.on_autopilot_bytes(ap_link.read(), mono=mono))
                else:
                    emit(v.on_radio_bytes(radio.read(), mono=mono))
            emit(v.tick(mono=time.monotonic(), wall=time.time()))
    finally:
        status = v.finished
        record.close(_summary(v, gps, status, rc))
        log.info("agent %d: %s, %d stops recorded; radio %d frames, dropped %s; clock offset %s s (%d jumps)",
                 agent_id, status or "no status", record.n_stops, v.radio.frames, v.radio.dropped or "none",
                 f"{v.clock.last:+.3f}" if v.clock.last is not None else "unmeasured", v.clock.jumps)
        gps.close()
        ap_link.close()
        radio.close()
        sel.close()
    return rc
