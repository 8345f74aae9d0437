"""Where one stop's time goes over Zenoh: the critical path of a step and its ack, segment by segment.

Runs ``auvfleet run SCENARIO --no-plots`` with ``AUVFLEET_TRACE`` set (protocol/trace.py:
every process notes its puts, its deliveries and its waits with one machine-wide
clock), then matches, for every agent, the k-th step the world put on its key with
the k-th delivery of that key in the agent, the agent's k-th ack and the world's k-th
delivery of it. The segments of one step:

1. world put: the world's ``put`` call of the step;
2. step in transit: from that put's return to the agent's zenoh callback;
3. agent wakes: from the callback to the agent's main loop having the step;
4. agent computes: decode, the agent's core, encode (to the ack's put);
5. agent put: the agent's ``put`` call of the ack;
6. ack in transit: from that put's return to the world's zenoh callback;
7. world wakes: from the callback to the world's main loop having the ack;

and, between batches, the world computing: from the main loop having a batch's last
ack to its next step's put (the world's core applying the batch and advancing).

``--cpus 0`` runs the fleet with its CPU affinity set to those CPUs (every process
inherits it): on this 2-vCPU virtual machine a wake-up across vCPUs costs tens of
microseconds more than one on the same vCPU (measured: a 64 B round trip 44-56 us
with both processes on one vCPU, 106-130 us across two).

Run from the repository root::

    .venv/bin/python -m bench.bench_stop --repeat 5 --scenario examples/example3.toml
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import statistics
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from bench.bench_run import ROOT, console_script, load_average

__all__ = ["SEGMENTS", "main", "segments"]

SEGMENTS = (
    ("world put", "the world's put of a step"),
    ("step in transit", "put returned -> the agent's callback"),
    ("agent wakes", "callback -> the agent's main loop has it"),
    ("agent computes", "decode, core, encode"),
    ("agent put", "the agent's put of its ack"),
    ("ack in transit", "put returned -> the world's callback"),
    ("world wakes", "callback -> the world's main loop has it"),
    ("step round trip", "1-7: the world's put to its main loop having the ack"),
    ("world computes", "a batch's last ack -> the next batch's first put"),
)


def _load(trace_dir: Path) -> dict[str, list[list[Any]]]:
    return {p.name: json.loads(p.read_text(encoding="utf-8")) for p in sorted(trace_dir.glob("trace-*.json"))}


def segments(traces: dict[str, list[list[Any]]]) -> dict[str, list[int]]:
    """The nanoseconds of each segment of every matched step (see the module's docstring)."""
    def puts_of(t: list[list[Any]], suffix: str) -> int:
        return sum(1 for e in t if e[0] == "put" and e[1].endswith(suffix))

    world_name = max(traces, key=lambda n: puts_of(traces[n], "/step"))
    world = traces[world_name]
    out: dict[str, list[int]] = collections.defaultdict(list)
    for name, t in traces.items():
        if name == world_name:
            continue
        acks = [e[1] for e in t if e[0] == "put" and e[1].endswith("/ack")]
        if not acks:
            continue
        m = re.search(r"agent/(\d+)/ack$", acks[0])
        if m is None:
            continue
        step_key, ack_key = f"agent/{m.group(1)}/step", f"agent/{m.group(1)}/ack"

        def pick(tr: list[list[Any]], kind: str, suffix: str) -> list[list[Any]]:
            return [e for e in tr if e[0] == kind and e[1].endswith(suffix)]

        series = (pick(world, "put", step_key), pick(t, "cb", step_key), pick(t, "get", step_key),
                  pick(t, "put", ack_key), pick(world, "cb", ack_key), pick(world, "get", ack_key))
        wput, acb, aget, aput, wcb, wget = series
        for k in range(min(map(len, series))):
            out["world put"].append(wput[k][3] - wput[k][2])
            out["step in transit"].append(acb[k][2] - wput[k][3])
            out["agent wakes"].append(aget[k][3] - acb[k][2])
            out["agent computes"].append(aput[k][2] - aget[k][3])
            out["agent put"].append(aput[k][3] - aput[k][2])
            out["ack in transit"].append(wcb[k][2] - aput[k][3])
            out["world wakes"].append(wget[k][3] - wcb[k][2])
            out["step round trip"].append(wget[k][3] - wput[k][2])
    events = sorted((e for e in world if e[0] in ("get", "put")), key=lambda e: e[2])
    for a, b in zip(events, events[1:]):
        if a[0] == "get" and a[1].endswith("/ack") and b[0] == "put" and b[1].endswith("/step"):
            out["world computes"].append(b[2] - a[3])
    return out


def _run(scenario: Path, out: Path, cpus: set[int] | None) -> dict[str, Any]:
    trace_dir = out / "trace"
    env = {**os.environ, "AUVFLEET_TRACE": str(trace_dir)}
    cmd = [str(console_script()), "run", str(scenario), "--no-plots", "--out", str(out / "run")]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                          preexec_fn=(lambda: os.sched_setaffinity(0, cpus)) if cpus else None)
    record = json.loads((out / "run" / "summary.json").read_text(encoding="utf-8"))
    if proc.returncode != 0 or not record.get("complete"):
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}; logs in {out / 'run'}\n{proc.stderr[-2000:]}")
    return {"record": record, "segments": segments(_load(trace_dir))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", type=Path, default=ROOT / "examples" / "example3.toml")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--cpus", default=None, help="CPU affinity of the fleet, e.g. 0 or 0,1")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    cpus = {int(c) for c in args.cpus.split(",")} if args.cpus else None
    load0 = load_average()
    pooled: dict[str, list[int]] = collections.defaultdict(list)
    missions, cpu = [], []
    with tempfile.TemporaryDirectory(prefix="bench-stop-") as tmp:
        for r in range(args.repeat):
            got = _run(args.scenario, Path(tmp) / str(r), cpus)
            missions.append(got["record"]["mission_s"])
            cpu.append(got["record"].get("world_cpu_s") or 0.0)
            for k, v in got["segments"].items():
                pooled[k].extend(v)
    stats = {k: {"median_us": statistics.median(v) / 1e3, "mean_us": statistics.fmean(v) / 1e3,
                 "p90_us": sorted(v)[int(0.9 * (len(v) - 1))] / 1e3, "n": len(v)}
             for k, v in pooled.items()}
    result = {"scenario": str(args.scenario), "repeat": args.repeat, "cpus": sorted(cpus) if cpus else None,
              "mission_s_median": statistics.median(missions), "world_cpu_s_median": statistics.median(cpu),
              "segments": stats, "load_before": load0, "load_after": load_average()}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{args.scenario}: {args.repeat} traced runs, CPUs {result['cpus'] or 'all'}, "
          f"load {load0} (after: {result['load_after']})")
    print(f"  mission (median) {result['mission_s_median'] * 1e3:.1f} ms, world CPU {result['world_cpu_s_median'] * 1e3:.1f} ms")
    print(f"  {'segment':18s} {'median':>8s} {'mean':>8s} {'p90':>8s}   (us; n steps)")
    for name, what in SEGMENTS:
        s = stats.get(name)
        if s:
            print(f"  {name:18s} {s['median_us']:8.1f} {s['mean_us']:8.1f} {s['p90_us']:8.1f}   {what} (n {s['n']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
