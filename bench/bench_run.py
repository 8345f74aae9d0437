"""Wall time of ``auvfleet run`` as a user runs it, split into start-up and mission, per stop.

Each repeat runs, back to back so that they share the machine's state:

1. ``auvfleet run <scenario> --no-plots --out <tmp>`` through the console script, as
   a subprocess timed end to end. Its record splits the time: ``startup_s`` (the
   launcher's start until every agent is alive: router, world and agent processes
   up) and ``mission_s`` (the world's mission loop). What is left is "before
   launch" (interpreter, CLI imports, scenario check) and "after mission" (record,
   shutdown, exit).
2. The same scenario in this process with :func:`auvfleet.engine.run_inproc`
   (same cores, same codec, no Zenoh).
3. The Zenoh round-trip floor: :func:`bench.bench_transport.main`, a 64-byte round
   trip over the same topology as the run (``--router world``, the default: one
   process is the router and the other its client; ``--router launcher``: two
   clients of a router of their own).

One stop costs the world one step to each agent and one ack back: one round trip. So ``mission_s / stops`` over Zenoh, divided by the floor,
says how close the mission loop is to what the transport allows; divided by the
in-process cost per stop it says what the processes add. Ratios are formed within
a repeat, then the median over repeats is printed.

Targets (from the issue): the mission phase within 5x of the round-trip floor,
start-up under 2 s.

Run from the repository root::

    .venv/bin/python -m bench.bench_run               # 5 repeats of examples/example1.toml
    .venv/bin/python -m bench.bench_run --repeat 9 --scenario examples/example3.toml
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Iterable

from auvfleet.engine import run_inproc
from auvfleet.forking import cmdline, pid_alive
from bench import bench_transport
from auvfleet.protocol.scenario import load_scenario

__all__ = ["main", "measure_repeat", "count_stops", "leftover_processes", "console_script", "load_average", "print_rows"]

ROOT = Path(__file__).resolve().parents[1]
FLOOR_TARGET = 5.0  # mission per stop within 5x of the round trip
STARTUP_TARGET_S = 2.0


class BenchRunError(RuntimeError):
    """A benchmarked run did not complete: says which and where its logs are."""


def console_script(name: str = "auvfleet") -> Path:
    """The installed console script next to this interpreter (the venv's), else on PATH."""
    beside = Path(sys.executable).parent / name
    if beside.exists():
        return beside
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f"console script {name!r} is neither next to {sys.executable} nor on PATH")
    return Path(found)


def load_average() -> str:
    """``/proc/loadavg``'s three load averages, for the header of a report."""
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def cpu_ticks() -> tuple[int, int] | None:
    """(all, steal) CPU ticks of the machine so far (``/proc/stat``'s first line): see :func:`steal_share`."""
    try:
        fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    except (OSError, ValueError):
        return None
    return sum(fields), fields[7]


