"""Analytic current fields written as CF NetCDF (``auvfleet currents make``): double gyre, eddy, tidal, shear.

Each function gives omega(x, y, t) in m/s at positions in metres and seconds since the
field's start; :func:`dataset` samples one on a grid and returns an xarray Dataset with
CF attributes (``standard_name``, ``units``, ``axis``), on projected x/y in metres or,
given an origin, on a lat/lon grid around it. No file I/O here (the CLI writes it).

* double gyre (Shadden, Lekien and Marsden 2005, scaled): on [x0, x0 + 2L] x [y0, y0 + L],
  psi = (U L / pi) sin(pi f(s, t)) sin(pi r), s = (x - x0)/L, r = (y - y0)/L,
  f = a sin(w t) s^2 + (1 - 2 a sin(w t)) s; u = -dpsi/dy, v = dpsi/dx;
* eddy: a Gaussian vortex of radius R whose azimuthal speed peaks at U on r = R,
  v_theta = U (r / R) exp((1 - r^2 / R^2) / 2), its centre drifting at (cx, cy) m/s;
* tidal: a uniform mean plus an M2 tide along a heading, with a phase that travels
  along it: omega = mean + A cos(2 pi t / T - 2 pi s / lambda) (cos h, sin h),
  s the distance along the heading;
* shear: u = u0 + s (y - y0), v = v0 (steady): a drifter from (x, y) moves to
  (x + (u0 + s (y - y0)) t + s v0 t^2 / 2, y + v0 t), the closed form the tests use.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

__all__ = ["FIELDS", "dataset", "double_gyre", "eddy", "tidal", "shear", "EPOCH"]

#: the first time of a made field unless told otherwise
EPOCH = "2026-01-01T00:00:00"

Flow = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


def double_gyre(*, x0: float = -300.0, y0: float = -300.0, L: float = 600.0, U: float = 1.5, a: float = 0.25,
                period: float = 600.0) -> Flow:
    """The double gyre (see the module's docstring); U is the peak speed of the steady gyres."""
    w = 2 * math.pi / period

    def flow(x, y, t):
        s, r = (x - x0) / L, (y - y0) / L
        eps = a * np.sin(w * t)
        f = eps * s * s + (1 - 2 * eps) * s
        dfds = 2 * eps * s + (1 - 2 * eps)
        u = -U * np.sin(np.pi * f) * np.cos(np.pi * r)
        v = U * np.cos(np.pi * f) * np.sin(np.pi * r) * dfds
        return u, v

    return flow


def eddy(*, xc: float = 250.0, yc: float = 0.0, R: float = 200.0, U: float = 1.0, cx: float = 0.0,
         cy: float = 0.0) -> Flow:
    """A Gaussian eddy (anticlockwise for U > 0) centred at (xc + cx t, yc + cy t)."""

    def flow(x, y, t):
        dx, dy = x - (xc + cx * t), y - (yc + cy * t)
        g = U / R * np.exp(0.5 * (1 - (dx * dx + dy * dy) / (R * R)))
        return -g * dy, g * dx

    return flow


def tidal(*, mean_u: float = 0.0, mean_v: float = 0.0, amplitude: float = 1.0, heading: float = 0.0,
          period: float = 44712.0, wavelength: float = 2.0e5, phase: float = 0.0) -> Flow:
    """An M2 tide (period 12.42 h) along ``heading`` (degrees from east), plus a mean."""
    h = math.radians(heading)
    ch, sh = math.cos(h), math.sin(h)

    def flow(x, y, t):
        s = x * ch + y * sh
        q = amplitude * np.cos(2 * np.pi * t / period - 2 * np.pi * s / wavelength + math.radians(phase))
        return mean_u + q * ch, mean_v + q * sh

    return flow


def shear(*, u0: float = 0.5, s: float = 1e-3, v0: float = 0.2, y0: float = 0.0) -> Flow:
    """u = u0 + s (y - y0), v = v0: linear in space, steady."""

    def flow(x, y, t):
        return u0 + s * (y - y0) + 0.0 * x, v0 + 0.0 * x + 0.0 * y

    return flow


FIELDS: dict[str, Callable[..., Flow]] = {"double-gyre": double_gyre, "eddy": eddy, "tidal": tidal, "shear": shear}


def dataset(
    flow: Flow,
    *,
    x: np.ndarray,
    y: np.ndarray,
    times: np.ndarray | None,
    epoch: str = EPOCH,
    origin: tuple[float, float] | None = None,
    names: tuple[str, str] = ("uo", "vo"),
    units: str = "m s-1",
    title: str = "",
    dtype: Any = np.float32,
) -> Any:
    """The field sampled on a grid as a CF Dataset (time, y, x) or (time, lat, lon).

    ``times`` in seconds since ``epoch`` (None: a steady field, no time axis). With
    ``origin`` = (lat, lon) the grid is lat/lon: lat = lat0 + y / 111195, lon = lon0 +
    x / (111195 cos lat0) degrees, and the field is evaluated at each node's metres in a
    local azimuthal-equidistant projection about the origin (pyproj).
    """
    import xarray as xr

    scale = 0.01 if units.startswith("cm") else 1.0
    xx, yy = np.meshgrid(np.asarray(x, float), np.asarray(y, float))
    if origin is not None:
        from pyproj import Transformer

        lat0, lon0 = origin
        lat = lat0 + np.asarray(y, float) / 111195.0
        lon = lon0 + np.asarray(x, float) / (111195.0 * math.cos(math.radians(lat0)))
        fwd = Transformer.from_crs("EPSG:4326", f"+proj=aeqd +lat_0={lat0!r} +lon_0={lon0!r} +datum=WGS84 +units=m",
                                   always_xy=True)
        LON, LAT = np.meshgrid(lon, lat)
        xx, yy = fwd.transform(LON, LAT)
    ts = [0.0] if times is None else [float(t) for t in times]
    us, vs = [], []
    for t in ts:
        u, v = flow(xx, yy, np.full(xx.shape, t))
        us.append(np.asarray(u, float) / scale)
        vs.append(np.asarray(v, float) / scale)
    if origin is not None:
        dims = ("lat", "lon")
        coords: dict[str, Any] = {
            "lat": ("lat", lat, {"standard_name": "latitude", "units": "degrees_north", "axis": "Y"}),
            "lon": ("lon", lon, {"standard_name": "longitude", "units": "degrees_east", "axis": "X"}),
        }
    else:
        dims = ("y", "x")
        coords = {
            "y": ("y", np.asarray(y, float), {"standard_name": "projection_y_coordinate", "units": "m", "axis": "Y",
                                              "long_name": "metres north"}),
            "x": ("x", np.asarray(x, float), {"standard_name": "projection_x_coordinate", "units": "m", "axis": "X",
                                              "long_name": "metres east"}),
        }
    if times is not None:
        dims = ("time", *dims)
        coords["time"] = ("time", np.asarray(ts, float),
                          {"standard_name": "time", "units": f"seconds since {epoch.replace('T', ' ')}",
                           "axis": "T", "calendar": "standard"})
        U, V = np.stack(us), np.stack(vs)
    else:
        U, V = us[0], vs[0]
    attrs_u = {"standard_name": "eastward_sea_water_velocity", "units": units, "long_name": "eastward current"}
    attrs_v = {"standard_name": "northward_sea_water_velocity", "units": units, "long_name": "northward current"}
    ds = xr.Dataset(
        {names[0]: (dims, U.astype(dtype), attrs_u), names[1]: (dims, V.astype(dtype), attrs_v)},
        coords=coords,
        attrs={"Conventions": "CF-1.8", "title": title, "source": "auvfleet currents make (analytic)"},
    )
    return ds


def write_netcdf(ds: Any, path: Any) -> None:
    """Write a Dataset as compressed NetCDF-4 (zlib), times as CF numbers (the I/O of ``currents make``)."""
    enc: dict[str, Any] = {name: {"zlib": True, "complevel": 4} for name in ds.data_vars}
    if "time" in ds.coords:
        enc["time"] = {"dtype": "float64"}
        ds = ds.copy()
        units = ds["time"].attrs.pop("units")
        cal = ds["time"].attrs.pop("calendar", "standard")
        enc["time"].update(units=units, calendar=cal)
        import pandas as pd

        origin = np.datetime64(pd.Timestamp(units.split("since", 1)[1].strip()).to_datetime64(), "ns")
        ds = ds.assign_coords(time=("time", origin + (ds["time"].values * 1e9).astype("timedelta64[ns]"),
                                    ds["time"].attrs))
    from auvfleet.world.field_io import local_dask

    with local_dask():  # (not on a dask.distributed default left behind by a closed client)
        ds.to_netcdf(path, encoding=enc)
