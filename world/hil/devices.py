"""One vehicle's devices as the world plays them for hardware in the loop (I/O; docs/at-sea.md).

For an agent run with ``auvfleet agent ... --hardware HW.toml`` on the bench:

- **GPS**: a pty whose far end is read by a real gpsd (Debian's, started here with
  ``-N -n -b`` on a free 127.0.0.1 port and its control socket in a private folder,
  never the system's 2947 service); NMEA 0183 GGA and RMC sentences
  (:mod:`.nmea`) of the vehicle's true position are written into it at ``gps_hz`` while
  the vehicle is surfaced, none while it is submerged;
- **autopilot**: a UDP socket on 127.0.0.1 answering MAVLink as :mod:`.autopilot`'s
  endpoint (the agent's ``autopilot.endpoint`` is ``udpout:127.0.0.1:PORT``);
- **radio**: a pty pair: the agent opens the far end as its modem; the world reads the
  frames it transmits (protocol.framing) and writes those it hears.

:meth:`VehicleDevices.close` ends gpsd (by its pid) and closes every descriptor, even
after a failure; :attr:`pids` lists what it started, so a test can check that it is gone.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import tty
from dataclasses import dataclass, field
from pathlib import Path

from auvfleet.mission.geo import Datum
from auvfleet.protocol.framing import FrameDecoder, RadioFrame

from .autopilot import AutopilotEndpoint
from .faults import HilFaults
from .nmea import fix_sentences

__all__ = ["VehicleDevices", "GpsdError", "free_port", "gpsd_available"]


class GpsdError(RuntimeError):
    """gpsd is missing or did not come up (the message says which)."""


def gpsd_available() -> str | None:
    """The gpsd executable's path, or None when Debian's ``gpsd`` is not installed."""
    return shutil.which("gpsd") or (os.path.exists("/usr/sbin/gpsd") and "/usr/sbin/gpsd") or None


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pty() -> tuple[int, str, int]:
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    return master, os.ttyname(slave), slave


@dataclass
class VehicleDevices:
    """The GPS (gpsd on a pty), autopilot (MAVLink over UDP) and radio (pty) of one vehicle."""

    agent_id: int
    datum: Datum
    flavour: str = "ardusub"
    gps_hz: float = 5.0
    hdop: float = 0.9
    telemetry_hz: float = 10.0
    max_payload: int = 65535
    autopilot: AutopilotEndpoint = field(init=False)
    radio_in: FrameDecoder = field(init=False)
    pids: list[int] = field(default_factory=list)
    gpsd_port: int = 0
    udp_port: int = 0
    gps_tty: str = ""
    radio_tty: str = ""
    nmea_written: int = 0
    radio_dropped: int = 0  # bytes for the agent's modem that it never took
    gps_off: tuple[float, float] | None = None  # a fault: no NMEA between these times of pump's ``now``
    faults: HilFaults = field(default_factory=HilFaults)  # the schedule played (mission time = now - faults_t0)
    faults_t0: float = 0.0  # pump's ``now`` at the mission's start
    faults_played: dict[str, int] = field(default_factory=dict)  # what was played, for the record
    max_backlog: int = 1 << 20
    _fds: list[int] = field(default_factory=list)
    _gps_master: int = -1
    _radio_master: int = -1
    _udp: socket.socket | None = None
    _peer: tuple[str, int] | None = None
    _gpsd: subprocess.Popen | None = None
    _tmp: str | None = None
    _last_nmea: float | None = None
    _radio_out: bytearray = field(default_factory=bytearray)
    _garbage_next: int = 0

    def __post_init__(self) -> None:
        self.autopilot = AutopilotEndpoint(flavour=self.flavour, rate_hz=self.telemetry_hz)
        self.radio_in = FrameDecoder(max_payload=self.max_payload)

    # ------------------------------------------------------------ life
    def open(self, *, gpsd_timeout: float = 10.0) -> "VehicleDevices":
        exe = gpsd_available()
        if exe is None:
            raise GpsdError("gpsd is not installed (Debian: apt-get install gpsd gpsd-clients)")
        try:
            self._tmp = tempfile.mkdtemp(prefix=f"auvfleet-hil-{self.agent_id}-")
            self._gps_master, self.gps_tty, gs = _pty()
            self._radio_master, self.radio_tty, rs = _pty()
            self._fds += [self._gps_master, gs, self._radio_master, rs]
            self._udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._udp.bind(("127.0.0.1", 0))
            self._udp.setblocking(False)
            self.udp_port = self._udp.getsockname()[1]
            self.gpsd_port = free_port()
            self._gpsd = subprocess.Popen(
                [exe, "-N", "-n", "-b", "-S", str(self.gpsd_port), "-F", f"{self._tmp}/gpsd.sock", self.gps_tty],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=open(f"{self._tmp}/gpsd.log", "wb"),
                start_new_session=True)
            self.pids.append(self._gpsd.pid)
            end = time.monotonic() + gpsd_timeout
            while True:
                if self._gpsd.poll() is not None:
                    raise GpsdError(f"gpsd exited with {self._gpsd.returncode}: "
                                    + Path(f"{self._tmp}/gpsd.log").read_text(errors="replace")[-500:])
                try:
                    socket.create_connection(("127.0.0.1", self.gpsd_port), timeout=0.2).close()
                    break
                except OSError:
                    if time.monotonic() > end:
                        raise GpsdError(f"gpsd did not listen on 127.0.0.1:{self.gpsd_port} in {gpsd_timeout:.0f} s")
                    time.sleep(0.05)
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        if self._gpsd is not None and self._gpsd.poll() is None:
            self._gpsd.send_signal(signal.SIGTERM)
            try:
                self._gpsd.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._gpsd.kill()
                self._gpsd.wait(timeout=5)
        if self._udp is not None:
            self._udp.close()
            self._udp = None
        for fd in self._fds:
            try:
                os.close(fd)
            except OSError:
                pass
        self._fds = []
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def __enter__(self) -> "VehicleDevices":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def hardware_toml(self, *, record_dir: Path, quiet: float = 0.3, linger: float = 1.0,
                      start_timeout: float = 60.0, gps: str = "") -> str:
        """The agent's hardware file for these devices (``gps``: more lines of its ``[gps]`` table)."""
        return "\n".join([
            "[datum]", f"lat = {self.datum.lat!r}", f"lon = {self.datum.lon!r}",
            "[gps]", 'host = "127.0.0.1"', f"port = {self.gpsd_port}", *([gps] if gps else []),
            "[autopilot]", f'endpoint = "udpout:127.0.0.1:{self.udp_port}"', f'flavour = "{self.flavour}"',
            "[radio]", f'device = "{self.radio_tty}"', f"quiet = {quiet!r}",
            "[record]", f'dir = "{record_dir}"', f"linger = {linger!r}", f"start_timeout = {start_timeout!r}",
            "",
        ])

    # ------------------------------------------------------------ the world's clock
    def pump(self, *, now: float, wall: float, x: tuple[float, float], sky: bool = True) -> list[RadioFrame]:
        """Serve the devices at world time ``now`` (wall clock ``wall`` for GPS time), the vehicle at ``x``;
        NMEA only while it is surfaced and ``sky`` (its receiver has fixed again: world/hil/sea.py).

        Returns the radio frames the agent transmitted since the last call.
        """
        assert self._udp is not None
        lat, lon = self.datum.to_latlon(*x)
        ap = self.autopilot
        tm = now - self.faults_t0  # mission time, for the fault schedule
        f = self.faults
        if f.reject:
            ap.reject = f.reject
        if f.ignore:
            ap.ignore = f.ignore
        silent = f.autopilot_silent_at(tm)
        if silent and not ap.silent:
            self._played("autopilot silent")
        ap.silent = silent
        while self._garbage_next < len(f.radio_garbage) and f.radio_garbage[self._garbage_next][0] <= tm:
            self._radio_out += f.radio_garbage[self._garbage_next][1]
            self._garbage_next += 1
            self._played("radio garbage")
        ap.set_state(lat=lat, lon=lon, depth=ap.dive_depth if ap.submerged else 0.0)
        while True:
            try:
                data, self._peer = self._udp.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            answer = ap.feed(data, now)
            if answer:
                self._udp.sendto(answer, self._peer)
        out = ap.poll(now)
        if out and self._peer is not None:
            self._udp.sendto(out, self._peer)
        gps_off = (self.gps_off is not None and self.gps_off[0] <= now < self.gps_off[1]) or f.gps_silent_at(tm)
        if sky and not ap.submerged and not gps_off and (
                self._last_nmea is None or now - self._last_nmea >= 1.0 / self.gps_hz - 1e-9):
            self._last_nmea = now
            try:
                skew = f.gps_time_error_at(tm)
                if skew and not self.faults_played.get("gps time jump"):
                    self._played("gps time jump")
                data = fix_sentences(t=wall + skew, lat=lat, lon=lon, hdop=self.hdop)
                if os.write(self._gps_master, data) == len(data):  # (gpsd reads its pty at once: never short)
                    self.nmea_written += 1
            except (BlockingIOError, InterruptedError):
                pass
        self._flush_radio()
        frames: list[RadioFrame] = []
        while True:
            try:
                chunk = os.read(self._radio_master, 65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # EIO: the agent's end is not open (yet, or any more)
                break
            if not chunk:
                break
            frames += self.radio_in.feed(chunk)
        return frames

    def _played(self, what: str) -> None:
        self.faults_played[what] = self.faults_played.get(what, 0) + 1

    def hear(self, data: bytes) -> None:
        """Bytes (framed radio frames) for the agent's modem: written now, as far as the line takes them,
        the rest at the next :meth:`pump` (a pty holds a few KiB; nothing is dropped unless the agent reads
        nothing while ``max_backlog`` bytes pile up, counted in :attr:`radio_dropped`)."""
        self._radio_out += data
        self._flush_radio()

    def _flush_radio(self) -> None:
        while self._radio_out:
            try:
                n = os.write(self._radio_master, self._radio_out)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # EIO: the agent's end is not open (yet, or any more): the air keeps nothing
                self.radio_dropped += len(self._radio_out)
                self._radio_out.clear()
                break
            del self._radio_out[:n]
        if len(self._radio_out) > self.max_backlog:
            self.radio_dropped += len(self._radio_out)
            self._radio_out.clear()