def steal_share(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """The share of the CPU time between two :func:`cpu_ticks` that the host gave to others (a virtual machine's
    steal: the vCPUs wanted to run and did not). A loaded host shows here, not in the load average."""
    if before is None or after is None or after[0] <= before[0]:
        return None
    return (after[1] - before[1]) / (after[0] - before[0])


def count_stops(record: dict[str, Any]) -> int:
    """Stop records over all agents: one step out and one ack back each."""
    return sum(len(a.get("stops", [])) for a in record["agents"].values())


def leftover_processes(pids: Iterable[int], *, marker: str) -> list[int]:
    """Processes of a finished run that are still alive (should be none).

    A pid from the run counts if it is alive and its command line still names the
    run's ``marker`` (the fleet name: a reused pid does not count); any other
    process whose command line names the marker counts too (a grandchild).
    """
    left = {pid for pid in pids if pid_alive(pid) and marker in cmdline(pid)}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            pid = int(entry.name)
            if marker in cmdline(pid) and pid_alive(pid):
                left.add(pid)
    return sorted(left)


def _cli_run(scenario: Path, out_dir: Path, router: str = "world", extra: Iterable[str] = ()) -> dict[str, float]:
    """One ``auvfleet run --no-plots`` (and ``extra`` arguments) through the console script, timed end to end."""
    cmd = [str(console_script()), "run", str(scenario), "--no-plots", "--out", str(out_dir), "--router", router,
           *extra]
    t_wall = time.time()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, stdin=subprocess.DEVNULL, capture_output=True, text=True)
    e2e = time.perf_counter() - t0
    summary = out_dir / "summary.json"
    if proc.returncode != 0 or not summary.exists():
        raise BenchRunError(
            f"{' '.join(cmd)} exited with code {proc.returncode}; logs in {out_dir}\n{proc.stderr[-2000:]}"
        )
    record = json.loads(summary.read_text(encoding="utf-8"))
    if not record.get("complete"):
        raise BenchRunError(f"run of {scenario} incomplete ({record.get('aborted')}); logs in {out_dir}")
    run_info = json.loads((out_dir / "run.json").read_text(encoding="utf-8"))
    left = leftover_processes(run_info["pids"].values(), marker=run_info["fleet"])
    if left:
        raise BenchRunError(f"processes {left} of fleet {run_info['fleet']} still alive after the run")
    startup, mission = float(record["startup_s"]), float(record["mission_s"])
    before = (record["started_at"] - startup) - t_wall  # spawn until the launcher's start
    return {
        "e2e_s": e2e, "before_launch_s": before, "startup_s": startup, "mission_s": mission,
        "after_mission_s": e2e - before - startup - mission, "stops": float(count_stops(record)),
        "credentials_s": float((record.get("security") or {}).get("credentials_s") or 0.0),
        "world_cpu_s": float(record.get("world_cpu_s") or 0.0),
    }


def measure_repeat(scenario: Path, *, out_dir: Path, round_trips: int, router: str = "world") -> dict[str, float]:
    """One repeat: the CLI run, the in-process run and the round-trip floor, back to back."""
    fig = _cli_run(scenario, out_dir, router)
    inproc = run_inproc(load_scenario(scenario))
    inproc_stops = count_stops(inproc)
    if not inproc.get("complete") or inproc_stops != fig["stops"]:
        raise BenchRunError(
            f"in-process run of {scenario}: complete={inproc.get('complete')}, "
            f"{inproc_stops} stops against {fig['stops']:.0f} over Zenoh"
        )
    floor = bench_transport.main(
        round_trips=round_trips, warmup=100, size=64, router="ping" if router == "world" else "separate"
    )
    fig["zenoh_stop_us"] = fig["mission_s"] / fig["stops"] * 1e6
    fig["inproc_stop_us"] = inproc["wall_s"] / inproc_stops * 1e6
    fig["zenoh_over_inproc"] = fig["zenoh_stop_us"] / fig["inproc_stop_us"]
    fig["floor_us"] = floor["median_us"]
    fig["stop_over_floor"] = fig["zenoh_stop_us"] / floor["median_us"]
    fig["to_mission_s"] = fig["before_launch_s"] + fig["startup_s"]
    return fig


ROWS = (
    ("e2e_s", "end to end", "s", "auvfleet run ... --no-plots, as a subprocess"),
    ("before_launch_s", "  before launch", "s", "interpreter, CLI imports, scenario check"),
    ("startup_s", "  start-up", "s", "record startup_s: router, world and agents up"),
    ("mission_s", "  mission", "s", "record mission_s: the world's mission loop"),
    ("after_mission_s", "  after mission", "s", "record written, processes stopped, exit"),
    ("to_mission_s", "command to mission start", "s", "before launch + start-up"),
    ("zenoh_stop_us", "per stop, zenoh", "us", "mission_s / stop records"),
    ("inproc_stop_us", "per stop, in-process", "us", "run_inproc wall_s / stop records"),
    ("zenoh_over_inproc", "zenoh / in-process", "x", "per-stop cost ratio"),
    ("floor_us", "round-trip floor", "us", "bench_transport median, 64 B, the run's topology"),
    ("stop_over_floor", "per stop / floor", "x", "one stop = one round trip"),
)


