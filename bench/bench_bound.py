"""The best a mission over Zenoh processes can do on this machine: a measured lower bound.

A mission over Zenoh is a chain of batches: the world sends a batch of steps, every
agent of the batch computes its ack, the world takes the acks, applies them and
computes the next batch. Nothing of one batch overlaps the next (a batch's steps
depend on the acks before them), so a mission costs at least, batch after batch,

    transport of the batch  +  the world's work  +  the slowest agent's work.

This benchmark measures each term for the scenario's own batches, back to back in
one repeat, and the real run beside them:

1. **the batches**: the scenario run in this process, every batch the world sent
   recorded (which agents, how many bytes each step);
2. **transport floor**: :func:`bench.bench_echo.echo_replay` replays exactly those
   batches on one echo process per agent (the driver as router, as the world is): the
   same steps, the same sizes, the same waits, and no computing on either side;
3. **the work, hot**: the same mission in this process, each agent's step and the
   world's part of each batch timed apart (what ``run_inproc`` costs: caches warm);
4. **the work, after a hand-off's idle**: the same again, with the process asleep for
   ``--gap-us`` before each batch (a process that waits for a message over Zenoh
   sleeps at least that long; on this kind of virtual machine an idle vCPU is handed
   back to the host, and the interpreter's caches go with it);
5. **the run**: ``auvfleet run`` of the scenario (bench_run's timing), its mission.

Per batch the bound takes the world's work plus the *slowest* agent of the batch (the
agents of a batch compute side by side on their own processes), so it is a lower
bound when there are cores for them. Printed: the bound with hot and with idled work,
the real mission, and what they allow: the highest real-time factor and the lowest
Zenoh / in-process per-stop ratio this machine can give the scenario with one process
per agent.

Run from the repository root::

    .venv/bin/python -m bench.bench_bound --scenario examples/example3.toml --repeat 3
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from auvfleet.engine import build_agents
from bench.bench_echo import echo_replay
from bench.bench_run import BenchRunError, _cli_run, count_stops, load_average, print_rows
from auvfleet.protocol.scenario import Scenario, load_scenario
from auvfleet.world.core import WorldCore
from auvfleet.world.record import build_record

__all__ = ["mission_batches", "timed_inproc", "measure_repeat", "main"]

ROOT = Path(__file__).resolve().parents[1]


def _mission(scenario: Scenario, *, gap_s: float = 0.0, on_batch=None) -> dict[str, Any]:
    """One mission in this process, its batches timed: ``world_s``, ``agents_s`` (per batch, slowest), ``loop_s``.

    ``gap_s``: sleep that long before each batch. ``on_batch(out)``: sees each batch's steps.
    """
    world = WorldCore(scenario, transport="inproc")
    agents = build_agents(scenario, strategy=scenario.strategy, dissemination=scenario.dissemination)
    clock = time.perf_counter
    world_s: list[float] = []  # the world's work before each batch, and after the last
    slowest_s: list[float] = []
    t_loop = clock()
    t0 = clock()
    out = world.start()
    t_world = clock() - t0  # the world's work since the last batch's acks: counted with the next batch
    while True:
        if out:
            if on_batch is not None:
                on_batch(out)
            if gap_s:
                time.sleep(gap_s)
            world_s.append(t_world)
            t_world = 0.0
            slowest = 0.0
            for i, data in out:
                t0 = clock()
                ack = agents[i].on_step_bytes(data)
                slowest = max(slowest, clock() - t0)
                if ack is None:
                    raise BenchRunError(f"agent {i} refused a step in process: {agents[i].log[-1:]}")
                t0 = clock()
                world.on_ack(i, ack)
                t_world += clock() - t0
            slowest_s.append(slowest)
        if world.done:
            break
        t0 = clock()
        out = world.advance()
        t_world += clock() - t0
    world_s.append(t_world)
    loop_s = clock() - t_loop
    record = build_record(world)
    if not record.get("complete"):
        raise BenchRunError(f"{scenario.name}: the in-process mission did not complete ({record.get('aborted')})")
    return {"world_s": world_s, "agents_s": slowest_s, "loop_s": loop_s, "batches": len(slowest_s),
            "stops": count_stops(record)}


def mission_batches(scenario: Scenario) -> list[list[tuple[int, int]]]:
    """Every batch the world sends in this scenario: (agent index 0..N-1, step bytes) for each step."""
    index = {a.id: n for n, a in enumerate(scenario.agents)}
    batches: list[list[tuple[int, int]]] = []
    _mission(scenario, on_batch=lambda out: batches.append([(index[i], len(data)) for i, data in out]))
    return batches


def timed_inproc(scenario: Scenario, *, gap_s: float = 0.0) -> dict[str, float]:
    """The mission's work in this process: the loop's wall time and the bound's compute term (seconds)."""
    m = _mission(scenario, gap_s=gap_s)
    critical = sum(m["world_s"]) + sum(m["agents_s"])
    return {"loop_s": m["loop_s"] - gap_s * m["batches"], "critical_s": critical, "stops": m["stops"],
            "batches": m["batches"]}


