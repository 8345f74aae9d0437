"""Current fields from NetCDF (issue 25, section 1): reading, interpolation, the drift integral, the policy."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("xarray")
pytest.importorskip("netCDF4")

from auvfleet.engine import run_inproc
from auvfleet.oceanfields import dataset, shear, write_netcdf
from auvfleet.protocol.scenario import ScenarioError, load_scenario, parse_scenario
from auvfleet.world.field import CurrentField, FieldOutsideError, integrate_dive_drift, rk4_path, substeps
from auvfleet.world.field_io import FieldFileError, check_field, load_field

from .conftest import EXAMPLES

X = np.arange(-400.0, 1001.0, 50.0)
Y = np.arange(-400.0, 401.0, 50.0)


def uniform(u, v):
    def flow(x, y, t):
        return u + 0.0 * x, v + 0.0 * y

    return flow


def make(path, flow, *, times=np.arange(0.0, 1201.0, 60.0), units="m s-1", names=("uo", "vo"), dtype=np.float64,
         **kw):
    ds = dataset(flow, x=X, y=Y, times=times, units=units, names=names, dtype=dtype, **kw)
    write_netcdf(ds, path)
    return path


def field_scenario(path, base="example3.toml", **overrides):
    o = {"current.model": "field", "current.file": str(path), "current.mean": [0.0, 0.0],
         "current.cov": [[0.0, 0.0], [0.0, 0.0]]}
    o.update(overrides)
    return load_scenario(EXAMPLES / base, overrides=o)


# ---------------------------------------------------------------- the drift integral
def test_substeps_are_full_steps_then_the_remainder():
    assert substeps(35.0, 10.0) == [10.0, 10.0, 10.0, 5.0]
    assert substeps(30.0, 10.0) == [10.0, 10.0, 10.0]
    assert substeps(4.0, 10.0) == [4.0]
    assert math.isclose(sum(substeps(0.3, 0.1)), 0.3)  # 0.3 / 0.1 = 2.9999...: no sliver of 1e-17 s


def test_a_constant_field_gives_exactly_the_constant_models_drifts(tmp_path):
    """Every stop of example 3 under a uniform field file equals the constant model's, to rounding (1e-9 m)."""
    nc = make(tmp_path / "uniform.nc", uniform(-1.0, 1.0))
    const = load_scenario(EXAMPLES / "example3.toml",
                          overrides={"current.model": "constant", "current.cov": [[0.0, 0.0], [0.0, 0.0]]})
    fld = field_scenario(nc)
    a, b = run_inproc(const, seed=2), run_inproc(fld, seed=2)
    assert b["current_field"]["counts"]["samples"] > 0 and b["current_field"]["counts"]["outside"] == 0
    n = 0
    for aid in a["agents"]:
        sa, sb = a["agents"][aid]["stops"], b["agents"][aid]["stops"]
        assert [s["k"] for s in sa] == [s["k"] for s in sb]
        for p, q in zip(sa, sb):
            assert np.allclose(p["x"], q["x"], rtol=0, atol=1e-9), (aid, p["k"], p["x"], q["x"])
            if p.get("current") is not None:
                assert np.allclose(p["current"], q["current"], rtol=0, atol=1e-9)
            n += 1
    assert n > 50