def _fmt(value: float, unit: str) -> str:
    if unit == "s":
        return f"{value:8.3f}"
    if unit == "x":
        return f"{value:8.2f}"
    return f"{value:8.0f}"


def print_rows(repeats: list[dict[str, float]], med: dict[str, float], rows: Iterable[tuple[str, str, str, str]],
               *, width: int = 24, fmt: Callable[[float, str], str] = _fmt) -> None:
    """One line per (key, label, unit, note) of ``rows``: the median, min and max over ``repeats``, and the note."""
    for key, label, unit, note in rows:
        values = [f[key] for f in repeats]
        print(f"  {label:{width}s} {unit:>3s} {fmt(med[key], unit)} {fmt(min(values), unit)} "
              f"{fmt(max(values), unit)}   {note}")


def main(*, scenario: Path, repeat: int, round_trips: int, as_json: bool, strict: bool, router: str = "world") -> int:
    if repeat < 1:
        raise ValueError(f"--repeat must be at least 1, got {repeat}")
    scenario = scenario.resolve()
    load_before = load_average()
    run_inproc(load_scenario(scenario))  # warm this process (imports, first-call costs)
    repeats: list[dict[str, float]] = []
    tmp = Path(tempfile.mkdtemp(prefix="bench_run_"))  # kept when a run fails: its logs are there
    for r in range(repeat):
        repeats.append(measure_repeat(scenario, out_dir=tmp / f"r{r}", round_trips=round_trips, router=router))
    shutil.rmtree(tmp, ignore_errors=True)
    med = {key: statistics.median(f[key] for f in repeats) for key in repeats[0]}
    floor_ok = med["stop_over_floor"] <= FLOOR_TARGET
    startup_ok = med["startup_s"] < STARTUP_TARGET_S
    if as_json:
        print(json.dumps({
            "scenario": str(scenario), "repeat": repeat, "router": router, "load": load_before, "cpus": os.cpu_count(),
            "median": med, "repeats": repeats,
            "targets": {"stop_within_5x_floor": floor_ok, "startup_under_2s": startup_ok},
        }))
    else:
        print(
            f"{scenario}: {repeat} repeats, {int(med['stops'])} stop records per run, router in the {router}, "
            f"{os.cpu_count()} CPUs, load average {load_before} (after: {load_average()})"
        )
        print(f"  {'':28s} {'median':>8s} {'min':>8s} {'max':>8s}")
        print_rows(repeats, med, ROWS)
        print("targets (medians):")
        print(
            f"  mission phase within {FLOOR_TARGET:g}x of the round-trip floor: "
            f"{med['stop_over_floor']:.2f}x -> {'holds' if floor_ok else 'MISSED'}"
        )
        print(
            f"  start-up under {STARTUP_TARGET_S:g} s: {med['startup_s']:.3f} s -> "
            f"{'holds' if startup_ok else 'MISSED'}   (command to mission start: {med['to_mission_s']:.3f} s)"
        )
    return 1 if strict and not (floor_ok and startup_ok) else 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="repeats; medians are printed")
    ap.add_argument("--scenario", type=Path, default=ROOT / "examples" / "example1.toml")
    ap.add_argument("-n", "--round-trips", type=int, default=1000, help="timed round trips for the floor, per repeat")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--strict", action="store_true", help="exit 1 when a target is missed")
    ap.add_argument("--router", choices=["world", "launcher"], default="world", help="auvfleet run --router")
    args = ap.parse_args()
    try:
        sys.exit(main(scenario=args.scenario, repeat=args.repeat, round_trips=args.round_trips,
                      as_json=args.json, strict=args.strict, router=args.router))
    except BenchRunError as exc:
        sys.exit(f"bench_run: {exc}")
