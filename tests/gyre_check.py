"""examples/gyre.nc read independently of the world: xarray's own linear interpolation (tests' reference)."""

from __future__ import annotations

import numpy as np

from .conftest import EXAMPLES


def gyre_at(record, x, y, t):
    """omega of examples/gyre.nc at (x, y) and world time t, by xarray's own linear interpolation (not the world's)."""
    import xarray as xr

    cf = record["current_field"]
    s = cf["start_s"] + cf["launch_s"] + (t - record["mission"]["t0"])
    when = np.datetime64(cf["epoch"]) + np.timedelta64(round(s * 1e9), "ns")
    with xr.open_dataset(EXAMPLES / "gyre.nc") as ds:
        at = ds[["uo", "vo"]].astype("float64").interp(x=x, y=y, time=when)
        return float(at["uo"]), float(at["vo"])
