"""The relay's cost with a fading radio against the disc: per frame, and per mission, in one run.

Per frame: ``Relay.transmit`` of a broadcast frame from the leader of thesis example 3's
formation (5 agents, 90 m) and of a 100-agent grid (10 x 10, 40 m apart, 90 m), for
the disc, the disc with independent loss (``radio.loss = 0.05``: a keyed generator per
(frame, receiver)), the logistic and the log-distance radio (one keyed generator per
frame), both with the reach cache hot (many frames of one geometry, as at a stop) and
cold (a new geometry for every frame, the worst case). Per mission: ``run_inproc`` of
example 3 (h1; broadcast and tree-mst) with each radio, the wall time of a whole
mission. Every figure is the median of ``--repeat`` back-to-back repeats (min and max
beside it); read them with the load printed at the top.

Run from the repository root::

    .venv/bin/python -m bench.bench_relay [--repeat 5] [--frames 3000] [--missions 20] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import Radio, load_scenario
from auvfleet.world.relay import Geometry, Relay

__all__ = ["main", "RADIOS"]

ROOT = Path(__file__).resolve().parents[1]

#: the radios compared (scenario [radio] fields, range 90 m each)
RADIOS: dict[str, dict] = {
    "disc": {},
    "disc+loss": {"loss": 0.05},
    "logistic": {"model": "logistic", "d50": 80.0, "width": 5.0},
    "log-distance": {"model": "log-distance", "tx_power_dbm": 20.0, "pl0_db": 40.0, "exponent": 3.0,
                     "shadowing_db": 6.0, "sensitivity_dbm": -80.0},
}


def _formations() -> dict[str, dict[int, np.ndarray]]:
    ex3 = {1: (0, 0), 2: (-50, 50), 3: (-50, -50), 4: (-100, 100), 5: (-100, -100)}
    grid = {1 + r * 10 + c: (40.0 * c, 40.0 * r) for r in range(10) for c in range(10)}
    return {"5 agents": {i: np.asarray(x, dtype=float) for i, x in ex3.items()},
            "100 agents": {i: np.asarray(x, dtype=float) for i, x in grid.items()}}


def _per_frame_us(radio: Radio, positions: dict[int, np.ndarray], frames: int, *, cold: bool) -> float:
    ids = sorted(positions)
    everyone = set(ids)
    relay = Relay(radio, seed=1)
    if cold:
        geometries = [Geometry.build(ids, positions, everyone, everyone) for _ in range(frames)]
    else:
        geometries = [Geometry.build(ids, positions, everyone, everyone)] * frames
    src = ids[0]
    t0 = time.perf_counter()
    for g in geometries:
        relay.transmit(t=0.0, src=src, dst=None, data=b"x" * 60, geometry=g)
    return (time.perf_counter() - t0) / frames * 1e6


def _mission_ms(scenario_path: Path, radio: dict, dissemination: str, missions: int) -> float:
    overrides = {f"radio.{k}": v for k, v in radio.items()}
    scn = load_scenario(scenario_path, overrides=overrides)
    t0 = time.perf_counter()
    for seed in range(1, missions + 1):
        run_inproc(scn, seed=seed, dissemination=dissemination)
    return (time.perf_counter() - t0) / missions * 1e3


def measure(*, frames: int, missions: int) -> dict[str, float]:
    out: dict[str, float] = {}
    for fname, positions in _formations().items():
        for rname, fields in RADIOS.items():
            radio = Radio(range=90.0, **fields)
            for cold in (False, True):
                out[f"frame {fname} {rname} {'cold' if cold else 'hot'}"] = _per_frame_us(radio, positions, frames,
                                                                                          cold=cold)
    ex3 = ROOT / "examples" / "example3.toml"
    for dissemination in ("broadcast", "tree-mst"):
        for rname, fields in RADIOS.items():
            out[f"mission example3 {dissemination} {rname}"] = _mission_ms(ex3, fields, dissemination, missions)
    return out


def main(*, repeat: int, frames: int, missions: int, as_json: bool) -> int:
    load = os.getloadavg()[0]
    measure(frames=200, missions=2)  # warm: imports, first-call costs
    repeats = [measure(frames=frames, missions=missions) for _ in range(repeat)]
    med = {k: statistics.median(r[k] for r in repeats) for k in repeats[0]}
    if as_json:
        print(json.dumps({"load": load, "repeat": repeat, "frames": frames, "missions": missions, "median": med,
                          "min": {k: min(r[k] for r in repeats) for k in med},
                          "max": {k: max(r[k] for r in repeats) for k in med}}))
        return 0
    print(f"load {load:.1f}, {os.cpu_count()} cpus; median (min-max) of {repeat} repeats")
    for key in med:
        unit = "us/frame" if key.startswith("frame") else "ms/mission"
        vals = [r[key] for r in repeats]
        ratio = med[key] / med[_disc_key(key)]
        print(f"  {key:42s} {med[key]:9.2f} ({min(vals):.2f}-{max(vals):.2f}) {unit:10s} {ratio:5.2f}x disc")
    return 0


def _disc_key(key: str) -> str:
    for rname in RADIOS:
        if f" {rname} " in f" {key} ":
            return f" {key} ".replace(f" {rname} ", " disc ", 1).strip()
    return key


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--frames", type=int, default=3000, help="frames per per-frame figure")
    ap.add_argument("--missions", type=int, default=20, help="missions per per-mission figure")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    raise SystemExit(main(repeat=args.repeat, frames=args.frames, missions=args.missions, as_json=args.json))
