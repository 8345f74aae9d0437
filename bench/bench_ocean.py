"""Missions under current fields (docs/ocean.md): results, the cost of a stop, the world's memory with a large file.

Three parts, each printing its figures (nothing here is a pass/fail test):

``results``: thesis example 3's formation over ``--seeds`` seeds under the thesis's
i.i.d. currents (examples/example3.toml), under the double gyre
(examples/example3-gyre.toml) and under a tidal field (the same scenario with a tidal
file this script makes, the command printed), with adaptive gamma off and on: the
share of runs that lost an agent, final errors, gamma^k (eq. 4.13, k =
estimation.confidence_k) of the leader's last estimate, and the field's true speed
(max over the mission's box and time, as ``auvfleet plan`` says; and the largest mean
current of a dive, from the records).

``cost``: the cost of one stop (the record's mission_s over its stops) in process and
over Zenoh processes, example 3 under its i.i.d. current against under the gyre.

``rss``: a ~1 GB double-gyre NetCDF file written in /tmp (never in the repository; a
time step at a time, so this script never holds it either), then, in a fresh
interpreter, the world's field loaded for a mission in one corner: its peak RSS
against the same interpreter's before, and the time to open and read the box.

Run from the repository root::

    .venv/bin/python -m bench.bench_ocean results --seeds 20
    .venv/bin/python -m bench.bench_ocean cost --repeat 3
    .venv/bin/python -m bench.bench_ocean rss --gb 1.0
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
EX3 = ROOT / "examples" / "example3.toml"
GYRE = ROOT / "examples" / "example3-gyre.toml"
TIDAL_CMD = ("auvfleet currents make tidal --out {out} --extent=-300,900,-300,300 --dx 30 --duration 25200 --dt 600 "
             "--param mean_u=-0.5 --param mean_v=0.5 --param amplitude=1.2 --param heading=30 "
             "--param period=44712 --param wavelength=1500")


def load_average() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def make_tidal(out: Path) -> Path:
    cmd = [str(Path(sys.executable).with_name("auvfleet")), *TIDAL_CMD.format(out=out).split()[1:]]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return out


# ---------------------------------------------------------------- results
def _metrics(rec: dict, confidence_k: float) -> dict:
    from auvfleet.agents.disturbance_set import gamma_k

    agents = rec["agents"].values()
    finals = [a["final_error"] for a in agents if a["final_error"] is not None]
    est = rec["estimate"]
    gk = gamma_k(mu=est["mu"], sigma=est["sigma"], k=confidence_k) if est["mu"] is not None else math.nan
    dives = [math.hypot(*s["current"]) for a in agents for s in a["stops"] if s.get("current") is not None]
    last = est["history"][-1] if est["history"] else {}
    return {"lost": any(a["lost_rounds"] or a["status"] in ("lost", "dead") for a in agents),
            "missed": any(a["status"] == "missed" for a in agents), "max_final": max(finals),
            "mean_final": statistics.fmean(finals), "gamma_k": gk, "gamma_used": last.get("gamma", math.nan),
            "max_dive_current": max(dives) if dives else 0.0}


def results(seeds: int, as_json: bool) -> dict:
    from auvfleet.engine import run_inproc
    from auvfleet.protocol.scenario import load_scenario

    tmp = Path(tempfile.mkdtemp(prefix="auvfleet-ocean-"))
    tidal = make_tidal(tmp / "tidal.nc")
    cases = {"iid (thesis)": (EX3, {}), "double gyre": (GYRE, {}),
             "tidal": (GYRE, {"current.file": str(tidal), "current.launch_window": 6 * 3600.0})}
    rows = []
    for name, (path, over) in cases.items():
        for adaptive in (False, True):
            scn = load_scenario(path, overrides={**over, "estimation.adaptive": adaptive})
            field_max = None
            if scn.current.model == "field":
                from auvfleet.plan_field import field_report

                field_max = field_report(scn)["max"]
            ms = [_metrics(run_inproc(scn, seed=s), scn.estimation.confidence_k) for s in range(1, seeds + 1)]
            lost = sum(m["lost"] for m in ms)
            rows.append({
                "case": name, "adaptive": adaptive, "seeds": seeds, "runs_lost": lost, "p_lost": lost / seeds,
                "runs_missed": sum(m["missed"] for m in ms),
                "mean_max_final_error": statistics.fmean(m["max_final"] for m in ms),
                "worst_final_error": max(m["max_final"] for m in ms),
                "mean_gamma_k": statistics.fmean(m["gamma_k"] for m in ms),
                "mean_gamma_used_last": statistics.fmean(m["gamma_used"] for m in ms),
                "max_dive_current": max(m["max_dive_current"] for m in ms),
                "field_max_speed": field_max, "gamma": scn.mission.gamma,
            })
    if as_json:
        print(json.dumps(rows, indent=1))
    else:
        print(f"tidal file: {TIDAL_CMD.format(out=tidal)}")
        print(f"{'case':14s} {'adaptive':8s} {'P(lost)':>9s} {'missed':>6s} {'mean max e_f':>12s} {'worst e_f':>9s} "
              f"{'gamma^k':>8s} {'gamma last':>10s} {'max dive |w|':>12s} {'field max |w|':>13s}")
        for r in rows:
            fm = "-" if r["field_max_speed"] is None else f"{r['field_max_speed']:.3f}"
            print(f"{r['case']:14s} {str(r['adaptive']):8s} {r['runs_lost']:>3d}/{r['seeds']:<5d} {r['runs_missed']:>6d} "
                  f"{r['mean_max_final_error']:12.3f} {r['worst_final_error']:9.3f} {r['mean_gamma_k']:8.3f} "
                  f"{r['mean_gamma_used_last']:10.3f} {r['max_dive_current']:12.3f} {fm:>13s}")
        print(f"(gamma = {rows[0]['gamma']:g} m/s; {seeds} seeds each, 1..{seeds}; load {load_average()})")
    return {"rows": rows}


# ---------------------------------------------------------------- cost
def cost(repeat: int, as_json: bool) -> dict:
    from auvfleet.engine import run_inproc
    from auvfleet.launcher import LaunchOptions, launch
    from auvfleet.protocol.scenario import load_scenario

    out: dict = {}
    for name, path in (("iid (example3)", EX3), ("gyre (example3-gyre)", GYRE)):
        scn = load_scenario(path)
        inproc, zenoh = [], []
        run_inproc(scn, seed=1)  # warm: imports, the field read once (cached per process)
        for r in range(repeat):
            rec = run_inproc(scn, seed=r + 1)
            inproc.append(rec["mission_s"] / sum(len(a["stops"]) for a in rec["agents"].values()))
        for r in range(repeat):
            with tempfile.TemporaryDirectory() as d:
                rec = launch(scn, LaunchOptions(scenario_path=path, out_dir=Path(d), seed=r + 1), say=lambda s: None)
                zenoh.append(rec["mission_s"] / sum(len(a["stops"]) for a in rec["agents"].values()))
        out[name] = {"inproc_us_per_stop": [v * 1e6 for v in inproc], "zenoh_us_per_stop": [v * 1e6 for v in zenoh]}
    if as_json:
        print(json.dumps(out, indent=1))
    else:
        for name, v in out.items():
            print(f"{name:22s} in process {statistics.median(v['inproc_us_per_stop']):8.0f} us/stop "
                  f"(min {min(v['inproc_us_per_stop']):.0f}, max {max(v['inproc_us_per_stop']):.0f});  over Zenoh "
                  f"{statistics.median(v['zenoh_us_per_stop']):8.0f} us/stop (min {min(v['zenoh_us_per_stop']):.0f}, "
                  f"max {max(v['zenoh_us_per_stop']):.0f})")
        print(f"({repeat} runs each, median; load {load_average()})")
    return out


# ---------------------------------------------------------------- rss
def write_large(path: Path, gb: float) -> dict:
    """A double gyre on a (nt, 1000, 1000) float32 grid, one time step at a time, ~gb GB."""
    import netCDF4

    from auvfleet.oceanfields import double_gyre

    nx = ny = 1000
    nt = max(2, int(round(gb * 1e9 / (2 * 4 * nx * ny))))
    dx = 10.0
    x = -2000.0 + dx * np.arange(nx)
    y = -5000.0 + dx * np.arange(ny)
    flow = double_gyre(x0=-2000.0, y0=-5000.0, L=5000.0, U=1.5, period=3600.0)
    xx, yy = np.meshgrid(x, y)
    with netCDF4.Dataset(path, "w") as nc:
        nc.createDimension("time", nt)
        nc.createDimension("y", ny)
        nc.createDimension("x", nx)
        t = nc.createVariable("time", "f8", ("time",))
        t.units, t.standard_name, t.axis = "seconds since 2026-01-01 00:00:00", "time", "T"
        for name, vals, axis in (("x", x, "X"), ("y", y, "Y")):
            v = nc.createVariable(name, "f8", (name,))
            v.units, v.axis, v.standard_name = "m", axis, f"projection_{name}_coordinate"
            v[:] = vals
        comps = []
        for name, std in (("uo", "eastward_sea_water_velocity"), ("vo", "northward_sea_water_velocity")):
            v = nc.createVariable(name, "f4", ("time", "y", "x"), chunksizes=(1, 250, 250))
            v.units, v.standard_name = "m s-1", std
            comps.append(v)
        for k in range(nt):
            t[k] = 60.0 * k
            u, v = flow(xx, yy, np.full(xx.shape, 60.0 * k))
            comps[0][k] = u.astype(np.float32)
            comps[1][k] = v.astype(np.float32)
    return {"path": str(path), "bytes": path.stat().st_size, "nt": nt, "nx": nx, "ny": ny}


_PROBE = r"""
import json, resource, sys, time
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.field_io import load_field
import xarray, netCDF4, dask.array  # what a world with a field imports anyway
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
scn = load_scenario(sys.argv[1], overrides={"current.file": sys.argv[2], "current.launch_window": 0.0})
t0 = time.perf_counter()
if sys.argv[3] == "whole":  # the contrast: one component read whole, as an eager reader would
    a = xarray.open_dataset(sys.argv[2])["uo"].values
    grid = list(a.shape)
