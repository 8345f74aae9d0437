"""Geographic scenarios (issue 25, section 2): [frame] origin, positions in lat/lon, lat/lon in the record and fields."""

from __future__ import annotations

import math

import numpy as np
import pytest

pyproj = pytest.importorskip("pyproj")
pytest.importorskip("xarray")

from auvfleet.engine import run_inproc
from auvfleet.oceanfields import dataset, write_netcdf
from auvfleet.protocol.ocean import Frame
from auvfleet.protocol.scenario import ScenarioError, load_scenario, parse_scenario
from auvfleet.world.field_io import FieldFileError, check_field, load_field
from auvfleet.world.ocean import FieldCurrent

from .conftest import EXAMPLES

ORIGIN = {"lat": 43.1, "lon": 5.9}  # off Toulon
GEOD = pyproj.Geod(ellps="WGS84")


def base(**changes):
    d = load_scenario(EXAMPLES / "example3.toml").model_dump(exclude_defaults=True)
    d["current"] = {"model": "none"}
    d.update(changes)
    return d


def test_lat_lon_positions_become_metres_east_north_of_the_origin():
    lat, lon = 43.1, 5.9 + 500.0 / (111320 * math.cos(math.radians(43.1)))
    d = base(frame={"origin": ORIGIN})
    d["mission"]["start"] = dict(ORIGIN)
    d["mission"]["target"] = {"lat": lat, "lon": lon}
    scn = parse_scenario(d)
    assert scn.mission.start == pytest.approx((0.0, 0.0), abs=1e-6)
    # azimuthal equidistant: the distance from the origin is the geodesic distance, the azimuth is kept
    az, _, dist = GEOD.inv(ORIGIN["lon"], ORIGIN["lat"], lon, lat)
    x, y = scn.mission.target
    assert math.hypot(x, y) == pytest.approx(dist, abs=1e-6)
    assert math.degrees(math.atan2(x, y)) == pytest.approx(az, abs=1e-9)
    assert scn.frame.to_latlon(x, y) == pytest.approx((lat, lon), abs=1e-12)
    assert "+proj=aeqd +lat_0=43.1 +lon_0=5.9" in scn.frame.proj4()


def test_a_lat_lon_position_needs_a_frame_and_offsets_stay_metres():
    d = base()
    d["mission"]["target"] = {"lat": 43.0, "lon": 6.0}
    with pytest.raises(ScenarioError, match=r"mission.target: a position in lat/lon needs \[frame\]"):
        parse_scenario(d)
    d = base(frame={"origin": ORIGIN})
    d["agents"][1]["offset"] = {"lat": 43.0, "lon": 6.0}
    with pytest.raises(ScenarioError, match="agents.1.offset: an offset c_Lj is metres"):
        parse_scenario(d)
    d = base(frame={"origin": {"lat": 95.0, "lon": 0.0}})
    d["mission"]["target"] = {"lat": 43.0, "lon": 6.0}
    with pytest.raises(ScenarioError, match="frame"):
        parse_scenario(d)


def test_records_keep_metres_and_add_lat_lon_per_stop_and_the_frame():
    plain = run_inproc(parse_scenario(base()), seed=3)
    scn = parse_scenario(base(frame={"origin": ORIGIN}))
    rec = run_inproc(scn, seed=3)
    assert rec["frame"] == {"origin": ORIGIN, "projection": scn.frame.proj4()}
    for aid, a in rec["agents"].items():
        for s, p in zip(a["stops"], plain["agents"][aid]["stops"]):
            assert s["x"] == p["x"]  # the metres are the same run's
            lat, lon = s["latlon"]
            assert scn.frame.to_xy(lat, lon) == pytest.approx(tuple(s["x"]), abs=1e-6)
    assert "latlon" not in plain["agents"]["1"]["stops"][0] and "frame" not in plain


def test_a_lat_lon_field_is_sampled_at_the_vehicles_true_lat_lon(tmp_path):
    """u = a (lat - lat0), v = b (lon - lon0) in degrees: the world's current at (x, y) is the field at its lat/lon."""
    lat0, lon0 = ORIGIN["lat"], ORIGIN["lon"]
    frame = Frame.model_validate({"origin": ORIGIN})
    inv = pyproj.Transformer.from_crs(frame.proj4(), "EPSG:4326", always_xy=True)

    def flow(x, y, t):  # a function of lat/lon through the metres dataset() evaluates it at
        lon, lat = inv.transform(x, y)
        return 100.0 * (np.asarray(lat) - lat0), -50.0 * (np.asarray(lon) - lon0)

    ds = dataset(flow, x=np.arange(-1500.0, 1501.0, 100.0), y=np.arange(-1000.0, 1001.0, 100.0),
                 times=np.arange(0.0, 1201.0, 600.0), origin=(lat0, lon0), dtype=np.float64)
    nc = tmp_path / "ll.nc"
    write_netcdf(ds, nc)
    d = base(frame={"origin": ORIGIN})
    d["current"] = {"model": "field", "file": str(nc), "margin": 700.0}
    scn = parse_scenario(d)
    f = load_field(scn)
    assert f.geographic
    fc = FieldCurrent(f, scn, seed=1)
    for x, y in ((0.0, 0.0), (400.0, -300.0), (-600.0, 550.0)):
        lat, lon = frame.to_latlon(x, y)
        u, v = fc.flow(x, y, 10.0)
        # linear in lat (the grid's axis) and in lon: interpolation exact up to rounding
        assert u == pytest.approx(100.0 * (lat - lat0), abs=1e-9)
        assert v == pytest.approx(-50.0 * (lon - lon0), abs=1e-9)
    rec = run_inproc(scn, seed=1)
    assert rec["current_field"]["geographic"] and rec["current_field"]["counts"]["samples"] > 0
    # without a frame the lat/lon field cannot be placed
    d.pop("frame")
    with pytest.raises(FieldFileError, match=r"lat/lon grid: the scenario needs \[frame\]"):
        check_field(parse_scenario(d))
