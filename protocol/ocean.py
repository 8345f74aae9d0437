"""The scenario's ocean: a current field read from a file, the mission's date, the geographic frame.

Three small pieces of the scenario (protocol/scenario.py imports them):

* :class:`FieldOptions`, the ``[current]`` keys of ``model = "field"``: the file (NetCDF or
  Zarr, relative to the scenario file), the variables, the depth range averaged over, the
  policy outside the field (``outside``), the RK4 sub-step ``dt`` of the drift integral and
  the launch window a seed draws the launch in. Mixed into :class:`~protocol.scenario.Current`.
* :class:`MissionTime`, ``mission.start_time``: the date of t0 (ISO 8601), mixed into
  :class:`~protocol.scenario.Mission`.
* :class:`Frame`, the ``[frame]`` section: a WGS84 origin and a local azimuthal-equidistant
  projection centred on it; :func:`apply_frame` turns the ``{lat, lon}`` positions of a
  scenario document into metres east/north of the origin before validation.

No I/O here: the file is opened by :mod:`auvfleet.world.field_io`.
"""

from __future__ import annotations

import datetime as _dt
import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

__all__ = [
    "FieldOptions", "MissionTime", "Frame", "LatLon", "apply_frame", "FrameError", "parse_time", "OUTSIDE_POLICIES",
    "FIELD_DEFAULT_DT",
]

Finite = Annotated[float, Field(allow_inf_nan=False)]

#: what the world does at a position or time outside the field, or on a missing value (NaN, _FillValue, land)
OUTSIDE_POLICIES = ("refuse", "zero", "clamp")
#: the RK4 sub-step of a dive's drift integral (s) when the scenario gives none
FIELD_DEFAULT_DT = 10.0


class FrameError(ValueError):
    """A position given in lat/lon that cannot be placed (no [frame], or not a {lat, lon} table)."""


def parse_time(text: str) -> _dt.datetime:
    """An ISO 8601 date/time as a naive UTC datetime ("2026-03-01", "2026-03-01T06:00:00Z")."""
    s = str(text).strip()
    if s.endswith("Z"):
        s = s[:-1] + "+00:00"
    t = _dt.datetime.fromisoformat(s)
    if t.tzinfo is not None:
        t = t.astimezone(_dt.timezone.utc).replace(tzinfo=None)
    return t


class FieldOptions(BaseModel):
    """``[current]`` keys of ``model = "field"`` (a current field read from a file).

    ``file``: NetCDF (or Zarr) path, relative to the scenario file. ``variables``: the
    eastward and northward components' names (default: found by ``standard_name``
    eastward/northward_sea_water_velocity, else uo/vo, water_u/water_v, u/v).
    ``depth_range`` [z0, z1] (m, positive down): the layers in it averaged, weighted by
    thickness. ``outside``: at a position or time outside the field, or a missing value:
    ``refuse`` (plan refuses the mission; a vehicle that leaves it aborts the run),
    ``zero`` (no current there) or ``clamp`` (the nearest edge's value; a missing value is
    zero). ``dt``: RK4 sub-step of a dive's drift (s). ``launch_window`` (s): the launch
    is drawn per seed, uniformly in [0, launch_window], after ``mission.start_time``.
    ``margin`` (m): how far around the mission's box (its starts and targets) the field
    must reach (default: 2 epsilon + 10 % of the box's diagonal).
    """

    file: str | None = None
    variables: tuple[str, str] | None = None
    depth_range: tuple[Finite, Finite] | None = None
    outside: Literal["refuse", "zero", "clamp"] = "refuse"
    dt: Annotated[float, Field(gt=0, allow_inf_nan=False)] = FIELD_DEFAULT_DT
    launch_window: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    margin: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None

    @model_validator(mode="after")
    def _field_keys(self) -> "FieldOptions":
        model = getattr(self, "model", None)
        given = [k for k in ("file", "variables", "depth_range", "margin") if getattr(self, k) is not None]
        given += [k for k, d in (("outside", "refuse"), ("dt", FIELD_DEFAULT_DT), ("launch_window", 0.0))
                  if getattr(self, k) != d]
        if model != "field" and given:
            raise ValueError(f"{', '.join(given)}: only with model = 'field'")
        if model == "field" and not self.file:
            raise ValueError("model = 'field' needs file = 'PATH.nc' (relative to the scenario file)")
        if self.depth_range is not None and not self.depth_range[0] < self.depth_range[1]:
            raise ValueError(f"depth_range = {list(self.depth_range)}: needs z0 < z1 (metres, positive down)")
        return self


