"""NMEA 0183 sentences of a GPS receiver at a given position and time (no I/O).

The hardware-in-the-loop world plays a vehicle's GPS receiver: while the vehicle is
surfaced it writes, once per fix, a ``GGA`` (time, position, fix quality, satellites,
HDOP, altitude) and an ``RMC`` (time, status, position, speed, track, date) sentence,
each ``$...*hh\\r\\n`` with its checksum (the XOR of every byte between ``$`` and ``*``,
two hex digits), as NMEA 0183 4.x says. gpsd reads them from a pty as from a serial
receiver and reports TPVs to the agent's hardware shell.

Positions are written with ``MINUTE_DECIMALS`` decimals of arc-minutes: 1e-6' is
1.85 mm of latitude, and at most that of longitude (times cos(lat)), so a position read
back is within :func:`position_quantum` of the one written, per axis.
"""

from __future__ import annotations

import math
from datetime import datetime, timezone

from auvfleet.mission.geo import metres_per_degree

__all__ = ["checksum", "sentence", "gga", "rmc", "fix_sentences", "position_quantum", "MINUTE_DECIMALS"]

MINUTE_DECIMALS = 6


def checksum(body: str) -> str:
    """The NMEA checksum of the text between ``$`` and ``*``: two upper-case hex digits."""
    c = 0
    for b in body.encode("ascii"):
        c ^= b
    return f"{c:02X}"


def sentence(body: str) -> bytes:
    """``$body*hh\\r\\n``."""
    return f"${body}*{checksum(body)}\r\n".encode("ascii")


def _hhmmss(t: float) -> str:
    d = datetime.fromtimestamp(round(t, 2), tz=timezone.utc)
    return d.strftime("%H%M%S") + f".{d.microsecond // 10000:02d}"


def _angle(value: float, deg_digits: int, pos: str, neg: str) -> tuple[str, str]:
    hemi = pos if value >= 0 else neg
    v = abs(value)
    deg = int(v)
    minutes = round((v - deg) * 60.0, MINUTE_DECIMALS)
    if minutes >= 60.0:
        deg, minutes = deg + 1, 0.0
    return f"{deg:0{deg_digits}d}{minutes:0{3 + MINUTE_DECIMALS}.{MINUTE_DECIMALS}f}", hemi


def gga(*, t: float, lat: float, lon: float, sats: int = 9, hdop: float = 0.9, alt: float = 0.0,
        talker: str = "GP") -> bytes:
    """A GGA sentence: a GPS fix (quality 1) at UTC time ``t`` (epoch seconds), ``lat``/``lon`` degrees."""
    la, ns = _angle(lat, 2, "N", "S")
    lo, ew = _angle(lon, 3, "E", "W")
    return sentence(f"{talker}GGA,{_hhmmss(t)},{la},{ns},{lo},{ew},1,{sats:02d},{hdop:.1f},{alt:.1f},M,0.0,M,,")


def rmc(*, t: float, lat: float, lon: float, speed_kn: float = 0.0, track: float = 0.0, talker: str = "GP") -> bytes:
    """An RMC sentence (status A, valid; mode indicator A, autonomous) at UTC time ``t``."""
    la, ns = _angle(lat, 2, "N", "S")
    lo, ew = _angle(lon, 3, "E", "W")
    d = datetime.fromtimestamp(round(t, 2), tz=timezone.utc)
    return sentence(f"{talker}RMC,{_hhmmss(t)},A,{la},{ns},{lo},{ew},{speed_kn:.2f},{track:.1f},"
                    f"{d.strftime('%d%m%y')},,,A")


def fix_sentences(*, t: float, lat: float, lon: float, hdop: float = 0.9) -> bytes:
    """One fix's sentences, GGA then RMC (a receiver's usual order within a second)."""
    return gga(t=t, lat=lat, lon=lon, hdop=hdop) + rmc(t=t, lat=lat, lon=lon)


def position_quantum(lat: float) -> tuple[float, float]:
    """Metres (east, north) of one unit of the last decimal written, at latitude ``lat``.

    A position read back is within half of it of the one written (per axis), before
    gpsd's own printing (9 decimals of degrees, 0.1 mm).
    """
    unit = 10.0 ** -MINUTE_DECIMALS / 60.0  # degrees
    kx, ky = metres_per_degree(lat)
    return unit * kx, unit * ky


if __name__ == "__main__":  # pragma: no cover - a look at the sentences
    import sys
    import time

    sys.stdout.buffer.write(fix_sentences(t=time.time(), lat=43.0 + math.pi / 1000, lon=5.0 + math.e / 1000))
