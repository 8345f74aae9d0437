"""The scenario's own current field on the viewers' grid (auvfleet/current_grid.py, auvfleet/view/current.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import load_scenario
from auvfleet.view.source import JournalLines

from .conftest import EXAMPLES

pytest.importorskip("xarray")


@pytest.fixture(scope="module")
def gyre_run():
    journal: list[dict] = []
    rec = run_inproc(load_scenario(EXAMPLES / "example3-gyre.toml"), journal=journal)
    return rec, journal


def test_the_grid_is_the_world_s_field_at_the_run_s_launch(gyre_run):
    """Sampled at the run's launch (the header's seed): what the world integrated, node by node, in time."""
    import xarray as xr

    from auvfleet.current_grid import grid_for_header

    rec, journal = gyre_run
    grid = grid_for_header(journal[0])
    cf = rec["current_field"]
    assert cf["launch_s"] > 0  # (a seed that moves the launch: a grid ignoring it would be another time)
    g = grid.at(None)
    assert g["t"] == (rec["mission"]["t0"] + rec["mission"]["t_target"]) / 2
    assert len(g["x"]) == 24 and len(g["y"]) >= 6
    with xr.open_dataset(EXAMPLES / "gyre.nc") as ds:
        for t in (g["t"], 3.0):
            s = cf["start_s"] + cf["launch_s"] + t - rec["mission"]["t0"]
            when = np.datetime64(cf["epoch"]) + np.timedelta64(round(s * 1e9), "ns")
            want = ds[["uo", "vo"]].astype("float64").interp(x=xr.DataArray(g["x"], dims="x"),
                                                             y=xr.DataArray(g["y"], dims="y"), time=when)
            got = grid.at(t)
            assert np.allclose(got["u"], want["uo"].transpose("y", "x").values, atol=1e-5)
            assert np.allclose(got["v"], want["vo"].transpose("y", "x").values, atol=1e-5)
    assert grid.at(3.0)["u"] != grid.at(60.0)["u"]


def test_no_grid_without_a_field_and_a_clear_error_without_its_file(gyre_run, tmp_path):
    from auvfleet.current_grid import grid_for_header

    _, journal = gyre_run
    plain = json.loads(json.dumps(journal[0]))
    plain["scenario"]["current"] = {"model": "normal-per-dive"}
    assert grid_for_header(plain) is None
    gone = json.loads(json.dumps(journal[0]))
    gone["scenario"]["current"]["file"] = str(tmp_path / "elsewhere.nc")
    with pytest.raises(ValueError, match="elsewhere.nc"):
        grid_for_header(gone)


def test_the_page_s_field_waits_for_the_header_then_follows_time(gyre_run):
    """Live: nothing until the header is in, then the scenario's field at the time asked; a --field grid as given."""
    from auvfleet.view.current import PageField

    _, journal = gyre_run
    lines = JournalLines(mode="live")
    pf = PageField(lines)
    assert pf.grid(10.0) is None
    lines.merge(0, [json.dumps(e) for e in journal])
    a, b = pf.grid(10.0), pf.grid(70.0)
    assert (a["t"], b["t"]) == (10.0, 70.0) and a["u"] != b["u"]
    given = {"x": [0, 1], "y": [0, 1], "u": [[0, 0], [0, 0]], "v": [[0, 0], [0, 0]]}
    assert PageField(lines, given).grid(10.0) is given
    with pytest.raises(ValueError):
        pf.grid(float("nan"))
