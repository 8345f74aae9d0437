"""Reading a current field from a file for a mission (the thin I/O shell of :mod:`auvfleet.world.field`).

:func:`load_field` opens the scenario's ``current.file`` with xarray, lazily (dask
chunks when dask is installed, else xarray's lazy backend arrays), finds the
components and the axes, and reads only the mission's box (its starts and targets,
plus a margin, plus one grid cell) and its time window (``mission.start_time`` to the
run's last instant, plus the launch window, plus one time step), into a
:class:`~auvfleet.world.field.CurrentField`.

What is refused, as :class:`FieldFileError` (a ValueError naming the file and the
variable): a file that cannot be read (0 bytes, not NetCDF/Zarr), no eastward or
northward component, components in units other than m/s or cm/s (or none), an axis
that is neither time, depth, lat/lon nor projected x/y in metres, several depth levels
without ``current.depth_range`` (or a range with no layer in it), a lat/lon field
without a ``[frame]``; and under ``outside = "refuse"``: a box or time window the file
does not cover, or a missing value (NaN, _FillValue, land) in the box.

Variables are found by ``standard_name`` (eastward_sea_water_velocity,
northward_sea_water_velocity, and the ``surface_``/``baroclinic_`` variants), else by
the names of the common products (CMEMS uo/vo, HYCOM water_u/water_v, ROMS-style u/v),
else as ``current.variables`` names them.
"""

from __future__ import annotations

import contextlib

import math
import os
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np

from auvfleet.protocol.ocean import box_margin, parse_time
from auvfleet.protocol.scenario import Scenario

from .field import CurrentField

__all__ = ["FieldFileError", "load_field", "open_dataset", "find_components", "mission_box", "mission_window",
           "UNITS", "field_for", "check_field", "read_whole"]

#: accepted units of a velocity component, normalised (lower case, no spaces), -> factor to m/s
UNITS = {
    "m/s": 1.0, "ms-1": 1.0, "ms^-1": 1.0, "m.s-1": 1.0, "ms**-1": 1.0, "meter/second": 1.0, "meters/second": 1.0,
    "metre/second": 1.0, "metres/second": 1.0, "meterspersecond": 1.0, "metrespersecond": 1.0, "m/sec": 1.0,
    "meter second-1": 1.0, "meters second-1": 1.0,
    "cm/s": 0.01, "cms-1": 0.01, "cms^-1": 0.01, "cm.s-1": 0.01, "cms**-1": 0.01, "centimeter/second": 0.01,
    "centimeters/second": 0.01, "centimetre/second": 0.01, "centimetres/second": 0.01,
}
_EAST = ("eastward_sea_water_velocity", "surface_eastward_sea_water_velocity",
         "baroclinic_eastward_sea_water_velocity", "eastward_sea_water_velocity_assuming_no_tide")
_NORTH = ("northward_sea_water_velocity", "surface_northward_sea_water_velocity",
          "baroclinic_northward_sea_water_velocity", "northward_sea_water_velocity_assuming_no_tide")
_NAMES = (("uo", "vo"), ("water_u", "water_v"), ("u", "v"), ("U", "V"))
_LON = ("lon", "longitude", "nav_lon", "x_lon")
_LAT = ("lat", "latitude", "nav_lat", "y_lat")
_DEPTH = ("depth", "z", "lev", "level", "deptht", "depthu", "depthv")
_TIME = ("time", "t", "time_counter", "ocean_time")
#: a length unit of a projected axis -> factor to metres
_LENGTH = {"m": 1.0, "meter": 1.0, "meters": 1.0, "metre": 1.0, "metres": 1.0, "km": 1000.0, "kilometer": 1000.0,
           "kilometers": 1000.0, "kilometre": 1000.0, "kilometres": 1000.0}


class FieldFileError(ValueError):
    """A current field file that cannot be used for this mission: names the file, the variable and why."""


