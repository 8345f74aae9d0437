"""A fleet over several hosts on one machine, by hand, and what latency between hosts costs a stop.

Builds a shore namespace (world + router) and ``--hosts`` host namespaces (a router
and a group of agents each) joined by a bridge (tests/netns.py), runs a mission
there with the README's commands, and tears everything down: at the end, on an
error, on Ctrl-C or SIGTERM (exit 130), and at exit. Needs root and iproute2.

Delay between hosts comes from ``tc netem`` on both ends of each host's link
(``--via netem``), or, where the kernel lacks sch_netem, from a user-space relay
that holds every byte of each host router's link to the shore for the delay
(``--via relay``: a fixed delay each way, no jitter, no loss). ``auto`` picks
netem when it works.

``bench`` runs example 3 and the 25-agent grid (bench_fleet.grid_scenario, tree-bfs)
with 0, 5 and 20 ms one-way delay and prints, per scenario and delay: the mission's
wall time per stop (``mission_s`` / rounds of stops), the record's ``mission.batches``
(each batch of steps is one sequential round trip world -> agents -> world) per stop,
and the cost the model predicts: batches per stop x (RTT + the batch's cost at 0 ms).

Run from the repository root, as root::

    .venv/bin/python -m bench.bench_hosts run examples/example3.toml --delay-ms 20
    .venv/bin/python -m bench.bench_hosts run examples/example3.toml --partition 3:1:3 --speed 10
    .venv/bin/python -m bench.bench_hosts bench                   # the table (README "Several machines")
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import signal
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any, Sequence

from bench.bench_fleet import grid_scenario_dict, to_toml
from auvfleet.protocol.scenario import load_scenario
from tests import netns
from tests.netfleet import run_fleet, split_ids

ROOT = Path(__file__).resolve().parents[1]


def _rounds(record: dict[str, Any]) -> int:
    sch = record["schedule"]
    return int(sch["n_waypoints"]) + 1 + (1 if sch["t_f"] > 0 else 0)


def _via(via: str, delay_ms: float) -> str:
    """How the delay is made: "netem", "relay", or "none" (no delay asked, or auto at 0 ms)."""
    if via == "auto":
        return "none" if not delay_ms else "netem" if netns.netem_missing() is None else "relay"
    return "none" if not delay_ms and via == "netem" else via


def _lab(prefix: str, hosts: int, *, delay_ms: float, via: str, jitter_ms: float = 0.0, loss_pct: float = 0.0,
         rate: str | None = None) -> netns.NetLab:
    if via == "netem":
        why = netns.netem_missing()
        if why:
            raise SystemExit(f"--via netem: {why}")
        return netns.NetLab(prefix=prefix, hosts=hosts,
                            link=netns.Link(delay_ms=delay_ms, jitter_ms=jitter_ms, loss_pct=loss_pct, rate=rate))
    if jitter_ms or loss_pct or rate:
        raise SystemExit("jitter, loss and rate need --via netem")
    return netns.NetLab(prefix=prefix, hosts=hosts, relay_delay_ms=delay_ms if via == "relay" else None)


class _Interrupted(Exception):
    pass


def _guard(lab: netns.NetLab) -> None:
    """Tear ``lab`` down at exit and turn SIGINT/SIGTERM into an orderly teardown."""
    atexit.register(lab.close)

    def on_signal(signum: int, frame: Any) -> None:  # noqa: ARG001 - signal API
        raise _Interrupted(f"signal {signum}")

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)


def one_run(scenario: Path, *, out: Path, hosts: int = 3, delay_ms: float = 0.0, via: str = "auto",
            prefix: str | None = None, speed: float | None = None, partition: tuple[int, float, float] | None = None,
            jitter_ms: float = 0.0, loss_pct: float = 0.0, rate: str | None = None, timeout_s: float = 300.0):
    """One mission over a fresh lab (always torn down); returns tests.netfleet.FleetRun."""
    import time

    via = via if via in ("none", "relay", "netem") and delay_ms == 0 else _via(via, delay_ms)
    lab = _lab(prefix or f"auvh-{os.getpid()}", hosts, delay_ms=delay_ms, via=via, jitter_ms=jitter_ms,
               loss_pct=loss_pct, rate=rate)
    _guard(lab)
    during = None
    if partition:
        k, after, length = partition

        def during(lab: netns.NetLab, world_log: Path) -> None:
            time.sleep(after)
            lab.cut(k)
            print(f"host {k} cut", flush=True)
            try:
                time.sleep(length)
            finally:
                lab.heal(k)
                print(f"host {k} healed", flush=True)

    with lab:
        return run_fleet(lab, scenario, out_dir=out, groups=split_ids(load_scenario(scenario).ids, hosts),
                         timeout_s=timeout_s, world_args=["--speed", f"{speed:g}"] if speed else [], during=during)


def _cmd_run(args: argparse.Namespace) -> int:
    out = args.out or Path(tempfile.mkdtemp(prefix="auvfleet-hosts-"))
    partition = None
    if args.partition:
        k, after, length = args.partition.split(":")
        partition = (int(k), float(after), float(length))
    try:
        run = one_run(args.scenario, out=out, hosts=args.hosts, delay_ms=args.delay_ms, via=args.via,
                      prefix=args.prefix, speed=args.speed, partition=partition, jitter_ms=args.jitter_ms,
                      loss_pct=args.loss_pct, rate=args.rate)
    except (_Interrupted, KeyboardInterrupt) as exc:
        print(f"interrupted ({exc}): everything stopped and removed", flush=True)
        return 130
    rec = run.record
    if rec is None:
        print(f"no record: {run.notes}")
        return 4
    print(f"outcome {rec['outcome']}; world exit {run.world_rc}; groups {run.group_rcs}; record {out}/world")
    for aid, a in rec["agents"].items():
        f = a.get("fault")
        print(f"  agent {aid}: {a['status']}" + (f" ({f['kind']}: {f['why']})" if f else ""))
    print(f"mission {rec['mission_s']:.3f} s, {rec['mission']['batches']} batches, {_rounds(rec)} rounds of stops")
    return 0


def _scenarios(tmp: Path) -> dict[str, Path]:
    grid = tmp / "grid25.toml"
    grid.write_text(to_toml(grid_scenario_dict(25, dissemination="tree-bfs")), encoding="utf-8")
    return {"example3": ROOT / "examples" / "example3.toml", "grid25": grid}


def _cmd_bench(args: argparse.Namespace) -> int:
    delays = [float(d) for d in args.delays.split(",")]
    # (delay, how): a relay's own cost is measured at 0 ms too, as the base of its rows
    cases = [(d, _via(args.via, d)) for d in delays]
    if any(v == "relay" for _, v in cases):
        cases.insert(1 if cases and cases[0][0] == 0 else 0, (0.0, "relay"))
    rows = []
    with tempfile.TemporaryDirectory(prefix="auvfleet-bench-hosts-") as tmp:
        for name, path in _scenarios(Path(tmp)).items():
            bases: dict[str, float] = {}
            for d, via in cases:
                per = []
                rec = None
                for r in range(args.repeat):
                    try:
                        run = one_run(path, out=Path(tmp) / f"{name}-{d:g}-{via}-{r}", hosts=3, delay_ms=d, via=via,
                                      prefix=f"auvh-{os.getpid()}-{len(rows)}-{r}")
                    except (_Interrupted, KeyboardInterrupt):
                        print("interrupted: everything stopped and removed")
                        return 130
                    rec = run.record
                    if rec is None or rec["outcome"] != "complete":
                        print(f"{name} at {d:g} ms: {rec and rec['outcome']}: {run.notes}")
                        return 1
                    per.append(rec["mission_s"] / _rounds(rec))
                stop_s = statistics.median(per)
                bps = rec["mission"]["batches"] / _rounds(rec)
                if d == 0:
                    bases[via] = stop_s / bps  # one batch at 0 ms: loopback, two routers (and the relay)
                base = bases.get("relay" if via == "relay" else "none")
                model = bps * (2 * d / 1e3 + base) if base is not None else None
                rows.append({"scenario": name, "delay_ms": d, "via": via, "stop_ms": stop_s * 1e3,
                             "batches_per_stop": bps, "batches": rec["mission"]["batches"], "rounds": _rounds(rec),
                             "model_ms": None if model is None else model * 1e3})
    print(f"{'scenario':9} {'delay ms':>8} {'via':>6} {'per stop ms':>11} {'batches/stop':>12} "
          f"{'model ms':>9} {'measured/model':>14}")
    for r in rows:
        ratio = r["stop_ms"] / r["model_ms"] if r["model_ms"] else None
        print(f"{r['scenario']:9} {r['delay_ms']:8g} {r['via']:>6} {r['stop_ms']:11.1f} {r['batches_per_stop']:12.2f} "
              f"{r['model_ms'] or 0:9.1f} {ratio or 0:14.2f}")
    if args.json:
        print(json.dumps(rows))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.bench_hosts", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="one mission over namespaced hosts")
    r.add_argument("scenario", type=Path)
    r.add_argument("--hosts", type=int, default=3)
    r.add_argument("--delay-ms", type=float, default=0.0, help="one-way delay between each host and the shore")
    r.add_argument("--jitter-ms", type=float, default=0.0)
    r.add_argument("--loss-pct", type=float, default=0.0)
    r.add_argument("--rate", default=None, help="e.g. 10mbit (netem)")
    r.add_argument("--via", choices=["auto", "netem", "relay"], default="auto")
    r.add_argument("--partition", help="K:AFTER:FOR: cut host K AFTER s into the mission for FOR s, then heal")
    r.add_argument("--speed", type=float, help="pace virtual time (the world's --speed)")
    r.add_argument("--prefix", help="namespace name prefix (default auvh-PID)")
    r.add_argument("--out", type=Path, help="run directory (default a new temporary one)")
    r.set_defaults(func=_cmd_run)
    b = sub.add_parser("bench", help="per-stop cost against delay")
    b.add_argument("--delays", default="0,5,20")
    b.add_argument("--repeat", type=int, default=3)
    b.add_argument("--via", choices=["auto", "netem", "relay"], default="auto")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=_cmd_bench)
    args = ap.parse_args(argv)
    why = netns.missing()
    if why:
        print(f"cannot build the namespaces: {why}", file=sys.stderr)
        return 2
    for ns in netns.sweep_stale("auvh-"):  # left by a run of this script that was killed outright
        print(f"removed {ns}, left by a run that is gone", file=sys.stderr)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
