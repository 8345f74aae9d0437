"""Current fields as a user runs them (issue 25): currents make/show, plan against gamma, bad files refused."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("xarray")

from typer.testing import CliRunner

from auvfleet.cli import app

from .conftest import EXAMPLES

runner = CliRunner()


def scenario_with(tmp_path, nc_name, *, extra="", gamma=2.5):
    text = (EXAMPLES / "example3-gyre.toml").read_text().replace('file = "gyre.nc"', f'file = "{nc_name}"')
    text = text.replace("gamma = 2.5", f"gamma = {gamma}") + extra
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_make_writes_cf_netcdf_and_show_describes_it(tmp_path):
    import xarray as xr

    nc = tmp_path / "eddy.nc"
    res = runner.invoke(app, ["currents", "make", "eddy", "--out", str(nc), "--extent=-500,500,-400,400", "--dx", "50",
                              "--duration", "600", "--param", "U=0.8", "--param", "R=150"])
    assert res.exit_code == 0, res.output
    ds = xr.open_dataset(nc)
    assert ds["uo"].attrs["standard_name"] == "eastward_sea_water_velocity" and ds["uo"].attrs["units"] == "m s-1"
    assert ds["x"].attrs["axis"] == "X" and ds["y"].attrs["units"] == "m" and ds["time"].attrs["axis"] == "T"
    assert str(ds["time"].values[0]).startswith("2026-01-01T00:00")
    speed = np.hypot(ds["uo"].values, ds["vo"].values)
    assert abs(speed.max() - 0.8) < 0.02  # the eddy's peak speed on r = R, sampled every 50 m
    res = runner.invoke(app, ["currents", "show", str(nc), "--png", str(tmp_path / "q.png")])
    assert res.exit_code == 0, res.output
    assert "x -500 .. 500 m (21 points)" in res.stdout and "11 steps of 60 s" in res.stdout
    assert f"max {speed.max():.4g}" in res.stdout
    assert (tmp_path / "q.png").stat().st_size > 10_000


def test_make_refuses_an_unknown_field_or_parameter(tmp_path):
    res = runner.invoke(app, ["currents", "make", "vortex", "--out", str(tmp_path / "a.nc")])
    assert res.exit_code == 2 and "unknown field 'vortex'" in res.output
    res = runner.invoke(app, ["currents", "make", "eddy", "--out", str(tmp_path / "a.nc"), "--param", "Q=1"])
    assert res.exit_code == 2 and "eddy takes" in res.output


def test_plan_reports_the_fields_speeds_against_gamma(tmp_path):
    res = runner.invoke(app, ["plan", str(EXAMPLES / "example3-gyre.toml"), "--json"])
    assert res.exit_code == 0, res.output
    f = json.loads(res.stdout)["field"]
    assert 1.4 < f["max"] < 2.5 and f["p95"] <= f["max"] and f["holds"] is True and f["missing"] == 0
    (tmp_path / "gyre.nc").write_bytes((EXAMPLES / "gyre.nc").read_bytes())
    low = scenario_with(tmp_path, "gyre.nc", gamma=1.0)
    res = runner.invoke(app, ["plan", str(low)])
    assert res.exit_code == 0, res.output
    assert "|w| <= gamma does NOT hold" in res.stdout
    assert "the thesis's guarantee does not hold" in res.stdout


@pytest.mark.parametrize("case", ["units", "missing", "time", "nan", "empty"])
def test_bad_files_are_one_clear_error_exit_2_before_any_process(tmp_path, case):
    import xarray as xr

    ds = xr.open_dataset(EXAMPLES / "gyre.nc").load()
    var = "uo"
    if case == "units":
        ds["uo"].attrs["units"] = "knots"
        ds.to_netcdf(tmp_path / "bad.nc")
        want = "is in 'knots'"
    elif case == "missing":
        ds = ds.drop_vars("vo")
        ds.to_netcdf(tmp_path / "bad.nc")
        var, want = "northward", "no northward current velocity"
    elif case == "time":
        ds.isel(time=slice(0, 2)).to_netcdf(tmp_path / "bad.nc")
        want = "the mission needs"
    elif case == "nan":
        u = ds["uo"].values.copy()
        u[:, 10, 12] = np.nan
        ds["uo"].values = u
        ds.to_netcdf(tmp_path / "bad.nc")
        want = "missing value(s)"
    else:
        (tmp_path / "bad.nc").write_bytes(b"")
        var, want = "", "empty (0 bytes)"
    scn = scenario_with(tmp_path, "bad.nc")
    for cmd in (["plan", str(scn)], ["run", str(scn), "--out", str(tmp_path / "run")]):
        res = runner.invoke(app, cmd)
        assert res.exit_code == 2, res.output
        text = " ".join(res.output.split())  # (rich wraps long lines)
        assert text.startswith("error:") and "Traceback" not in res.output
        assert str(tmp_path / "bad.nc") in text and want in text and var in text
        assert not (tmp_path / "run").exists()  # refused before a run directory, let alone a process
    res = runner.invoke(app, ["sweep", str(scn), "--seeds", "2", "--workers", "1", "--out", str(tmp_path / "sw")])
    text = " ".join(res.output.split())
    assert res.exit_code == 2 and "grid point 1/1" in text and want in text, res.output
    assert not (tmp_path / "sw" / "sweep.csv").exists()