def open_dataset(path: str | Path) -> Any:
    """The file as a lazy xarray Dataset (nothing read but the metadata); FieldFileError if unreadable."""
    try:
        import xarray as xr
    except ImportError:
        raise FieldFileError(f"{path}: reading a current field needs xarray and netCDF4: "
                             "pip install 'auvfleet[ocean]'") from None

    p = Path(path)
    if not p.exists():
        raise FieldFileError(f"{p}: current field file not found")
    if p.is_file() and p.stat().st_size == 0:
        raise FieldFileError(f"{p}: current field file is empty (0 bytes)")
    try:
        chunks: Any = {} if _have_dask() else None
        if p.is_dir() or p.suffix == ".zarr":
            return xr.open_zarr(p, chunks=chunks)
        return xr.open_dataset(p, chunks=chunks)
    except Exception as exc:  # noqa: BLE001 - any reader failure is the file's fault here
        raise FieldFileError(f"{p}: cannot read the current field file: {type(exc).__name__}: {exc}") from None


def _have_dask() -> bool:
    try:
        import dask.array  # noqa: F401
    except ImportError:
        return False
    return True


def find_components(ds: Any, path: str | Path, names: tuple[str, str] | None = None) -> tuple[str, str]:
    """The names of the eastward and northward components (see the module's docstring)."""
    if names is not None:
        missing = [n for n in names if n not in ds.data_vars]
        if missing:
            raise FieldFileError(f"{path}: variable {missing[0]!r} (current.variables) not in the file; "
                                 f"it has {sorted(map(str, ds.data_vars))}")
        return names
    by_std: dict[str, str] = {}
    for name, var in ds.data_vars.items():
        std = str(var.attrs.get("standard_name", ""))
        if std in _EAST and "u" not in by_std:
            by_std["u"] = str(name)
        if std in _NORTH and "v" not in by_std:
            by_std["v"] = str(name)
    if len(by_std) == 2:
        return by_std["u"], by_std["v"]
    for u, v in _NAMES:
        if u in ds.data_vars and v in ds.data_vars:
            return u, v
    which = "northward" if "u" in by_std else "eastward"
    raise FieldFileError(
        f"{path}: no {which} current velocity: no variable with standard_name {which}_sea_water_velocity, none "
        f"named uo/vo, water_u/water_v or u/v (current.variables names them); it has {sorted(map(str, ds.data_vars))}"
    )


def _units_factor(var: Any, name: str, path: str | Path) -> float:
    units = var.attrs.get("units")
    if units is None:
        raise FieldFileError(f"{path}: variable {name!r} has no units attribute (m/s or cm/s expected)")
    key = " ".join(str(units).strip().lower().split())
    factor = UNITS.get(key, UNITS.get(key.replace(" ", "")))
    if factor is None:
        raise FieldFileError(f"{path}: variable {name!r} is in {units!r}: not a velocity in m/s or cm/s")
    return factor


def _kind(ds: Any, dim: str) -> tuple[str, float]:
    """What a dimension is: ('time'|'depth'|'lon'|'lat'|'x'|'y'|'?', factor to metres for x/y)."""
    c = ds[dim] if dim in ds.coords or dim in ds.variables else None
    attrs = dict(c.attrs) if c is not None else {}
    std = str(attrs.get("standard_name", "")).lower()
    units = str(attrs.get("units", "")).lower().strip()
    axis = str(attrs.get("axis", "")).upper()
    if c is not None and np.issubdtype(c.dtype, np.datetime64):
        return "time", 1.0
    if std == "time" or axis == "T" or dim in _TIME:
        return "time", 1.0
    if std in ("depth", "height", "altitude") or axis == "Z" or dim.lower() in _DEPTH:
        return "depth", -1.0 if std in ("height", "altitude") or attrs.get("positive") == "up" else 1.0
    if std == "longitude" or units.startswith("degree") and units.endswith(("east", "e")) or dim.lower() in _LON:
        return "lon", 1.0
    if std == "latitude" or units.startswith("degree") and units.endswith(("north", "n")) or dim.lower() in _LAT:
        return "lat", 1.0
    if std == "projection_x_coordinate" or axis == "X" or dim.lower() in ("x", "xc", "easting"):
        return "x", _LENGTH.get(units, math.nan)
    if std == "projection_y_coordinate" or axis == "Y" or dim.lower() in ("y", "yc", "northing"):
        return "y", _LENGTH.get(units, math.nan)
    return "?", 1.0


