"""What the secure profile costs: plain tcp, ``--secure tls`` and ``--secure usrpwd`` side by side.

Each repeat runs, back to back for the three profiles (so that they share the
machine's state), in the order plain, tls, usrpwd:

1. the Zenoh round-trip floor of the profile (:func:`bench.bench_transport.main`, 64 B,
   the run's topology: ping is the router as the world is; with a profile, the
   credentials and access-control list of a fleet, ping ``world``, pong ``agent-1``);
2. ``auvfleet run SCENARIO --no-plots [--secure tls|usrpwd]`` through the console
   script (bench.bench_run): the mission's cost per stop (``mission_s`` / stop
   records), the world's CPU per stop (``world_cpu_s`` / stop records: with the
   world as the router, its TLS and access control included; less sensitive to a
   loaded machine than wall time), its start-up (``startup_s``) and, secure, how
   long making the run's credentials took (``security.credentials_s``, part of the
   start-up).

Medians over repeats are printed, and each profile's per-stop cost over plain tcp's
(formed within a repeat). Target (issue 13): the secure profile costs at most 20 %
more per stop than plain tcp on example 3.

Run from the repository root::

    .venv/bin/python -m bench.bench_secure                 # 5 repeats of examples/example3.toml
    .venv/bin/python -m bench.bench_secure --repeat 9 --router launcher
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

from bench import bench_transport
from bench.bench_run import BenchRunError, _cli_run, load_average

__all__ = ["PROFILES", "main", "measure"]

ROOT = Path(__file__).resolve().parents[1]
PROFILES = ("plain", "tls", "usrpwd")
STOP_TARGET = 1.20  # secure per stop at most 20 % above plain tcp


def measure(scenario: Path, *, out_dir: Path, profile: str, round_trips: int, router: str) -> dict[str, float]:
    """One profile in one repeat: the floor, then the run."""
    security = None if profile == "plain" else profile
    floor = bench_transport.main(round_trips=round_trips, warmup=100, size=64, security=security,
                                 router="ping" if router == "world" else "separate")
    fig = _cli_run(scenario, out_dir, router, extra=["--secure", security] if security else [])
    fig["floor_us"] = floor["median_us"]
    fig["floor_p99_us"] = floor["p99_us"]
    fig["stop_us"] = fig["mission_s"] / fig["stops"] * 1e6
    fig["world_cpu_stop_us"] = fig["world_cpu_s"] / fig["stops"] * 1e6  # less sensitive to the load than wall time
    return fig


ROWS = (
    ("floor_us", "round-trip floor, median", "us"),
    ("floor_p99_us", "round-trip floor, p99", "us"),
    ("stop_us", "per stop (mission_s / stops)", "us"),
    ("stop_over_plain", "per stop / plain tcp's", "x"),
    ("world_cpu_stop_us", "world CPU per stop", "us"),
    ("cpu_over_plain", "world CPU per stop / plain's", "x"),
    ("startup_s", "start-up (record startup_s)", "s"),
    ("credentials_s", "  of it: credentials made", "s"),
    ("e2e_s", "end to end (auvfleet run)", "s"),
)


def _fmt(value: float, unit: str) -> str:
    return f"{value:9.3f}" if unit == "s" else f"{value:9.2f}" if unit == "x" else f"{value:9.0f}"


def main(*, scenario: Path, repeat: int, round_trips: int, router: str, as_json: bool, strict: bool) -> int:
    if repeat < 1:
        raise ValueError(f"--repeat must be at least 1, got {repeat}")
    scenario = scenario.resolve()
    load_before = load_average()
    tmp = Path(tempfile.mkdtemp(prefix="bench_secure_"))  # kept when a run fails: its logs are there
    repeats: list[dict[str, dict[str, float]]] = []
    for r in range(repeat):
        figs = {p: measure(scenario, out_dir=tmp / f"r{r}-{p}", profile=p, round_trips=round_trips, router=router)
                for p in PROFILES}
        for p in PROFILES:
            figs[p]["stop_over_plain"] = figs[p]["stop_us"] / figs["plain"]["stop_us"]
            figs[p]["cpu_over_plain"] = figs[p]["world_cpu_stop_us"] / figs["plain"]["world_cpu_stop_us"]
        repeats.append(figs)
    shutil.rmtree(tmp, ignore_errors=True)
    med = {p: {k: statistics.median(f[p][k] for f in repeats) for k in repeats[0][p]} for p in PROFILES}
    ok = {p: med[p]["stop_over_plain"] <= STOP_TARGET for p in PROFILES[1:]}
    if as_json:
        print(json.dumps({"scenario": str(scenario), "repeat": repeat, "router": router, "load": load_before,
                          "cpus": os.cpu_count(), "median": med, "repeats": repeats,
                          "targets": {f"{p}_within_20pct_of_plain": v for p, v in ok.items()}}))
    else:
        print(f"{scenario}: {repeat} repeats, {int(med['plain']['stops'])} stop records per run, router in the "
              f"{router}, {os.cpu_count()} CPUs, load average {load_before} (after: {load_average()})")
        print(f"  {'medians':34s}" + "".join(f"{p:>10s}" for p in PROFILES))
        for key, label, unit in ROWS:
            print(f"  {label:30s} {unit:>3s}" + "".join(f" {_fmt(med[p][key], unit)}" for p in PROFILES))
        for p, holds in ok.items():
            print(f"target: {p} per stop at most {STOP_TARGET:.2f}x plain tcp's: {med[p]['stop_over_plain']:.2f}x -> "
                  f"{'holds' if holds else 'MISSED'}")
    return 1 if strict and not all(ok.values()) else 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="repeats; medians are printed")
    ap.add_argument("--scenario", type=Path, default=ROOT / "examples" / "example3.toml")
    ap.add_argument("-n", "--round-trips", type=int, default=1000, help="timed round trips for each floor")
    ap.add_argument("--router", choices=["world", "launcher"], default="world", help="auvfleet run --router")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--strict", action="store_true", help="exit 1 when the target is missed")
    args = ap.parse_args()
    try:
        sys.exit(main(scenario=args.scenario, repeat=args.repeat, round_trips=args.round_trips, router=args.router,
                      as_json=args.json, strict=args.strict))
    except BenchRunError as exc:
        sys.exit(f"bench_secure: {exc}")