def test_a_linear_shear_field_gives_the_closed_form_drifter_path(tmp_path):
    """u = u0 + s y, v = v0 from a NetCDF file: a passive drifter's path over 3 hours is the closed form.

    x(t) = x + (u0 + s y) t + s v0 t^2 / 2, y(t) = y + v0 t: bilinear interpolation is
    exact on a linear field and RK4 on a quadratic path, so only rounding is left.
    """
    u0, s, v0 = 0.02, 2e-4, 0.01
    xs = np.arange(-2000.0, 2001.0, 100.0)
    ys = np.arange(-2000.0, 2001.0, 100.0)
    ds = dataset(shear(u0=u0, s=s, v0=v0), x=xs, y=ys, times=None, dtype=np.float64)
    nc = tmp_path / "shear.nc"
    write_netcdf(ds, nc)
    scn = field_scenario(nc, **{"current.margin": 1500.0})  # the box read: the mission's plus 1.5 km
    f = load_field(scn)
    assert f.steady
    for x0, y0 in ((0.0, 0.0), (-300.0, 250.0), (120.0, -700.0)):
        for T in (600.0, 3 * 3600.0 + 7.0):  # the remainder step too
            x1, y1 = integrate_dive_drift(lambda x, y, t: f.velocity(x, y, t), x0=(x0, y0), t0=0.0, u=(0.0, 0.0),
                                          duration=T, h=10.0)
            assert abs(x1 - (x0 + (u0 + s * y0) * T + s * v0 * T * T / 2)) < 1e-9
            assert abs(y1 - (y0 + v0 * T)) < 1e-9
    # and a vehicle's own u is inside the RK4 stages: (u + w) integrated, not u dt added to a drift
    x1, y1 = integrate_dive_drift(lambda x, y, t: f.velocity(x, y, t), x0=(0.0, 0.0), t0=0.0, u=(0.0, 1.0),
                                  duration=600.0, h=10.0)
    vy = v0 + 1.0
    assert abs(x1 - (u0 * 600.0 + s * vy * 600.0**2 / 2)) < 1e-9 and abs(y1 - vy * 600.0) < 1e-9


def test_rk4_is_fourth_order_on_a_rotation():
    """dx/dt = (-y, x)/T: a circle; halving h divides the error by about 16."""
    rhs = lambda x, y, t: (-y / 100.0, x / 100.0)  # noqa: E731
    errs = []
    for h in (20.0, 10.0):
        x, y = rk4_path(rhs, 1000.0, 0.0, 0.0, 600.0, h)
        errs.append(math.hypot(x - 1000.0 * math.cos(6.0), y - 1000.0 * math.sin(6.0)))
    assert 13 < errs[0] / errs[1] < 19


# ---------------------------------------------------------------- reading files
def test_interpolation_is_linear_in_space_and_time(tmp_path):
    def flow(x, y, t):
        return 1e-3 * x + 2e-3 * y + 1e-4 * t, -0.5 + 0.0 * x

    nc = make(tmp_path / "lin.nc", flow)
    f = load_field(field_scenario(nc))
    for px, py, t in ((13.0, -27.5, 33.0), (401.3, 99.9, 95.5)):
        a, b = f.velocity(px, py, t)
        assert math.isclose(a, 1e-3 * px + 2e-3 * py + 1e-4 * t, rel_tol=1e-12)
        assert b == pytest.approx(-0.5)


def test_components_are_found_by_standard_name_or_common_names_and_cm_s_converted(tmp_path):
    ref = load_field(field_scenario(make(tmp_path / "a.nc", uniform(0.3, -0.2))))
    hycom = load_field(field_scenario(make(tmp_path / "b.nc", uniform(0.3, -0.2), names=("water_u", "water_v"),
                                           units="cm/s")))
    assert hycom.velocity(0.0, 0.0, 10.0) == pytest.approx(ref.velocity(0.0, 0.0, 10.0), abs=1e-12)
    assert hycom.velocity(0.0, 0.0, 10.0) == pytest.approx((0.3, -0.2))
    # named in the scenario, without standard_name
    import xarray as xr

    ds = xr.open_dataset(tmp_path / "a.nc").load()
    ds = ds.rename({"uo": "east", "vo": "north"})
    for n in ("east", "north"):
        del ds[n].attrs["standard_name"]
    ds.to_netcdf(tmp_path / "c.nc")
    with pytest.raises(FieldFileError, match="no eastward current velocity"):
        load_field(field_scenario(tmp_path / "c.nc"))
    named = load_field(field_scenario(tmp_path / "c.nc", **{"current.variables": ["east", "north"]}))
    assert named.velocity(0.0, 0.0, 10.0) == pytest.approx((0.3, -0.2))