def mission_window(scenario: Scenario) -> float:
    """Seconds from the launch to the last instant a run may reach (as the world's t_end, without clock slack)."""
    from auvfleet.mission.schedule import waypoint_schedule

    m = scenario.mission
    sch = waypoint_schedule(t0=m.t0, t_target=m.t_target, epsilon=m.epsilon, gamma=m.gamma)
    return (m.t_target - m.t0) + 2 * sch.t_eps + scenario.comms.listen_window + scenario.comms.hold + 1.0


def mission_box(scenario: Scenario) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) metres: every agent's start and target, plus current.margin."""
    pts = [scenario.start(i) for i in scenario.ids] + [scenario.target(i) for i in scenario.ids]
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    c = scenario.current
    margin = c.margin if c.margin is not None else box_margin(scenario.mission.epsilon,
                                                             math.hypot(max(xs) - min(xs), max(ys) - min(ys)))
    return (min(xs) - margin, max(xs) + margin, min(ys) - margin, max(ys) + margin)


def _geo_box(scenario: Scenario, box: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """The metres box as (lon0, lon1, lat0, lat1), from points along its edges."""
    frame = scenario.frame
    assert frame is not None
    x0, x1, y0, y1 = box
    lats, lons = [], []
    for s in np.linspace(0.0, 1.0, 9):
        for px, py in ((x0 + s * (x1 - x0), y0), (x0 + s * (x1 - x0), y1), (x0, y0 + s * (y1 - y0)),
                       (x1, y0 + s * (y1 - y0))):
            lat, lon = frame.to_latlon(px, py)
            lats.append(lat)
            lons.append(lon)
    return (min(lons), max(lons), min(lats), max(lats))


def _slice(axis: np.ndarray, lo: float, hi: float) -> slice:
    """Indices of an increasing axis covering [lo, hi], one point beyond each end where there is one."""
    i0 = max(int(np.searchsorted(axis, lo, side="right")) - 1, 0)
    i1 = min(int(np.searchsorted(axis, hi, side="left")) + 1, len(axis))
    if i1 - i0 < 2:
        i0, i1 = max(min(i0, len(axis) - 2), 0), min(max(i1, 2), len(axis))
    return slice(i0, i1)


_CACHE: "OrderedDict[tuple, CurrentField]" = OrderedDict()
_CACHE_MAX = 8


def check_field(scenario: Scenario) -> CurrentField | None:
    """Refuse (FieldFileError) a field scenario that cannot run, before any process starts; its field, or None.

    Reads the file as a run would (load_field: the box and the time window), and
    refuses what the world cannot fly through a field: a unicycle vehicle, a field
    current given per agent.
    """
    c = scenario.current
    for a in scenario.agents:
        if a.current is not None and a.current.model == "field":
            raise FieldFileError(f"agents {a.id}: current.model = 'field' is given once, in [current], for all agents")
    if c.model != "field":
        return None
    if scenario.vehicle.model != "integrator":
        raise FieldFileError(f"{c.file}: a current field needs vehicle.model = 'integrator' (the unicycle's "
                             "integration takes a constant current)")
    return load_field(scenario)


def field_for(scenario: Scenario) -> CurrentField | None:
    """The world's ``field`` argument: the scenario's current field, or None when its current is not a field."""
    return load_field(scenario) if scenario.current.model == "field" else None


def load_field(scenario: Scenario) -> CurrentField:
    """The scenario's current field over its mission's box and time window (a fresh copy: counts at zero).

    Cached by (file, its size and modification time, the options, the box, the window):
    a sweep's many runs of one scenario read the file once per process.
    """
    c = scenario.current
    if c.model != "field" or c.file is None:
        raise ValueError(f"scenario {scenario.name}: current.model is {c.model!r}, not 'field'")
    path = Path(c.file)
    try:
        st = path.stat()
        stamp: tuple = (st.st_size, st.st_mtime_ns)
    except OSError:
        stamp = ()
    box = mission_box(scenario)
    key = (str(path), stamp, c.variables, c.depth_range, c.outside, box, mission_window(scenario), c.launch_window,
           scenario.mission.start_time, scenario.frame.proj4() if scenario.frame else None)
    hit = _CACHE.get(key)
    if hit is None:
        hit = _read(scenario, path, box)
        _CACHE[key] = hit
        if len(_CACHE) > _CACHE_MAX:
            _CACHE.popitem(last=False)
    return hit.fresh()


def local_dask() -> Any:
    """Dask reads done here, in this thread, whatever scheduler is the process's default.

    A dask.distributed ``Client`` (a sweep on a cluster, a user's notebook) makes itself
    the default scheduler, and one that was not closed cleanly leaves that default behind
    with no client: every ``.values`` then raises "no Client active". A field's subset is
    small, so it is read synchronously.
    """
    if not _have_dask():
        return contextlib.nullcontext()
    import dask

    return dask.config.set(scheduler="synchronous")


def _read(scenario: Scenario, path: Path, box: tuple[float, float, float, float]) -> CurrentField:
    c = scenario.current
    ds = open_dataset(path)
    try:
        with local_dask():
            return _subset(ds, path, variables=c.variables, depth_range=c.depth_range, policy=c.outside,
                           scenario=scenario, box=box)
    finally:
        ds.close()


def read_whole(path: str | Path, *, variables: tuple[str, str] | None = None,
               depth_range: tuple[float, float] | None = None,
               bounds: tuple[float, float, float, float] | None = None) -> CurrentField:
    """The whole file as a field (``auvfleet currents show``; reads every value: for files that fit in memory).

    ``bounds`` (x0, x1, y0, y1) in the file's own coordinates: only that region (and every time).
    """
    p = Path(path)
    ds = open_dataset(p)
    try:
        with local_dask():
            return _subset(ds, p, variables=variables, depth_range=depth_range, policy="zero", scenario=None,
                           box=None, bounds=bounds)
    finally:
        ds.close()


def _subset(ds: Any, path: Path, *, variables: tuple[str, str] | None, depth_range: tuple[float, float] | None,
            policy: str, scenario: Scenario | None, box: tuple[float, float, float, float] | None,
            bounds: tuple[float, float, float, float] | None = None) -> CurrentField:
    """The field over ``box`` (metres, the scenario's) and the scenario's time window; the whole file without them."""
    un, vn = find_components(ds, path, variables)
    uvar, vvar = ds[un], ds[vn]
    if tuple(uvar.dims) != tuple(vvar.dims):
        raise FieldFileError(f"{path}: variables {un!r} {tuple(uvar.dims)} and {vn!r} {tuple(vvar.dims)} "
                             "are on different grids (a staggered grid is not read: interpolate to one grid first)")
    factors = (_units_factor(uvar, un, path), _units_factor(vvar, vn, path))
    kinds: dict[str, str] = {}
    scale: dict[str, float] = {}
    for dim in uvar.dims:
        kind, f = _kind(ds, str(dim))
        if kind == "?":
            raise FieldFileError(f"{path}: variable {un!r}: dimension {dim!r} is not time, depth, lat/lon or x/y "
                                 "(no standard_name, axis or units saying which)")
        if kind in kinds.values():
            raise FieldFileError(f"{path}: variable {un!r}: two dimensions are {kind}")
        if kind in ("x", "y") and not math.isfinite(f):
            raise FieldFileError(f"{path}: coordinate {dim!r}: units {ds[dim].attrs.get('units')!r}, not metres")
        kinds[str(dim)] = kind
        scale[str(dim)] = f
    have = set(kinds.values())
    geographic = "lon" in have or "lat" in have
    if geographic and not {"lon", "lat"} <= have or not geographic and not {"x", "y"} <= have:
        raise FieldFileError(f"{path}: variable {un!r} has dimensions {tuple(uvar.dims)}: needs lon and lat, or "
                             "x and y in metres")
    if geographic and scenario is not None and scenario.frame is None:
        raise FieldFileError(f"{path}: variable {un!r} is on a lat/lon grid: the scenario needs [frame] origin = "
                             "{lat = ..., lon = ...} to place the mission on it")
    dim_of = {k: d for d, k in kinds.items()}
    # -- the box, in the file's coordinates
    if box is None:
        pass  # bounds as given, in the file's coordinates (None: the whole extent)
    elif geographic:
        assert scenario is not None
        bounds = _geo_box(scenario, box)
    else:
        bounds = box
    margin_note = "a margin" if scenario is None or scenario.current.margin is None else "current.margin"
    sel: dict[str, Any] = {}
    axes: dict[str, np.ndarray] = {}
    for n, kind in enumerate(("lon", "lat") if geographic else ("x", "y")):
        d = dim_of[kind]
        a = np.asarray(ds[d].values, dtype=float) * scale[d]
        if a.size < 2:
            raise FieldFileError(f"{path}: coordinate {d!r} has {a.size} point(s): needs at least 2")
        order = np.argsort(a) if not np.all(np.diff(a) > 0) else None
        if order is not None:
            if np.any(np.diff(a[order]) <= 0):
                raise FieldFileError(f"{path}: coordinate {d!r} has repeated values")
            ds = ds.isel({d: order})
            a = a[order]
        if bounds is None:
            sel[d] = slice(0, a.size)
            axes[kind] = a
            continue
        lo, hi = bounds[2 * n], bounds[2 * n + 1]
        if geographic and kind == "lon" and a.max() > 180.0 and lo < 0:
            lo, hi = lo % 360.0, hi % 360.0  # a 0..360 file: the mission in the same convention
        if policy == "refuse" and not (a[0] <= lo and hi <= a[-1]):
            raise FieldFileError(
                f"{path}: variable {un!r}: coordinate {d!r} spans [{a[0]:.6g}, {a[-1]:.6g}], the mission's box "
                f"needs [{lo:.6g}, {hi:.6g}] (starts and targets plus {margin_note}; "
                "current.outside = 'zero' or 'clamp' to fly outside)"
            )
        sel[d] = _slice(a, lo, hi)
        axes[kind] = a[sel[d]]
    # -- time
    t_axis = None
    epoch = None
    if "time" in have:
        d = dim_of["time"]
        raw = ds[d].values
        if not np.issubdtype(raw.dtype, np.datetime64):
            raise FieldFileError(f"{path}: coordinate {d!r} is not a CF time (units 'seconds since ...')")
        times = raw.astype("datetime64[ns]")
        if times.size > 1 and np.any(np.diff(times) <= np.timedelta64(0, "ns")):
            raise FieldFileError(f"{path}: coordinate {d!r} is not increasing")
        secs = (times - times[0]).astype("timedelta64[ns]").astype(np.int64) / 1e9
        if scenario is None or times.size == 1:
            sel[d] = slice(0, times.size)
            t_axis = secs if times.size > 1 else None
        else:
            c = scenario.current
            start = np.datetime64(parse_time(scenario.mission.start_time), "ns") if scenario.mission.start_time \
                else times[0]
            end = start + np.timedelta64(int(round((mission_window(scenario) + c.launch_window) * 1e9)), "ns")
            if policy == "refuse" and not (times[0] <= start and end <= times[-1]):
                raise FieldFileError(
                    f"{path}: variable {un!r}: time {d!r} spans {times[0]} to {times[-1]}, the mission needs "
                    f"{start} to {end} (mission.start_time, the run and current.launch_window)"
                )
            s0 = float((start - times[0]).astype("timedelta64[ns]").astype(np.int64)) / 1e9
            s1 = float((end - times[0]).astype("timedelta64[ns]").astype(np.int64)) / 1e9
            sel[d] = _slice(secs, s0, s1)
            t_axis = secs[sel[d]]
        epoch = str(np.datetime_as_string(times[0], unit="s"))
    # -- depth
    weights = None
    if "depth" in have:
        d = dim_of["depth"]
        z = np.asarray(ds[d].values, dtype=float) * scale[d]
        if z.size > 1 or depth_range is not None:
            weights = _depth_weights(z, depth_range, path, un, d)
            nz = np.nonzero(weights)[0]
            sel[d] = slice(int(nz[0]), int(nz[-1]) + 1)
            weights = weights[sel[d]]
        else:
            sel[d] = slice(0, 1)
    order_dims = [dim_of[k] for k in ("time", "depth", "lat" if geographic else "y", "lon" if geographic else "x")
                  if k in have]
    comps = []
    for name, f in ((un, factors[0]), (vn, factors[1])):
        a = ds[name].isel(sel).transpose(*order_dims).values.astype(float)  # reads only the subset
        if "depth" in have:
            zaxis = order_dims.index(dim_of["depth"])
            a = _depth_average(a, weights, zaxis) if weights is not None else np.take(a, 0, axis=zaxis)
        comps.append(a * f)
    u, v = comps
    if policy == "refuse":
        for name, a in ((un, u), (vn, v)):
            bad = ~np.isfinite(a)
            if bad.any():
                raise FieldFileError(
                    f"{path}: variable {name!r}: {int(bad.sum())} missing value(s) (NaN, _FillValue or land) in the "
                    "mission's box and time window (current.outside = 'zero' or 'clamp' treats them as no current)"
                )
    return CurrentField(
        x=axes["lon" if geographic else "x"], y=axes["lat" if geographic else "y"], u=u, v=v, t=t_axis, epoch=epoch,
        geographic=geographic, outside=policy, name=f"{path} ({un}, {vn})",
    )


def _depth_weights(z: np.ndarray, rng: tuple[float, float] | None, path: Path, name: str, dim: str) -> np.ndarray:
    """Each level's thickness inside [z0, z1]: layers bounded half way between levels (the first and last at their level)."""
    if rng is None:
        raise FieldFileError(f"{path}: variable {name!r} has {z.size} depth levels ({dim!r}): give current.depth_range "
                             "= [z0, z1] (metres, positive down) to average over")
    if np.any(np.diff(z) <= 0):
        raise FieldFileError(f"{path}: coordinate {dim!r} must increase with depth")
    z0, z1 = rng
    if z.size == 1:
        return np.ones(1)
    mids = (z[:-1] + z[1:]) / 2.0
    lo = np.concatenate([[z[0]], mids])
    hi = np.concatenate([mids, [z[-1]]])
    w = np.clip(np.minimum(hi, z1) - np.maximum(lo, z0), 0.0, None)
    if not w.any():
        # a range inside one layer (or on a level): that layer alone
        inside = np.nonzero((lo <= z1) & (hi >= z0))[0]
        if inside.size == 0:
            raise FieldFileError(f"{path}: variable {name!r}: depth_range [{z0:g}, {z1:g}] m has no layer of {dim!r} "
                                 f"(levels {z[0]:g} to {z[-1]:g} m)")
        w = np.zeros(z.size)
        w[inside[0]] = 1.0
    return w


def _depth_average(a: np.ndarray, w: np.ndarray, axis: int) -> np.ndarray:
    """Thickness-weighted mean over ``axis``; a level missing (below the seabed) is left out, all missing is NaN."""
    a = np.moveaxis(a, axis, -1)
    ok = np.isfinite(a)
    num = np.where(ok, a, 0.0) @ w
    den = ok.astype(float) @ w
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)


def field_file_size(path: str | Path) -> int:
    return os.path.getsize(path)