else:
    f = load_field(scn)
    grid = [len(f.x), len(f.y), 1 if f.steady else len(f.t)]
dt = time.perf_counter() - t0
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"rss_before_mb": before / 1024, "rss_after_mb": after / 1024, "load_s": dt, "grid": grid}))
"""


def rss(gb: float, as_json: bool, keep: bool) -> dict:
    path = Path(tempfile.gettempdir()) / f"auvfleet-large-{os.getpid()}.nc"
    try:
        t0 = time.perf_counter()
        info = write_large(path, gb)
        info["write_s"] = time.perf_counter() - t0
        for mode in ("field", "whole"):
            probe = subprocess.run([sys.executable, "-c", _PROBE, str(GYRE), str(path), mode], check=True,
                                   capture_output=True, text=True, cwd=ROOT)
            got = json.loads(probe.stdout.strip().splitlines()[-1])
            info.update(got if mode == "field" else {f"whole_{k}": v for k, v in got.items()})
    finally:
        if not keep:
            path.unlink(missing_ok=True)
    if as_json:
        print(json.dumps(info, indent=1))
    else:
        print(f"file {info['bytes'] / 1e9:.2f} GB ({info['nt']} x {info['ny']} x {info['nx']} float32 x 2), written in "
              f"{info['write_s']:.0f} s")
        print(f"world's field for example3-gyre's box and time: grid {info['grid']} read in {info['load_s']:.2f} s; "
              f"peak RSS {info['rss_before_mb']:.0f} MB before, {info['rss_after_mb']:.0f} MB after "
              f"(+{info['rss_after_mb'] - info['rss_before_mb']:.0f} MB); load {load_average()}")
        print(f"contrast, one component read whole with xarray: {info['whole_load_s']:.2f} s, peak RSS "
              f"+{info['whole_rss_after_mb'] - info['whole_rss_before_mb']:.0f} MB")
    return info


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="part", required=True)
    r = sub.add_parser("results")
    r.add_argument("--seeds", type=int, default=20)
    c = sub.add_parser("cost")
    c.add_argument("--repeat", type=int, default=3)
    m = sub.add_parser("rss")
    m.add_argument("--gb", type=float, default=1.0)
    m.add_argument("--keep", action="store_true", help="leave the file in /tmp")
    for p in (r, c, m):
        p.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.part == "results":
        results(a.seeds, a.json)
    elif a.part == "cost":
        cost(a.repeat, a.json)
    else:
        rss(a.gb, a.json, a.keep)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
