"""GPS fixes from gpsd: its JSON reports parsed, a fix taken by a stated rule, sans-IO.

gpsd (the GPS service daemon, Debian's ``gpsd``) speaks newline-delimited JSON on TCP
(port 2947 by default; docs/at-sea.md). A client sends ``?WATCH={"enable":true,"json":true}``
and gpsd answers with ``VERSION``, ``DEVICES`` and ``WATCH`` reports, then a ``TPV``
(time-position-velocity) report at each fix of its receivers, and ``SKY`` (satellites,
DOPs). This module is the whole client: a documented JSON protocol needs no library
(the PyPI ``gps`` package is gpsd's own client frozen at 3.19 in 2019, and blocking).

- :class:`GpsdStream` takes the bytes as they come from the socket and returns the
  reports, each a dict; lines that are not JSON objects, or longer than gpsd ever writes,
  are counted and dropped.
- :class:`Tpv` is what a TPV says that the agent uses: ``mode`` (0 unknown, 1 no fix,
  2 2D, 3 3D), ``time`` (UTC, seconds since the epoch), ``lat``/``lon`` (degrees) and the
  error estimates ``epx``/``epy`` (m, 95 %) and ``eph`` (m, horizontal, 95 %).
- :class:`FixRule` is the stated rule a fix must pass to be taken as the vehicle's
  position x_k (thesis section 2.2: the stop's GPS fix).
- :class:`ClockOffset` measures the vehicle clock against GPS time at each TPV: the
  thesis's clock drift (section 2.4), now measured rather than simulated.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

__all__ = ["WATCH", "GpsdStream", "Tpv", "FixRule", "ClockOffset", "parse_time"]

#: what the client writes once connected: JSON reports, no NMEA passthrough
WATCH = b'?WATCH={"enable":true,"json":true};\n'
#: gpsd's longest report (GPS_JSON_RESPONSE_MAX is 4096 in gpsd 3.x); anything longer is not gpsd's
MAX_LINE = 16384


def parse_time(text: str) -> float:
    """Seconds since the Unix epoch of an ISO 8601 UTC time as gpsd writes it (``2026-12-23T16:30:00.000Z``)."""
    if not isinstance(text, str) or not text.endswith("Z"):
        raise ValueError(f"not an ISO 8601 UTC time: {text!r}")
    return datetime.fromisoformat(text[:-1] + "+00:00").timestamp()


@dataclass
class GpsdStream:
    """gpsd's reports out of the bytes of its socket (newline-delimited JSON objects)."""

    reports: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    version: dict[str, Any] | None = None  # its VERSION report, once seen
    _buf: bytearray = field(default_factory=bytearray)

    def _drop(self, why: str) -> None:
        self.dropped[why] = self.dropped.get(why, 0) + 1

    def feed(self, data: bytes) -> list[dict[str, Any]]:
        """Take bytes from gpsd; return the complete reports among them, in order."""
        self._buf += data
        out: list[dict[str, Any]] = []
        while True:
            end = self._buf.find(b"\n")
            if end < 0:
                if len(self._buf) > MAX_LINE:
                    self._drop("too long")
                    self._buf.clear()
                break
            line = bytes(self._buf[:end]).strip()
            del self._buf[: end + 1]
            if not line:
                continue
            if len(line) > MAX_LINE:
                self._drop("too long")
                continue
            try:
                obj = json.loads(line)
            except (ValueError, UnicodeDecodeError):
                self._drop("not json")
                continue
            if not isinstance(obj, dict) or not isinstance(obj.get("class"), str):
                self._drop("no class")
                continue
            if obj["class"] == "VERSION":
                self.version = obj
            self.reports += 1
            out.append(obj)
        return out


def _num(obj: dict[str, Any], key: str) -> float | None:
    v = obj.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v)


@dataclass(frozen=True)
class Tpv:
    """A TPV report's fields the agent uses (None where gpsd left them out)."""

    mode: int
    time: float | None
    lat: float | None
    lon: float | None
    epx: float | None
    epy: float | None
    eph: float | None
    device: str | None = None

    @classmethod
    def of(cls, report: dict[str, Any]) -> "Tpv":
        """The TPV of a report of class ``TPV`` (ValueError for another class)."""
        if report.get("class") != "TPV":
            raise ValueError(f"not a TPV report: class {report.get('class')!r}")
        mode = report.get("mode")
        mode = mode if isinstance(mode, int) and not isinstance(mode, bool) and 0 <= mode <= 3 else 0
        t = None
        if isinstance(report.get("time"), str):
            try:
                t = parse_time(report["time"])
            except ValueError:
                t = None
        dev = report.get("device")
        return cls(mode=mode, time=t, lat=_num(report, "lat"), lon=_num(report, "lon"), epx=_num(report, "epx"),
                   epy=_num(report, "epy"), eph=_num(report, "eph"), device=dev if isinstance(dev, str) else None)

    @property
    def horizontal_error(self) -> float | None:
        """The horizontal error estimate (m, 95 %): eph, else the larger of epx and epy."""
        if self.eph is not None:
            return self.eph
        if self.epx is not None and self.epy is not None:
            return max(self.epx, self.epy)
        return None


@dataclass(frozen=True)
class FixRule:
    """Which TPV is a fix the agent takes: the stated rule (HW.toml ``[gps]``).

    A TPV passes when its ``mode`` is one of ``modes`` (2: 2D, 3: 3D), it has a time,
    a latitude and a longitude, and, when ``max_error`` is set, its horizontal error
    estimate (eph, else max(epx, epy); metres, 95 %) is known and at most ``max_error``.
    """

    modes: frozenset[int] = frozenset({2, 3})
    max_error: float | None = 10.0

    def check(self, tpv: Tpv) -> str | None:
        """None when ``tpv`` passes; else why not (logged by the shell)."""
        if tpv.mode not in self.modes:
            return f"mode {tpv.mode} is not one of {sorted(self.modes)}"
        if tpv.time is None or tpv.lat is None or tpv.lon is None:
            return "no time or position"
        if self.max_error is not None:
            err = tpv.horizontal_error
            if err is None:
                return "no error estimate (eph, epx/epy)"
            if err > self.max_error:
                return f"horizontal error {err:.1f} m above {self.max_error:g} m"
        return None


@dataclass
class ClockOffset:
    """The vehicle's clock against GPS time: offset = GPS time of a TPV - the vehicle clock at its receipt.

    Each offset includes the fix's way from the receiver through gpsd (tens of ms on a
    serial line), so it bounds the clock error from above by that latency. A change of
    the offset between two fixes beyond ``jump`` seconds is a clock jump (of either
    clock): it is returned by :meth:`measure` for the shell to log.
    """

    jump: float = 1.0
    last: float | None = None
    first: float | None = None
    n: int = 0
    jumps: int = 0

    def measure(self, gps_time: float, vehicle_time: float) -> tuple[float, float | None]:
        """(offset, its jump since the last measurement if above ``jump``, else None)."""
        off = gps_time - vehicle_time
        jumped = None
        if self.last is not None and abs(off - self.last) > self.jump:
            jumped = off - self.last
            self.jumps += 1
        if self.first is None:
            self.first = off
        self.last = off
        self.n += 1
        return off, jumped
