"""Missions per second of ``auvfleet sweep``: the batch engine against the event engine, in one run.

Both sweeps run thesis example 3 (h1, broadcast) at its own epsilon with 2 workers
(a spawn process pool, start-up included): the event engine for ``--event`` seeds,
the batch engine for ``--batch`` seeds (the first ``--event`` of them the same
missions). The rate is missions over the time spent running them
(:attr:`auvfleet.sweep.run.SweepResult.missions_per_s`); writing the CSV, summary and
plot is not counted. The rows both ran are checked to be identical (wall_s and the
engine column aside). ``--big N`` also times example 4 with N seeds on the batch
engine (issue 15's target: 100,000 in under a minute).

Run from the repository root::

    .venv/bin/python -m bench.bench_sweep                   # 200 event, 20,000 batch missions
    .venv/bin/python -m bench.bench_sweep --big 100000
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
from pathlib import Path

from auvfleet.sweep.grid import SweepSpec
from auvfleet.sweep.run import SweepResult, run_sweep

__all__ = ["main"]

ROOT = Path(__file__).resolve().parents[1]


def _rows(result: SweepResult, n: int) -> list[dict[str, str]]:
    with result.csv_path.open(newline="", encoding="utf-8") as fh:
        rows = [{k: v for k, v in r.items() if k not in ("wall_s", "engine")} for r in csv.DictReader(fh)]
    return rows[:n]


def _sweep(scenario: Path, seeds: int, engine: str, out: Path) -> SweepResult:
    spec = SweepSpec(scenario, params=[], seeds=seeds, strategy="h1", dissemination="broadcast", workers=2,
                     engine=engine)
    return run_sweep(spec, out_dir=out, progress=False)


def main(*, event: int, batch: int, big: int, scenario: Path, as_json: bool) -> int:
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        ev = _sweep(scenario, event, "event", Path(tmp) / "event")
        ba = _sweep(scenario, batch, "batch", Path(tmp) / "batch")
        same = _rows(ev, event) == _rows(ba, event)
        large = _sweep(ROOT / "examples" / "example4.toml", big, "batch", Path(tmp) / "big") if big else None
    ratio = ba.missions_per_s / ev.missions_per_s
    if as_json:
        print(json.dumps({
            "scenario": str(scenario), "workers": 2,
            "missions": {"event": event, "batch": batch},
            "missions_per_s": {"event": ev.missions_per_s, "batch": ba.missions_per_s},
            "run_s": {"event": ev.run_s, "batch": ba.run_s}, "ratio": ratio, "identical_rows": same,
            **({"example4": {"missions": big, "run_s": large.run_s, "missions_per_s": large.missions_per_s}}
               if large else {}),
        }))
    else:
        print(f"{scenario.name}, h1, broadcast, 2 workers (spawn start-up included)")
        print(f"  event engine: {ev.missions_per_s:9.1f} missions/s  ({event} missions in {ev.run_s:.2f} s)")
        print(f"  batch engine: {ba.missions_per_s:9.1f} missions/s  ({batch} missions in {ba.run_s:.2f} s)")
        print(f"  ratio       : {ratio:9.1f}x   rows identical ({event} seeds): {same}")
        if large:
            print(f"  example4.toml, {big} seeds, batch: {large.run_s:.1f} s ({large.missions_per_s:.0f} missions/s)")
    return 0 if same else 1


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--event", type=int, default=200, help="missions on the event engine")
    ap.add_argument("--batch", type=int, default=20_000, help="missions on the batch engine")
    ap.add_argument("--big", type=int, default=0, help="also time example 4 with this many seeds (batch)")
    ap.add_argument("--scenario", type=Path, default=ROOT / "examples" / "example3.toml")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    sys.exit(main(event=args.event, batch=args.batch, big=args.big, scenario=args.scenario, as_json=args.json))
