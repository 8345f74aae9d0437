"""WGS84 latitude and longitude to the scenario's metres and back, about a datum (no I/O).

The scenario's positions are Cartesian metres (x east, y north) from an origin; at sea
a GPS gives WGS84 degrees. :class:`Datum` is that origin, (lat0, lon0), and maps
between the two on the local tangent plane with the ellipsoid's radii of curvature at
lat0 (an equirectangular projection)::

    x = (lon - lon0) N(lat0) cos(lat0),    y = (lat - lat0) M(lat0)
    M = a (1 - e^2) / (1 - e^2 sin^2 lat0)^(3/2),    N = a / (1 - e^2 sin^2 lat0)^(1/2)

(angles in radians; a, e^2 of WGS84). Over a mission area of a few kilometres the
projection's own error is centimetres (the scale of x drifts with cos(lat) away from
lat0: 5e-5 relative 500 m north of the datum at 45 degrees), far below a GPS fix's;
both the hardware shell and the hardware-in-the-loop world use this same map, so a
position written as NMEA and read back differs only by the sentence's precision.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Datum", "WGS84_A", "WGS84_E2", "metres_per_degree"]

WGS84_A = 6378137.0  # semi-major axis, m
WGS84_F = 1 / 298.257223563
WGS84_E2 = WGS84_F * (2 - WGS84_F)  # first eccentricity squared


def metres_per_degree(lat0: float) -> tuple[float, float]:
    """Metres per degree of (longitude, latitude) at latitude ``lat0`` (degrees): N cos(lat0), M."""
    phi = math.radians(lat0)
    s2 = math.sin(phi) ** 2
    m = WGS84_A * (1 - WGS84_E2) / (1 - WGS84_E2 * s2) ** 1.5
    n = WGS84_A / math.sqrt(1 - WGS84_E2 * s2)
    return math.radians(1) * n * math.cos(phi), math.radians(1) * m


@dataclass(frozen=True)
class Datum:
    """The scenario's origin (x = y = 0) at (``lat``, ``lon``) degrees, WGS84."""

    lat: float
    lon: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat) and -89.0 <= self.lat <= 89.0):
            raise ValueError(f"datum latitude {self.lat} is not within -89..89 degrees")
        if not (math.isfinite(self.lon) and -180.0 <= self.lon <= 180.0):
            raise ValueError(f"datum longitude {self.lon} is not within -180..180 degrees")

    def to_xy(self, lat: float, lon: float) -> tuple[float, float]:
        """Metres east and north of the datum of the point (``lat``, ``lon``) degrees."""
        kx, ky = metres_per_degree(self.lat)
        dlon = (lon - self.lon + 540.0) % 360.0 - 180.0  # across the antimeridian
        return dlon * kx, (lat - self.lat) * ky

    def to_latlon(self, x: float, y: float) -> tuple[float, float]:
        """Degrees (lat, lon) of the point ``x`` m east and ``y`` m north of the datum."""
        kx, ky = metres_per_degree(self.lat)
        lon = self.lon + x / kx
        return self.lat + y / ky, (lon + 540.0) % 360.0 - 180.0
