"""The world's drift integral against OceanParcels (issue 25): passive drifters through one NetCDF file.

Parcels (PyPI ``parcels``, 4.x) advects drifters with its stock ``AdvectionRK4`` kernel
(u = 0, so no vehicle velocity to put inside the stages), positions and displacements in
float64 (its default particle stores them in float32: up to 0.16 m off here), on a flat
mesh in metres; the world
integrates the same file with :func:`auvfleet.world.field.integrate_dive_drift`, the
function a dive uses. Same sub-step, same full steps. Over two simulated hours of a
time-dependent double gyre they agree to 1 mm (measured: at most 1.9e-9 m; the world at
half the sub-step is 1.2 m or more away, and a k4 stage taken at t + dt/2 instead of
t + dt, hundreds of metres). Drifters that leave the
grid in either are left out (Parcels' low-edge exit is silent), and at least 12 of 16
must stay in.
"""

from __future__ import annotations

import numpy as np
import pytest

parcels = pytest.importorskip("parcels")
xr = pytest.importorskip("xarray")

from auvfleet.oceanfields import dataset, double_gyre, write_netcdf
from auvfleet.world.field import integrate_dive_drift
from auvfleet.world.field_io import read_whole

H = 30.0  # s, the sub-step of both
HOURS = 2.0
TOL = 1e-3  # m
SPATIAL = ("x", "y", "z", "dx", "dy", "dz")  # positions and a step's displacements


def float64_particle():
    """Parcels' default particle with float64 positions and displacements (its own: float32, 0.16 m off here)."""
    return parcels.ParticleClass(variables=[
        parcels.Variable(v.name, dtype=np.float64 if v.name in SPATIAL else v.dtype, initial=v.initial,
                         to_write=v.to_write, attrs=v.attrs)
        for v in parcels.Particle.variables
    ])


def parcels_drifters(nc, x0, y0, *, dt, runtime):
    """Passive drifters through the file by Parcels' AdvectionRK4 (float64 particles, flat mesh)."""
    d = xr.open_dataset(nc).rename({"x": "lon", "y": "lat"}).expand_dims(depth=[0.0], axis=1)
    sg = parcels.convert.copernicusmarine_to_sgrid(fields={"U": d["uo"], "V": d["vo"]})
    fs = parcels.FieldSet.from_sgrid_conventions(sg, mesh="flat")
    t0 = d["time"].values[0]
    pset = parcels.ParticleSet(fs, float64_particle(), x=x0, y=y0, z=np.zeros(len(x0)),
                               t=np.full(len(x0), t0))
    pset.execute(parcels.kernels.AdvectionRK4, dt=np.timedelta64(int(dt), "s"),
                 runtime=np.timedelta64(int(runtime), "s"), verbose_progress=False)
    assert np.allclose(np.asarray(pset.t, float), runtime)
    assert np.asarray(pset.x).dtype == np.float64
    return np.asarray(pset.x, float), np.asarray(pset.y, float)


def world_drifters(nc, x0, y0, *, h, runtime):
    f = read_whole(nc)  # outside = "zero": counted, so a drifter that left can be left out
    out, left = [], []
    for x, y in zip(x0, y0):
        before = f.counts["outside"]
        out.append(integrate_dive_drift(f.velocity, x0=(x, y), t0=0.0, u=(0.0, 0.0), duration=runtime, h=h))
        left.append(f.counts["outside"] > before)
    p = np.array(out)
    return p[:, 0], p[:, 1], np.array(left)


@pytest.fixture(scope="module")
def gyre_file(tmp_path_factory):
    nc = tmp_path_factory.mktemp("parcels") / "gyre.nc"
    ds = dataset(double_gyre(), x=np.arange(-300.0, 901.0, 30.0), y=np.arange(-300.0, 301.0, 30.0),
                 times=np.arange(0.0, HOURS * 3600 + 601, 60.0), dtype=np.float64)
    write_netcdf(ds, nc)
    return nc


def test_drifters_agree_with_parcels_advection_rk4(gyre_file):
    gx, gy = np.meshgrid(np.linspace(-150.0, 750.0, 4), np.linspace(-200.0, 200.0, 4))
    x0, y0 = gx.ravel(), gy.ravel()
    runtime = HOURS * 3600
    wx, wy, left = world_drifters(gyre_file, x0, y0, h=H, runtime=runtime)
    px, py = parcels_drifters(gyre_file, x0, y0, dt=H, runtime=runtime)
    inside = ~left & (px > -300) & (px < 900) & (py > -300) & (py < 300)
    assert inside.sum() >= 12, f"only {inside.sum()} drifters stayed in the field"
    moved = np.hypot(wx - x0, wy - y0)[inside]
    assert np.median(moved) > 100.0  # they went somewhere: a test of the flow, not of standing still
    gap = np.hypot(wx - px, wy - py)[inside]
    assert gap.max() < TOL, f"world and Parcels differ by up to {gap.max():.3g} m"
    # the tolerance separates right from wrong: the world at half the sub-step is farther than 1 mm
    hx, hy, _ = world_drifters(gyre_file, x0, y0, h=H / 2, runtime=runtime)
    assert np.hypot(hx - px, hy - py)[inside].max() > TOL