class MissionTime(BaseModel):
    """``mission.start_time``: the date and time of t0 (ISO 8601, UTC), for a field with dates."""

    start_time: str | None = None

    @field_validator("start_time")
    @classmethod
    def _iso(cls, v: str | None) -> str | None:
        if v is None:
            return v
        try:
            parse_time(v)
        except ValueError:
            raise ValueError(f"start_time = {v!r}: not an ISO 8601 date/time (e.g. 2026-03-01T06:00:00)") from None
        return v


class LatLon(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    lat: Annotated[float, Field(ge=-90, le=90)]
    lon: Annotated[float, Field(ge=-180, le=360)]


class Frame(BaseModel):
    """``[frame]``: where metres east/north are (section 2 of docs/ocean.md).

    ``origin`` (WGS84) is (0, 0); positions given as ``{lat, lon}`` are projected with a
    local azimuthal-equidistant projection centred on it (pyproj; :meth:`proj4` names it
    in the record). Distances from the origin are true; within the few tens of km of a
    mission, scale errors elsewhere are below 1e-5.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    origin: LatLon
    projection: Literal["aeqd"] = "aeqd"

    def proj4(self) -> str:
        return f"+proj=aeqd +lat_0={self.origin.lat!r} +lon_0={self.origin.lon!r} +datum=WGS84 +units=m +no_defs"

    def _transformers(self):
        cached = _TRANSFORMERS.get(self.proj4())
        if cached is None:
            try:
                from pyproj import Transformer
            except ImportError:
                raise FrameError("[frame]: positions in lat/lon need pyproj: pip install 'auvfleet[ocean]'") from None

            fwd = Transformer.from_crs("EPSG:4326", self.proj4(), always_xy=True)
            inv = Transformer.from_crs(self.proj4(), "EPSG:4326", always_xy=True)
            cached = _TRANSFORMERS[self.proj4()] = (fwd, inv)
        return cached

    def to_xy(self, lat: float, lon: float) -> tuple[float, float]:
        """(east, north) metres of a WGS84 point."""
        x, y = self._transformers()[0].transform(lon, lat)
        return (float(x), float(y))

    def to_latlon(self, x: float, y: float) -> tuple[float, float]:
        """(lat, lon) of a point (east, north) metres from the origin."""
        lon, lat = self._transformers()[1].transform(x, y)
        return (float(lat), float(lon))


_TRANSFORMERS: dict[str, Any] = {}


def _is_latlon(value: Any) -> bool:
    return isinstance(value, dict) and ("lat" in value or "lon" in value)


def apply_frame(data: dict[str, Any]) -> dict[str, Any]:
    """The scenario document with every ``{lat, lon}`` position in metres east/north of ``[frame] origin``.

    Positions that may be given in lat/lon: ``mission.start``, ``mission.target`` and
    ``agents[].start``. An offset c_Lj is a difference and stays in metres. Returns
    ``data`` itself when nothing is in lat/lon; raises :class:`FrameError` naming the
    field when a lat/lon position has no frame to go in.
    """
    places: list[tuple[str, dict[str, Any], str]] = []
    mission = data.get("mission")
    if isinstance(mission, dict):
        places += [(f"mission.{k}", mission, k) for k in ("start", "target") if _is_latlon(mission.get(k))]
    agents = data.get("agents")
    if isinstance(agents, list):
        for n, a in enumerate(agents):
            if isinstance(a, dict):
                if _is_latlon(a.get("start")):
                    places.append((f"agents.{n}.start", a, "start"))
                if _is_latlon(a.get("offset")):
                    raise FrameError(f"agents.{n}.offset: an offset c_Lj is metres east/north; "
                                     "give the agent's start as {lat, lon} instead")
    if not places:
        return data
    raw = data.get("frame")
    if raw is None:
        raise FrameError(f"{places[0][0]}: a position in lat/lon needs [frame] origin = {{lat = ..., lon = ...}}")
    try:
        frame = Frame.model_validate(raw)
    except ValueError as exc:
        raise FrameError(f"frame: {exc}") from None
    import copy

    out = copy.deepcopy(data)
    for name, _, key in places:
        parent = _lookup(out, name)
        try:
            p = LatLon.model_validate(parent[key])
        except ValueError as exc:
            raise FrameError(f"{name}: {exc}") from None
        parent[key] = list(frame.to_xy(p.lat, p.lon))
    return out


def _lookup(data: dict[str, Any], dotted: str) -> dict[str, Any]:
    node: Any = data
    for part in dotted.split(".")[:-1]:
        node = node[int(part)] if isinstance(node, list) else node[part]
    return node


def box_margin(epsilon: float, diagonal: float) -> float:
    """The default margin around the mission's box: 2 epsilon + 10 % of its diagonal (m)."""
    return 2.0 * epsilon + 0.1 * diagonal if math.isfinite(diagonal) else 2.0 * epsilon