def measure_repeat(scenario_path: Path, *, gap_s: float, replays: int, out_dir: Path) -> dict[str, float]:
    """One repeat, back to back: the batches, the floor, the work hot and idled, the real run."""
    scenario = load_scenario(scenario_path)
    batches = mission_batches(scenario)
    floor_s = statistics.median(echo_replay(len(scenario.agents), batches, repeats=replays))
    hot = timed_inproc(scenario)
    idled = timed_inproc(scenario, gap_s=gap_s)
    run = _cli_run(scenario_path, out_dir)
    if run["stops"] != hot["stops"]:
        raise BenchRunError(f"{run['stops']:.0f} stops over Zenoh against {hot['stops']} in process")
    stops = hot["stops"]
    t_mission = scenario.mission.t_target - scenario.mission.t0
    fig = {
        "batches": float(len(batches)), "steps": float(sum(len(b) for b in batches)), "stops": float(stops),
        "floor_ms": floor_s * 1e3, "inproc_ms": hot["loop_s"] * 1e3,
        "work_hot_ms": hot["critical_s"] * 1e3, "work_idled_ms": idled["critical_s"] * 1e3,
        "bound_hot_ms": (floor_s + hot["critical_s"]) * 1e3, "bound_idled_ms": (floor_s + idled["critical_s"]) * 1e3,
        "zenoh_ms": run["mission_s"] * 1e3,
    }
    for key in ("bound_hot", "bound_idled", "zenoh"):
        fig[f"{key}_x_real_time"] = t_mission / (fig[f"{key}_ms"] / 1e3)
        fig[f"{key}_over_inproc"] = fig[f"{key}_ms"] / fig["inproc_ms"]
    fig["idle_factor"] = idled["critical_s"] / hot["critical_s"]
    return fig


ROWS = (
    ("floor_ms", "transport floor", "ms", "the mission's batches replayed on echo processes"),
    ("inproc_ms", "in process", "ms", "the mission loop in one process (run_inproc's work)"),
    ("work_hot_ms", "work, hot", "ms", "world + slowest agent per batch, in process"),
    ("work_idled_ms", "work, idled", "ms", "the same, the process asleep --gap-us before each batch"),
    ("idle_factor", "idled / hot", "x", "what a hand-off's idle costs the same code"),
    ("bound_hot_ms", "bound, hot work", "ms", "floor + hot work"),
    ("bound_idled_ms", "bound, idled work", "ms", "floor + idled work"),
    ("zenoh_ms", "auvfleet run", "ms", "record mission_s"),
    ("bound_hot_x_real_time", "bound, hot: real time", "x", "mission's virtual time / bound"),
    ("bound_idled_x_real_time", "bound, idled: real time", "x", ""),
    ("zenoh_x_real_time", "auvfleet run: real time", "x", ""),
    ("bound_hot_over_inproc", "bound, hot / in process", "x", "the lowest Zenoh / in-process ratio reachable"),
    ("bound_idled_over_inproc", "bound, idled / in process", "x", ""),
    ("zenoh_over_inproc", "auvfleet run / in process", "x", ""),
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", type=Path, default=ROOT / "examples" / "example3.toml")
    ap.add_argument("--repeat", type=int, default=3, help="repeats; medians are printed")
    ap.add_argument("--replays", type=int, default=5, help="echo replays of the batches per repeat (median taken)")
    ap.add_argument("--gap-us", type=float, default=300.0, help="idle before each batch in the idled run (us)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    if args.repeat < 1 or args.replays < 1 or args.gap_us < 0:
        ap.error("--repeat and --replays must be >= 1 and --gap-us >= 0")
    scenario = args.scenario.resolve()
    load_before = load_average()
    timed_inproc(load_scenario(scenario))  # warm this process (imports, first calls)
    tmp = Path(tempfile.mkdtemp(prefix="bench_bound_"))
    try:
        repeats = [measure_repeat(scenario, gap_s=args.gap_us / 1e6, replays=args.replays, out_dir=tmp / f"r{r}")
                   for r in range(args.repeat)]
    except (BenchRunError, RuntimeError, ValueError) as exc:
        print(f"bench_bound: {exc} (logs under {tmp})", file=sys.stderr)
        return 1
    med = {key: statistics.median(f[key] for f in repeats) for key in repeats[0]}
    if args.json:
        print(json.dumps({"scenario": str(scenario), "repeat": args.repeat, "gap_us": args.gap_us,
                          "load": load_before, "cpus": os.cpu_count(), "median": med, "repeats": repeats}))
        return 0
    print(f"{scenario}: {int(med['batches'])} batches, {int(med['steps'])} steps, {int(med['stops'])} stop records; "
          f"{args.repeat} repeats, idle gap {args.gap_us:g} us, {os.cpu_count()} CPUs, "
          f"load average {load_before} (after: {load_average()})")
    print(f"  {'':34s} {'median':>8s} {'min':>8s} {'max':>8s}")
    print_rows(repeats, med, ROWS, width=30, fmt=lambda v, unit: f"{v:8.2f}" if unit == "x" else f"{v:8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