@pytest.mark.parametrize("units", ["knots", "m"])
def test_other_units_are_refused_naming_the_variable(tmp_path, units):
    nc = make(tmp_path / "k.nc", uniform(0.3, 0.0), units=units)
    with pytest.raises(FieldFileError) as exc:
        load_field(field_scenario(nc))
    assert str(nc) in str(exc.value) and "'uo'" in str(exc.value) and units in str(exc.value)


def test_a_zero_byte_file_is_refused_naming_it(tmp_path):
    nc = tmp_path / "empty.nc"
    nc.write_bytes(b"")
    with pytest.raises(FieldFileError, match="empty"):
        check_field(field_scenario(nc))
    (tmp_path / "junk.nc").write_bytes(b"not netcdf at all")
    with pytest.raises(FieldFileError, match="cannot read"):
        check_field(field_scenario(tmp_path / "junk.nc"))


def test_a_time_axis_not_covering_the_mission_is_refused(tmp_path):
    nc = make(tmp_path / "short.nc", uniform(0.3, 0.0), times=np.arange(0.0, 61.0, 30.0))  # 1 min, mission 100 s
    with pytest.raises(FieldFileError, match="time 'time' spans"):
        check_field(field_scenario(nc))
    nc2 = make(tmp_path / "long.nc", uniform(0.3, 0.0))
    check_field(field_scenario(nc2))
    with pytest.raises(FieldFileError, match="the mission needs 2026-01-02"):
        check_field(field_scenario(nc2, **{"mission.start_time": "2026-01-02T00:00:00"}))


def test_a_box_the_file_does_not_cover_is_refused_and_zero_clamp_fly(tmp_path):
    nc = make(tmp_path / "u.nc", uniform(0.3, 0.0))
    far = {"mission.target": [5000.0, 0.0], "mission.u_max": 80.0}
    with pytest.raises(FieldFileError, match="coordinate 'x' spans"):
        check_field(field_scenario(nc, **far))
    rec = run_inproc(field_scenario(nc, **far, **{"current.outside": "zero"}), seed=1)
    counts = rec["current_field"]["counts"]
    assert counts["outside"] > 0 and counts["outside"] < counts["samples"]


def test_nan_in_the_box_is_refused_under_refuse_and_counted_under_zero(tmp_path):
    def holey(x, y, t):
        u = 0.3 + 0.0 * x
        u = np.where((np.abs(x - 200.0) < 30) & (np.abs(y) < 30), np.nan, u)
        return u, 0.0 * y

    nc = make(tmp_path / "h.nc", holey)
    with pytest.raises(FieldFileError, match=r"variable 'uo': \d+ missing value"):
        check_field(field_scenario(nc))
    f = load_field(field_scenario(nc, **{"current.outside": "zero"}))
    assert f.velocity(200.0, 0.0, 10.0) == (0.0, 0.0)
    assert f.counts["missing"] == 1


def test_outside_policies_at_a_sample():
    f = CurrentField(x=[0.0, 10.0], y=[0.0, 10.0], u=np.array([[1.0, 2.0], [1.0, 2.0]]), v=np.zeros((2, 2)),
                     outside="clamp")
    assert f.velocity(50.0, 5.0) == (2.0, 0.0)
    assert f.velocity(-5.0, 5.0) == (1.0, 0.0)
    f.outside = "zero"
    assert f.velocity(50.0, 5.0) == (0.0, 0.0)
    f.outside = "refuse"
    with pytest.raises(FieldOutsideError, match="outside the field"):
        f.velocity(5.0, -0.1)
    assert f.counts == {"samples": 4, "outside": 4, "missing": 0}


