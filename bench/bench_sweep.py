"""Missions per second of ``auvfleet sweep`` with 1 worker and with 2, measured in one run.

Both sweeps run the same missions: thesis example 3 (h1, broadcast) at its own
epsilon for seeds 0..n-1. "1 worker" runs in this process; "2 workers" is a spawn
process pool, so its figure includes starting the workers (about a second of
imports each). The rate is missions over the time spent running them
(:attr:`auvfleet.sweep.SweepResult.missions_per_s`); writing the CSV, summary
and plot is not counted. The two CSVs are checked to be identical (wall_s aside).

Run from the repository root::

    .venv/bin/python -m bench.bench_sweep             # 40 missions each
    .venv/bin/python -m bench.bench_sweep -n 200
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
from pathlib import Path

from auvfleet.sweep import SweepResult, SweepSpec, run_sweep

__all__ = ["main"]

ROOT = Path(__file__).resolve().parents[1]


def _rows(result: SweepResult) -> list[dict[str, str]]:
    with result.csv_path.open(newline="", encoding="utf-8") as fh:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(fh)]


def main(*, missions: int, scenario: Path, as_json: bool) -> int:
    figures: dict[int, SweepResult] = {}
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        for workers in (1, 2):
            spec = SweepSpec(scenario, params=[], seeds=missions, strategy="h1", dissemination="broadcast", workers=workers)
            figures[workers] = run_sweep(spec, out_dir=Path(tmp) / f"w{workers}", progress=False)
        same = _rows(figures[1]) == _rows(figures[2])
    one, two = figures[1], figures[2]
    speedup = two.missions_per_s / one.missions_per_s
    mean_mission = sum(r["wall_s"] for r in one.rows) / len(one.rows)
    if as_json:
        print(json.dumps({
            "scenario": str(scenario), "missions": missions,
            "missions_per_s": {"1": one.missions_per_s, "2": two.missions_per_s},
            "run_s": {"1": one.run_s, "2": two.run_s}, "speedup": speedup,
            "mean_mission_s": mean_mission, "identical_rows": same,
        }))
    else:
        print(f"{scenario.name}: {missions} missions each (h1, broadcast)")
        print(f"  1 worker : {one.missions_per_s:6.2f} missions/s  ({one.run_s:.2f} s; mean mission {mean_mission * 1e3:.0f} ms)")
        print(f"  2 workers: {two.missions_per_s:6.2f} missions/s  ({two.run_s:.2f} s, spawn start-up included)")
        print(f"  speed-up : {speedup:.2f}x   rows identical: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", "--missions", type=int, default=40, help="missions per worker count")
    ap.add_argument("--scenario", type=Path, default=ROOT / "examples" / "example3.toml")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    sys.exit(main(missions=args.missions, scenario=args.scenario, as_json=args.json))