def test_depth_range_averages_the_layers_weighted_by_thickness(tmp_path):
    import xarray as xr

    z = np.array([0.0, 10.0, 30.0, 100.0])  # layers [0,5], [5,20], [20,65], [65,100]
    speeds = np.array([1.0, 2.0, 3.0, 4.0])
    u = np.broadcast_to(speeds[None, :, None, None], (3, 4, len(Y), len(X))).copy()
    ds = xr.Dataset(
        {"uo": (("time", "depth", "y", "x"), u, {"standard_name": "eastward_sea_water_velocity", "units": "m/s"}),
         "vo": (("time", "depth", "y", "x"), np.zeros_like(u), {"standard_name": "northward_sea_water_velocity",
                                                                 "units": "m/s"})},
        coords={"time": ("time", np.array(["2026-01-01T00:00", "2026-01-01T00:10", "2026-01-01T00:20"],
                                          dtype="datetime64[ns]")),
                "depth": ("depth", z, {"standard_name": "depth", "units": "m", "positive": "down"}),
                "y": ("y", Y, {"axis": "Y", "units": "m"}), "x": ("x", X, {"axis": "X", "units": "m"})},
    )
    nc = tmp_path / "z.nc"
    ds.to_netcdf(nc)
    with pytest.raises(FieldFileError, match="4 depth levels"):
        load_field(field_scenario(nc))
    f = load_field(field_scenario(nc, **{"current.depth_range": [0.0, 50.0]}))
    # [0,5] x 1, [5,20] x 2, [20,50] x 3: (5 + 30 + 90) / 50
    assert f.velocity(0.0, 0.0, 30.0)[0] == pytest.approx((5 * 1 + 15 * 2 + 30 * 3) / 50.0)


def test_field_keys_without_the_field_model_are_refused():
    base = load_scenario(EXAMPLES / "example3.toml").model_dump(exclude_defaults=True)
    base["current"]["file"] = "x.nc"
    with pytest.raises(ScenarioError, match="only with model = 'field'"):
        parse_scenario(base)
    base["current"] = {"model": "field"}
    with pytest.raises(ScenarioError, match="needs file"):
        parse_scenario(base)


def test_the_file_is_relative_to_the_scenario_file(tmp_path):
    make(tmp_path / "f.nc", uniform(0.1, 0.0))
    text = (EXAMPLES / "example3.toml").read_text().replace(
        'model = "normal-per-dive"\nmean = [-1.0, 1.0]\ncov = [[0.25, 0.0], [0.0, 0.25]]',
        'model = "field"\nfile = "f.nc"')
    assert 'file = "f.nc"' in text
    (tmp_path / "s.toml").write_text(text)
    scn = load_scenario(tmp_path / "s.toml")
    assert scn.current.file == str((tmp_path / "f.nc").resolve())


def test_a_zarr_store_is_read_as_a_netcdf_file_is(tmp_path):
    pytest.importorskip("zarr")
    import xarray as xr

    nc = make(tmp_path / "a.nc", uniform(0.3, -0.2))
    ds = xr.open_dataset(nc).load()
    ds.to_zarr(tmp_path / "a.zarr")
    a = load_field(field_scenario(nc))
    b = load_field(field_scenario(tmp_path / "a.zarr"))
    assert b.velocity(10.0, 20.0, 30.0) == a.velocity(10.0, 20.0, 30.0) == pytest.approx((0.3, -0.2))


def test_without_the_ocean_extra_a_field_is_one_clear_error(tmp_path, monkeypatch):
    import sys

    nc = make(tmp_path / "a.nc", uniform(0.1, 0.0))
    monkeypatch.setitem(sys.modules, "xarray", None)  # import xarray now fails
    with pytest.raises(FieldFileError, match=r"needs xarray and netCDF4: pip install 'auvfleet\[ocean\]'"):
        check_field(field_scenario(nc, **{"current.margin": 1.0}))  # (not the cached read)
