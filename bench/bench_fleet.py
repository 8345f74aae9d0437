"""Grid formations of 5, 25 and 100 agents: cost per stop, memory, start-up and radio frames.

Every size flies the same mission: a near-square grid
(:func:`agents.formation.report.grid_formation`, spacing 40 m, leader at the origin) with
radio range 60 m, so grid neighbours including diagonals (56.6 m) are linked; the
leader goes from (0, 0) at t0 = 0 to (500, 0) at t_target = 80 with epsilon = 10,
gamma = 2.5 (t_eps = 4 s, N = 20 waypoints: 21 rounds of stops, k = 0..20),
u_max = 20, and a normal-per-dive current of mean (-1, 1) and covariance 0.25 I.

For each size it measures

* over Zenoh (:func:`auvfleet.launcher.launch` in a fresh child interpreter, which
  hosts the router; one process per agent plus the world): start-up (record
  ``startup_s``), the mission's wall time per round (``mission_s / 21``), the peak
  of the summed VmRSS of the world and agent processes (pids from the launcher's
  run.json, sampled every 0.2 s) with the world's and the largest agent's own
  peaks, and the launcher's peak apart. Afterwards it checks that none of the
  run's processes is left;
* in process (:func:`auvfleet.engine.run_inproc` in a fresh child interpreter,
  warmed on a 2-agent run first), for each dissemination -- broadcast (flooding),
  tree-bfs and tree-mst: wall time per round, the radio frames sent per round
  (``radio.frames_tx / 21``; the same over Zenoh for the same seed) and the
  child's peak RSS (VmHWM; ``resource.getrusage``'s ru_maxrss would include the
  parent's high-water mark, which Linux carries over fork/exec).

* over Zenoh, after each size's runs (unless ``--no-floor``): the transport floor,
  :func:`bench.bench_echo.echo_floor` with as many echo processes, timed in each
  run's own batch and step size, to split the growth into the floor's and the rest.

It prints a table and the growth of the per-round cost from one size to the next
divided by the growth in agents: <= 1 means no worse than linear. Targets (from the
issue): 100 agent processes complete the 20-stop mission on this machine, and the
per-stop cost grows no worse than linearly.

Run from the repository root::

    .venv/bin/python -m bench.bench_fleet                          # 5, 25, 100; zenoh and in-process
    .venv/bin/python -m bench.bench_fleet --sizes 5,25 --transport inproc
    .venv/bin/python -m bench.bench_fleet --zenoh-dissemination broadcast,tree-mst
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

from auvfleet.agents.formation.report import grid_formation
from bench.bench_run import leftover_processes, load_average
from auvfleet.protocol.scenario import DISSEMINATIONS, Scenario, load_scenario, parse_scenario

__all__ = [
    "grid_scenario_dict",
    "grid_scenario",
    "to_toml",
    "write_scenario",
    "RssSampler",
    "measure_zenoh",
    "measure_inproc",
    "growth_ratios",
    "growth_ranges",
    "median_run",
    "mean_degree",
    "main",
]

ROOT = Path(__file__).resolve().parents[1]
SPACING_M = 40.0
RADIO_RANGE_M = 60.0
SAMPLE_EVERY_S = 0.2


class BenchFleetError(RuntimeError):
    """A benchmark step could not be measured (not: a target was missed)."""


# ---------------------------------------------------------------- the scenario
def grid_scenario_dict(n: int, *, dissemination: str, seed: int = 0) -> dict[str, Any]:
    """The benchmark mission for ``n`` agents as a plain dict (TOML-shaped)."""
    positions = grid_formation(n, spacing=SPACING_M)
    agents: list[dict[str, Any]] = [{"id": 1, "role": "leader"}]
    agents += [
        {"id": k + 1, "role": "follower", "offset": [float(positions[k, 0]), float(positions[k, 1])]}
        for k in range(1, n)
    ]
    return {
        "name": f"grid{n}-{dissemination}",
        "description": f"bench_fleet: {n} agents on a {SPACING_M:g} m grid, radio range {RADIO_RANGE_M:g} m",
        "seed": seed,
        "strategy": "h1",
        "dissemination": dissemination,
        "mission": {
            "t0": 0.0, "t_target": 80.0, "epsilon": 10.0, "gamma": 2.5, "u_max": 20.0,
            "start": [0.0, 0.0], "target": [500.0, 0.0],
        },
        "current": {"model": "normal-per-dive", "mean": [-1.0, 1.0], "cov": [[0.25, 0.0], [0.0, 0.25]]},
        "radio": {"range": RADIO_RANGE_M},
        "agents": agents,
    }


def grid_scenario(n: int, *, dissemination: str, seed: int = 0) -> Scenario:
    """:func:`grid_scenario_dict`, validated."""
    return parse_scenario(grid_scenario_dict(n, dissemination=dissemination, seed=seed), source=f"grid{n}")


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.match(key) else json.dumps(key)


def _toml_value(value: Any, *, where: str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{where}: TOML has no {value!r} here")
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # JSON string escapes are valid TOML basic strings
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v, where=f"{where}[{i}]") for i, v in enumerate(value)) + "]"
    raise TypeError(f"{where}: cannot write a {type(value).__name__} as TOML")


def _is_table_array(value: Any) -> bool:
    return isinstance(value, (list, tuple)) and bool(value) and all(isinstance(v, Mapping) for v in value)


def to_toml(data: Mapping[str, Any], *, _prefix: str = "") -> str:
    """Write a dict of scalars, arrays, tables and arrays of tables as TOML (no nulls)."""
    lines: list[str] = []
    for key, value in data.items():
        if not isinstance(value, Mapping) and not _is_table_array(value):
            lines.append(f"{_toml_key(key)} = {_toml_value(value, where=_prefix + key)}")
    for key, value in data.items():
        name = _prefix + _toml_key(key)
        if isinstance(value, Mapping):
            lines += ["", f"[{name}]", to_toml(value, _prefix=name + ".").rstrip("\n")]
        elif _is_table_array(value):
            for item in value:
                lines += ["", f"[[{name}]]", to_toml(item, _prefix=name + ".").rstrip("\n")]
    return "\n".join(lines).lstrip("\n") + "\n"


def write_scenario(data: Mapping[str, Any], path: Path) -> Scenario:
    """Write ``data`` as a TOML scenario file and check that it reads back the same."""
    path.write_text(to_toml(data), encoding="utf-8")
    expected = parse_scenario(dict(data), source=str(path))
    loaded = load_scenario(path)
    if loaded != expected:
        raise BenchFleetError(f"{path}: the TOML written does not read back as the scenario given")
    return loaded


# ---------------------------------------------------------------- memory
def _proc_kb(pid: int, file: str, field: str) -> int | None:
    """The ``field:`` line of ``/proc/PID/file``, in kB; None if the process is gone (or a zombie)."""
    try:
        with open(f"/proc/{pid}/{file}", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith(field):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


def _vmrss_kb(pid: int) -> int | None:
    return _proc_kb(pid, "status", "VmRSS:")


def _pss_kb(pid: int) -> int | None:
    """Proportional set size: each shared page counted once over the processes sharing it."""
    return _proc_kb(pid, "smaps_rollup", "Pss:")


class RssSampler(threading.Thread):
    """Samples the summed VmRSS of a run's processes every ``period`` s; keeps the peak.

    VmRSS counts a page shared by many processes (the agents forked from one zygote
    share the imported modules) in each of them; the summed PSS, which counts it once,
    is sampled every ``pss_every`` samples (reading smaps costs 0.2-0.5 ms a process).

    The pids come from ``run_json`` (the launcher writes it after the world starts and again
    once every agent has; it is re-read when it changes);
    the sampler waits for it. ``host`` is sampled apart (this process: the router).
    """

    def __init__(
        self, run_json: Path, *, period: float = SAMPLE_EVERY_S, host: int | None = None, pss_every: int = 5
    ) -> None:
        super().__init__(name="rss-sampler", daemon=True)
        self.run_json, self.period, self.host, self.pss_every = run_json, period, host, pss_every
        self.stop = threading.Event()
        self.peak_kb = 0
        self.pss_peak_kb = 0
        self.peak_procs = 0
        self.host_peak_kb = 0
        self.samples = 0
        self.pids: dict[str, int] = {}
        self.each_peak_kb: dict[str, int] = {}  # name (world, agent-N) -> its own peak

    def _stamp(self) -> int | None:
        try:
            return self.run_json.stat().st_mtime_ns
        except OSError:
            return None

    def _read_pids(self) -> dict[str, int]:
        while not self.stop.is_set():
            try:
                pids = json.loads(self.run_json.read_text(encoding="utf-8"))["pids"]
                return {str(name): int(pid) for name, pid in pids.items()}
            except (OSError, ValueError, KeyError):
                self.stop.wait(0.02)  # not there yet, or half written
        return {}

    def run(self) -> None:
        self.pids = self._read_pids()
        seen = self._stamp()
        while not self.stop.is_set():
            fresh = False
            if (stamp := self._stamp()) != seen:  # the launcher rewrites it: the world first, then everyone
                seen, self.pids, fresh = stamp, self._read_pids(), True
            sizes = {name: kb for name, pid in self.pids.items() if (kb := _vmrss_kb(pid)) is not None}
            for name, kb in sizes.items():
                self.each_peak_kb[name] = max(kb, self.each_peak_kb.get(name, 0))
            if sum(sizes.values()) > self.peak_kb:
                self.peak_kb, self.peak_procs = sum(sizes.values()), len(sizes)
            if self.host is not None:
                self.host_peak_kb = max(self.host_peak_kb, _vmrss_kb(self.host) or 0)
            if fresh or self.samples % self.pss_every == 0:  # and at once when the pids change (short runs)
                pss = sum(kb for pid in self.pids.values() if (kb := _pss_kb(pid)) is not None)
                self.pss_peak_kb = max(self.pss_peak_kb, pss)
            self.samples += 1
            self.stop.wait(self.period)


# ---------------------------------------------------------------- the runs
def _rounds(record: Mapping[str, Any]) -> int:
    """Rounds of stops, k = 0..N (plus the final approach's arrival when t_f > 0)."""
    sch = record["schedule"]
    return int(sch["n_waypoints"]) + 1 + (1 if sch["t_f"] > 0 else 0)


def _tail(path: Path, lines: int = 8) -> str:
    try:
        return "\n".join(path.read_text(encoding="utf-8", errors="replace").splitlines()[-lines:])
    except OSError:
        return f"({path} missing)"


def _work(record: Mapping[str, Any], rounds: int) -> dict[str, Any]:
    """The run's work from its record (the same over Zenoh and in process): steps, batches, frames, bytes."""
    mission, radio = record["mission"], record["radio"]
    return {
        "steps": mission["steps"], "batches": mission["batches"],
        "frames_rx": radio["frames_rx"], "bytes_rx": radio["bytes_rx"],
        "frames_tx": radio["frames_tx"], "frames_per_stop": radio["frames_tx"] / rounds,
    }


def _child(role: str, n: int, *, dissemination: str, extra: Sequence[str] = ()) -> dict[str, Any]:
    """Run this module with ``--role`` in a fresh interpreter; return the JSON it prints last."""
    cmd = [sys.executable, "-m", "bench.bench_fleet", "--role", role, "--sizes", str(n),
           "--dissemination", dissemination, *extra]  # fmt: skip
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    if proc.returncode != 0 or not proc.stdout.strip():
        raise BenchFleetError(f"{' '.join(cmd)} exited with code {proc.returncode}:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def measure_zenoh(
    n: int, *, dissemination: str, work_dir: Path, startup_timeout: float, router: str = "world", spawn: str = "auto",
    per_process: int = 1,
) -> dict[str, Any]:
    """One run of the grid mission as processes over Zenoh, launched from a fresh interpreter.

    The launcher (and the router it hosts) runs in the child, so its peak RSS is
    this run's alone. Once the child is gone, the run's processes are looked for
    again: none may be left.
    """
    fig = _child("zenoh", n, dissemination=dissemination,
                 extra=["--work-dir", str(work_dir), "--startup-timeout", f"{startup_timeout:g}",
                        "--router", router, "--spawn", spawn, "--agents-per-process", str(per_process)])  # fmt: skip
    run_info = json.loads((Path(fig["run_dir"]) / "run.json").read_text(encoding="utf-8"))
    fig["leftover_pids"] = sorted(
        set(fig["leftover_pids"]) | set(leftover_processes(run_info["pids"].values(), marker=run_info["fleet"]))
    )
    return fig


def _zenoh_child(
    n: int, *, dissemination: str, work_dir: Path, startup_timeout: float, router: str, spawn: str, per_process: int = 1,
) -> None:
    from auvfleet.launcher import LaunchOptions, launch

    toml_path = work_dir / f"grid{n}-{dissemination}.toml"
    scenario = write_scenario(grid_scenario_dict(n, dissemination=dissemination), toml_path)
    run_dir = work_dir / f"zenoh-{n}-{dissemination}" if per_process == 1 else work_dir / f"zenoh-{n}-{dissemination}-k{per_process}"
    sampler = RssSampler(run_dir / "run.json", host=os.getpid())
    sampler.start()
    t0 = time.perf_counter()
    try:
        record = launch(
            scenario,
            LaunchOptions(scenario_path=toml_path, out_dir=run_dir, startup_timeout=startup_timeout, router=router,
                          spawn=spawn, agents_per_process=per_process),
            say=lambda _text: None,
        )
    finally:
        sampler.stop.set()
        sampler.join()
    wall = time.perf_counter() - t0
    # the CPU of the whole run: this launcher and every process it reaped (the world, the forked agents)
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_all = me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime
    run_info = json.loads((run_dir / "run.json").read_text(encoding="utf-8"))
    left = leftover_processes(run_info["pids"].values(), marker=run_info["fleet"])
    rounds = _rounds(record)
    complete = bool(record.get("complete"))
    fig: dict[str, Any] = {
        "n": n, "dissemination": dissemination, "router": router, "spawn": run_info.get("spawn", spawn),
        "per_process": per_process, "cpu_s": cpu_all, "load_after": load_average(),
        "complete": complete, "aborted": record.get("aborted"),
        "run_dir": str(run_dir), "wall_s": wall, "startup_s": record.get("startup_s"),
        "mission_s": record.get("mission_s"), "rounds": rounds, "world_cpu_s": record.get("world_cpu_s"),
        **_work(record, rounds),
        "stop_ms": record["mission_s"] * 1e3 / rounds if record.get("mission_s") else None,
        "rss_peak_mb": sampler.peak_kb / 1024, "rss_procs": sampler.peak_procs, "processes": len(sampler.pids),
        "pss_peak_mb": sampler.pss_peak_kb / 1024,
        "host_rss_peak_mb": sampler.host_peak_kb / 1024, "rss_samples": sampler.samples,
        "world_rss_peak_mb": sampler.each_peak_kb.get("world", 0) / 1024,
        "agent_rss_peak_mb": max((kb for name, kb in sampler.each_peak_kb.items() if name != "world"), default=0) / 1024,
        "leftover_pids": left,
        # CPU over each forked agent's life (the launcher reaps them: wait4), start-up included
        "agents_cpu_s": sum(p["cpu_s"] for name, p in record.get("processes", {}).items()
                            if name != "world" and "cpu_s" in p) or None,
        "agent_cpu": agent_cpu_split(run_dir),  # the agents' own split, from their logs
        "digest": record_digest(record),
    }
    if not complete:
        fig["world_log_tail"] = _tail(run_dir / "world.log")
    print(json.dumps(fig))


#: what a step carries besides its frames (msgpack envelope, fix, timers), for the floor's payload
STEP_ENVELOPE_B = 120


def measure_floor(n: int, runs: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """The transport floor (bench.bench_echo) of ``n`` processes for each Zenoh run of that size.

    Each run's own mean batch (steps / batches) and mean step size (its frames' bytes per
    step plus STEP_ENVELOPE_B) are timed on one set of ``n`` echo processes. Keyed by
    dissemination.
    """
    from bench.bench_echo import echo_floor

    configs = [
        (max(1.0, r["steps"] / max(1, r["batches"])), int(r["bytes_rx"] / max(1, r["steps"])) + STEP_ENVELOPE_B)
        for r in runs
    ]
    try:
        figs = echo_floor(n, configs=configs)
    except (RuntimeError, ValueError) as exc:
        raise BenchFleetError(f"transport floor of {n} processes: {exc}") from None
    return {r["dissemination"]: fig for r, fig in zip(runs, figs)}


def measure_inproc(n: int, *, dissemination: str) -> dict[str, Any]:
    """The grid mission with run_inproc in a fresh child interpreter (for a clean peak RSS)."""
    fig = _child("inproc", n, dissemination=dissemination)
    if not fig["complete"]:
        raise BenchFleetError(f"the in-process run of {n} agents ({dissemination}) did not complete")
    return fig


def _inproc_child(n: int, *, dissemination: str) -> None:
    from auvfleet.engine import run_inproc

    run_inproc(grid_scenario(2, dissemination=dissemination))  # first-call costs out of the timing
    record = run_inproc(grid_scenario(n, dissemination=dissemination))
    rounds = _rounds(record)
    print(json.dumps({
        "n": n, "dissemination": dissemination, "complete": bool(record["complete"]),
        "wall_s": record["wall_s"], "rounds": rounds, "stop_ms": record.get("mission_s", record["wall_s"]) * 1e3 / rounds,
        "leader_stops": len(record["agents"]["1"]["stops"]),
        "digest": record_digest(record),
        **_work(record, rounds),
        "rss_peak_mb": _vmhwm_kb() / 1024,
        # ru_maxrss also counts the parent's high-water mark, which Linux carries over
        # fork/exec (the launcher above grows large): shown for reference only.
        "ru_maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,  # Linux: kB
    }))


def record_digest(record: Mapping[str, Any]) -> str:
    """A hash of the record's comparable part (auvfleet.world.record.comparable): equal digests, equal records."""
    import hashlib

    from auvfleet.world.record import comparable

    return hashlib.sha256(json.dumps(comparable(dict(record)), sort_keys=True, default=str).encode()).hexdigest()[:16]


def _vmhwm_kb() -> int:
    """This process's peak RSS since exec (VmHWM of its own address space)."""
    with open("/proc/self/status", encoding="ascii", errors="replace") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    raise BenchFleetError("/proc/self/status has no VmHWM line")


def median_run(figs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Of repeated runs of one configuration, the one of median per-stop cost, with every run's cost.

    ``stop_ms_runs`` keeps each repeat's per-stop cost in order, so growth can be formed
    within a repeat (:func:`growth_ranges`); a run without a cost counts as the highest.
    """
    ranked = sorted(figs, key=lambda f: (f.get("stop_ms") is None, f.get("stop_ms") or 0.0))
    chosen = dict(ranked[(len(ranked) - 1) // 2])
    chosen["stop_ms_runs"] = [f.get("stop_ms") for f in figs]
    return chosen


def growth_ranges(runs_a: Sequence[float | None], runs_b: Sequence[float | None], a: int, b: int) -> list[float]:
    """(c_b / c_a) / (b / a) within each repeat (repeat i of size a against repeat i of size b)."""
    return [(cb / ca) / (b / a) for ca, cb in zip(runs_a, runs_b) if ca and cb]


def growth_ratios(per_stop: Mapping[int, float]) -> list[tuple[int, int, float]]:
    """(a, b, (c_b / c_a) / (b / a)) for consecutive sizes a < b: <= 1 is no worse than linear."""
    sizes = sorted(per_stop)
    return [(a, b, (per_stop[b] / per_stop[a]) / (b / a)) for a, b in zip(sizes, sizes[1:])]


# ---------------------------------------------------------------- report
def _f(value: Any, spec: str, width: int) -> str:
    return f"{'-':>{width}s}" if value is None else f"{value:{width}{spec}}"


def _print_report(
    zenoh: dict[tuple[int, str], dict[str, Any]], inproc: dict[tuple[int, str], dict[str, Any]],
    *, sizes: Sequence[int], zenoh_diss: Sequence[str], load: str,
) -> bool:
    print(
        f"grid formations, spacing {SPACING_M:g} m, radio range {RADIO_RANGE_M:g} m, 20 waypoints = 21 rounds; "
        f"{os.cpu_count()} CPUs, load average {load} (after: {load_average()})"
    )
    if zenoh:
        first = next(iter(zenoh.values()))
        host, spawn = first.get("router", "world"), first.get("spawn", "fork")
        print(f"\nover Zenoh (one process per agent + world; router in the {host}; agents started by {spawn}):")
        print(f"  {'agents':>6s} {'dissem.':>9s} {'complete':>8s} {'start-up s':>10s} {'mission s':>9s} "
              f"{'ms/stop':>8s} {'world CPU %':>11s} {'inproc ms/stop':>14s} {'zenoh/inproc':>12s} {'RSS MB (procs)':>16s} "
              f"{'PSS MB':>7s} {'MB/proc':>7s} {'world MB':>8s} {'max agent MB':>12s} {'launcher MB':>11s} {'left':>4s}")  # fmt: skip
        for (n, d), z in sorted(zenoh.items()):
            ip = inproc.get((n, d))
            ratio = z["stop_ms"] / ip["stop_ms"] if ip and z["stop_ms"] else None
            per_proc = z["rss_peak_mb"] / z["rss_procs"] if z["rss_procs"] else None
            cpu = 100 * z["world_cpu_s"] / z["mission_s"] if z.get("world_cpu_s") is not None and z["mission_s"] else None
            print(
                f"  {n:6d} {d:>9s} {str(z['complete']):>8s} {_f(z['startup_s'], '.2f', 10)} "
                f"{_f(z['mission_s'], '.2f', 9)} {_f(z['stop_ms'], '.1f', 8)} {_f(cpu, '.0f', 11)} "
                f"{_f(ip['stop_ms'] if ip else None, '.1f', 14)} {_f(ratio, '.2f', 12)} "
                f"{z['rss_peak_mb']:9.0f} ({z['rss_procs']:3d}) {_f(z.get('pss_peak_mb'), '.0f', 7)} "
                f"{_f(per_proc, '.1f', 7)} "
                f"{z['world_rss_peak_mb']:8.0f} {z['agent_rss_peak_mb']:12.0f} {z['host_rss_peak_mb']:11.0f} {len(z['leftover_pids']):4d}"
            )
    if inproc:
        diss = sorted({d for _, d in inproc}, key=DISSEMINATIONS.index)
        print("\nin process (run_inproc in a fresh interpreter; frames are the same over Zenoh):")
        head = "".join(f" {d + ' ms/stop':>18s} {'frames/stop':>11s} {'RSS MB':>6s}" for d in diss)
        print(f"  {'agents':>6s}{head}")
        for n in sizes:
            row = ""
            for d in diss:
                ip = inproc.get((n, d)) or {}
                row += (
                    f" {_f(ip.get('stop_ms'), '.2f', 18)} {_f(ip.get('frames_per_stop'), '.1f', 11)}"
                    f" {_f(ip.get('rss_peak_mb'), '.0f', 6)}"
                )
            print(f"  {n:6d}{row}")
    _print_work(zenoh, inproc, sizes=sizes)
    print("\ngrowth of the per-stop cost, (c_b / c_a) / (b / a); <= 1 is no worse than linear"
          " (with --repeat: of the median runs, and its range within the repeats):")
    linear_ok = True
    if len(sizes) < 2:
        print("  (needs two sizes or more)")
    for label, table, keys in (
        [("zenoh " + d, zenoh, [(n, d) for n in sizes]) for d in zenoh_diss]
        + [("in-process " + d, inproc, [(n, d) for n in sizes]) for d in DISSEMINATIONS]
    ):
        per_stop = {n: table[(n, d)]["stop_ms"] for (n, d) in keys if (n, d) in table and table[(n, d)]["stop_ms"]}
        if len(per_stop) < 2:
            continue
        ratios = growth_ratios(per_stop)
        d = label.split()[-1]

        def spread(a: int, b: int) -> str:
            within = growth_ranges(table[(a, d)].get("stop_ms_runs", []), table[(b, d)].get("stop_ms_runs", []), a, b)
            return f" ({min(within):.2f}-{max(within):.2f} over {len(within)} repeats)" if len(within) > 1 else ""

        print(f"  {label:24s} " + "   ".join(f"{b}/{a}: {r:6.2f}{spread(a, b)}" for a, b, r in ratios))
        if label.startswith("zenoh"):
            linear_ok &= all(r <= 1.0 for _, _, r in ratios)
    print("\ntargets:" if zenoh else "\ntargets: need --transport zenoh or both")
    ok = True
    big = max(sizes)
    for d in zenoh_diss:
        z = zenoh.get((big, d))
        if z is None:
            continue
        done = z["complete"] and z["processes"] == big + 1
        ok &= done
        print(f"  {big} agent processes complete the 20-stop mission ({d}): "
              f"{'holds' if done else 'MISSED'} ({z['processes']} processes, complete={z['complete']}, "
              f"aborted={z['aborted']})")  # fmt: skip
    if zenoh:
        print(f"  per-stop cost over Zenoh grows no worse than linearly: {'holds' if linear_ok else 'MISSED'}")
        ok &= linear_ok
        left = sorted({p for z in zenoh.values() for p in z["leftover_pids"]})
        print(f"  every process gone after each run: {'yes' if not left else f'NO, still alive: {left}'}")
    for z in zenoh.values():
        if not z["complete"]:
            print(f"\nrun of {z['n']} agents ({z['dissemination']}) incomplete: {z['aborted']}\n"
                  f"  logs kept in {z['run_dir']}; world.log ends:\n{z['world_log_tail']}")  # fmt: skip
    return ok


def _us_per_step(fig: Mapping[str, Any] | None) -> float | None:
    """The cost of one step (us): the per-stop cost over the steps of a stop."""
    if not fig or not fig.get("stop_ms") or not fig.get("steps"):
        return None
    return fig["stop_ms"] * 1e3 * fig["rounds"] / fig["steps"]


def mean_degree(n: int) -> float:
    """Links per agent of the bench's nominal formation graph at the radio range (2 |E| / n).

    Flooding's work per agent follows it: every broadcast is heard by each neighbour.
    On a grid it grows towards 8 as the share of agents on the edge falls.
    """
    from auvfleet.agents.formation.graph import range_adjacency

    if n < 2:
        return 0.0
    adj = range_adjacency(grid_formation(n, spacing=SPACING_M), radio_range=RADIO_RANGE_M)
    return float(adj.sum()) / n


def _print_work(
    zenoh: dict[tuple[int, str], dict[str, Any]], inproc: dict[tuple[int, str], dict[str, Any]], *, sizes: Sequence[int]
) -> None:
    """Where the per-stop cost goes: steps (ack round trips) per agent and stop, and the cost of one step."""
    keys = sorted(set(zenoh) | set(inproc), key=lambda k: (DISSEMINATIONS.index(k[1]), k[0]))
    if not keys:
        return
    print("\nwork per stop (the same over Zenoh and in process): steps are world -> agent -> ack round trips")
    print(f"  {'dissem.':>9s} {'agents':>6s} {'links/agent':>11s} {'steps/agent':>11s} {'batches':>7s} "
          f"{'frames rx/agent':>15s} {'KB rx/agent':>11s} {'zenoh us/step':>13s} {'floor us/step':>13s} "
          f"{'inproc us/step':>14s} {'agent CPU us/step: core':>23s} {'outside':>7s}")  # fmt: skip
    for n, d in keys:
        fig = inproc.get((n, d)) or zenoh.get((n, d)) or {}
        rounds = fig.get("rounds")
        if not rounds or fig.get("steps") is None:
            continue
        z, ip = zenoh.get((n, d)), inproc.get((n, d))
        print(
            f"  {d:>9s} {n:6d} {mean_degree(n):11.2f} {fig['steps'] / rounds / n:11.2f} {fig['batches'] / rounds:7.1f} "
            f"{fig['frames_rx'] / rounds / n:15.2f} {_f(fig.get('bytes_rx', 0) / rounds / n / 1e3, '.2f', 11)} "
            f"{_f(_us_per_step(z), '.0f', 13)} {_f(((z or {}).get('floor') or {}).get('us_per_step'), '.0f', 13)} "
            f"{_f(_us_per_step(ip), '.0f', 14)} "
            f"{_f(((z or {}).get('agent_cpu') or {}).get('core_us_per_step'), '.0f', 23)} "
            f"{_f(((z or {}).get('agent_cpu') or {}).get('outside_us_per_step'), '.0f', 7)}"
        )
    # the growth of the per-stop cost splits exactly into steps per agent x cost per step
    print("  growth split, (c_b / c_a) / (b / a) = (steps per agent b / a) x (cost per step b / a):")
    for label, table in (("zenoh", zenoh), ("in-process", inproc)):
        for d in DISSEMINATIONS:
            have = [n for n in sorted(sizes) if (n, d) in table and table[(n, d)].get("steps") and table[(n, d)]["stop_ms"]]
            parts = []
            for a, b in zip(have, have[1:]):
                fa, fb = table[(a, d)], table[(b, d)]
                steps = (fb["steps"] / fb["rounds"] / b) / (fa["steps"] / fa["rounds"] / a)
                cost = _us_per_step(fb) / _us_per_step(fa)
                parts.append(f"{b}/{a}: {steps:.2f} x {cost:.2f} = {steps * cost:.2f}")
            if parts:
                print(f"    {label + ' ' + d:24s} " + "   ".join(parts))
    _print_floor_split(zenoh, sizes=sizes)


_CPU_LINE = re.compile(
    r"cpu: ([\d.]+) s to the first step; ([\d.]+) s from it over (\d+) steps.*?([\d.]+) s of it in the core"
)


def agent_cpu_split(run_dir: Path) -> dict[str, Any] | None:
    """The agents' own CPU split, summed over their ``agent-N.log`` last words (auvfleet.agents.shell).

    ``core_us_per_step`` is the main thread inside the core's steps, ``outside_us_per_step``
    everything else the process spent after its first step (the Zenoh session and its
    callback thread, the inbox, publishing the ack), per step; None without any such line.
    """
    start = mission = core = 0.0
    steps = agents = 0
    # (a pack's process CPU is in its own pack-J.log; its agents' logs say only their cores')
    for log in sorted([*run_dir.glob("agent-*.log"), *run_dir.glob("pack-*.log")]):
        hits = _CPU_LINE.findall(log.read_text(encoding="utf-8", errors="replace"))
        if hits:
            a, b, n, c = hits[-1]
            start, mission, steps, core, agents = start + float(a), mission + float(b), steps + int(n), core + float(c), agents + 1
    if not agents or not steps:
        return None
    return {
        "agents": agents, "start_cpu_s": start, "mission_cpu_s": mission, "steps": steps,
        "core_us_per_step": core / steps * 1e6, "outside_us_per_step": (mission - core) / steps * 1e6,
    }


def above_floor_ms(fig: Mapping[str, Any]) -> float | None:
    """A Zenoh run's per-stop cost above its transport floor: stop_ms - floor us/step x steps per stop."""
    floor = fig.get("floor")
    if not floor or not fig.get("stop_ms") or not fig.get("steps"):
        return None
    return fig["stop_ms"] - floor["us_per_step"] * 1e-3 * fig["steps"] / fig["rounds"]


def growth_if_linear_above_floor(fa: Mapping[str, Any], fb: Mapping[str, Any], a: int, b: int) -> float | None:
    """The growth a to b agents if the cost above the floor grew exactly linearly: the floor's share alone.

    (floor_b + above_a x b / a) / (c_a x b / a): what the machine's transport floor
    makes of a fleet whose own work is exactly linear.
    """
    above_a, above_b = above_floor_ms(fa), above_floor_ms(fb)
    if above_a is None or above_b is None:
        return None
    floor_b = fb["stop_ms"] - above_b
    return (floor_b + above_a * b / a) / (fa["stop_ms"] * b / a)


def _print_floor_split(zenoh: dict[tuple[int, str], dict[str, Any]], *, sizes: Sequence[int]) -> None:
    """The Zenoh per-stop growth split into the floor's (N echo processes) and the rest (auvfleet's work)."""
    rows = []
    for d in DISSEMINATIONS:
        have = [n for n in sorted(sizes) if above_floor_ms(zenoh.get((n, d), {})) is not None]
        for a, b in zip(have, have[1:]):
            fa, fb = zenoh[(a, d)], zenoh[(b, d)]
            floor_a = fa["stop_ms"] - above_floor_ms(fa)
            floor_b = fb["stop_ms"] - above_floor_ms(fb)
            rows.append(
                f"    zenoh {d:18s} {b}/{a}: whole {fb['stop_ms'] / fa['stop_ms'] / (b / a):.2f}, "
                f"floor {floor_b / floor_a / (b / a):.2f} (echo us/step {fa['floor']['us_per_step']:.0f} -> "
                f"{fb['floor']['us_per_step']:.0f}), above the floor {above_floor_ms(fb) / above_floor_ms(fa) / (b / a):.2f}; "
                f"whole if the part above were linear {growth_if_linear_above_floor(fa, fb, a, b):.2f}"
            )
    if rows:
        print("  growth split at the transport floor, (c_b / c_a) / (b / a) of: the whole per-stop cost, the floor's part"
              "\n  (the same steps through as many echo processes doing nothing) and the part above it:")
        print("\n".join(rows))


# ---------------------------------------------------------------- packed agents (--agents-per-process)
def measure_packs(
    sizes: Sequence[int], per_process: Sequence[int], *, dissemination: str, work_dir: Path, startup_timeout: float,
    router: str, spawn: str, inproc: bool, max_processes: int,
) -> tuple[list[dict[str, Any]], dict[int, dict[str, Any]]]:
    """Every size with every K (agents per process) over Zenoh, and each size in process (its record's digest).

    A configuration of more than ``max_processes`` agent processes is not run (a row says so);
    one that fails is a row with its error, and the next is run.
    """
    rows: list[dict[str, Any]] = []
    ref: dict[int, dict[str, Any]] = {}
    for n in sizes:
        if inproc:
            print(f"[{time.strftime('%H:%M:%S')}] in-process: {n} agents, {dissemination}", file=sys.stderr, flush=True)
            ref[n] = measure_inproc(n, dissemination=dissemination)
        for k in per_process:
            procs = -(-n // k)
            if procs > max_processes:
                rows.append({"n": n, "per_process": k, "skipped": f"{procs} agent processes > --max-processes {max_processes}"})
                continue
            print(f"[{time.strftime('%H:%M:%S')}] zenoh: {n} agents, {k} a process ({procs} processes), {dissemination} "
                  f"(load {load_average()})", file=sys.stderr, flush=True)  # fmt: skip
            try:
                rows.append(measure_zenoh(n, dissemination=dissemination, work_dir=work_dir, startup_timeout=startup_timeout,
                                          router=router, spawn=spawn, per_process=k))
            except BenchFleetError as exc:
                rows.append({"n": n, "per_process": k, "failed": str(exc)[-400:]})
    return rows, ref


def _print_packs(rows: Sequence[Mapping[str, Any]], ref: Mapping[int, Mapping[str, Any]], *, load: str) -> bool:
    print(f"grid formations, spacing {SPACING_M:g} m, radio range {RADIO_RANGE_M:g} m, 20 waypoints = 21 rounds; "
          f"{os.cpu_count()} CPUs, load average {load} before (each row: the 1-min load after its run)")
    print("\nover Zenoh, K agents per process (auvfleet.agents.pack; K = 1: a process each); CPU: every process of the run")
    print(f"  {'agents':>6s} {'K':>4s} {'procs':>5s} {'complete':>8s} {'start-up s':>10s} {'mission s':>9s} "
          f"{'ms/stop':>8s} {'inproc ms/stop':>14s} {'PSS MB':>7s} {'RSS MB':>7s} {'wall s':>7s} {'CPU s':>7s} "
          f"{'world CPU s':>11s} {'= inproc':>8s} {'left':>4s} {'load after':>10s}")  # fmt: skip
    ok = True
    for r in rows:
        n, k = r["n"], r["per_process"]
        if "skipped" in r or "failed" in r:
            print(f"  {n:6d} {k:4d} {'':5s} {'-':>8s}  {'skipped: ' + r['skipped'] if 'skipped' in r else 'FAILED: ' + r['failed']}")
            ok &= "skipped" in r
            continue
        ip = ref.get(n) or {}
        same = None if not ip else r.get("digest") == ip.get("digest")
        ok &= bool(r["complete"]) and same is not False and not r["leftover_pids"]
        print(
            f"  {n:6d} {k:4d} {r['processes'] - 1:5d} {str(r['complete']):>8s} {_f(r['startup_s'], '.2f', 10)} "
            f"{_f(r['mission_s'], '.2f', 9)} {_f(r['stop_ms'], '.1f', 8)} {_f(ip.get('stop_ms'), '.1f', 14)} "
            f"{_f(r.get('pss_peak_mb'), '.0f', 7)} {r['rss_peak_mb']:7.0f} {r['wall_s']:7.1f} {_f(r.get('cpu_s'), '.1f', 7)} "
            f"{_f(r.get('world_cpu_s'), '.1f', 11)} {'-' if same is None else ('yes' if same else 'NO'):>8s} "
            f"{len(r['leftover_pids']):4d} {r.get('load_after', ''):>10s}"
        )
    big = max(r["n"] for r in rows)
    done = [r for r in rows if r["n"] == big and r.get("complete")]
    if done:
        best = min(done, key=lambda r: r.get("pss_peak_mb") or math.inf)
        pss_ok, up_ok = best["pss_peak_mb"] <= 8192, (best["startup_s"] or math.inf) <= 30
        print(f"\ntargets at {big} agents (K = {best['per_process']}): PSS <= 8 GB: {'holds' if pss_ok else 'MISSED'} "
              f"({best['pss_peak_mb']:.0f} MB); start-up <= 30 s: {'holds' if up_ok else 'MISSED'} "
              f"({best['startup_s']:.1f} s)")
        ok &= pss_ok and up_ok
    else:
        print(f"\ntargets at {big} agents: MISSED (no run completed)")
        ok = False
    return ok


def main(
    *, sizes: Sequence[int], transport: str, zenoh_diss: Sequence[str], startup_timeout: float,
    keep: bool, as_json: bool, strict: bool, router: str = "world", floor: bool = True, repeat: int = 1,
    spawn: str = "auto", per_process: Sequence[int] = (1,), max_processes: int = 10_000,
) -> int:
    load = load_average()
    if tuple(per_process) != (1,):
        work_dir = Path(tempfile.mkdtemp(prefix="bench_fleet_"))
        rows, ref = measure_packs(sizes, per_process, dissemination=zenoh_diss[0], work_dir=work_dir,
                                  startup_timeout=startup_timeout, router=router, spawn=spawn,
                                  inproc=transport == "both", max_processes=max_processes)
        if as_json:
            print(json.dumps({"sizes": list(sizes), "load": load, "cpus": os.cpu_count(), "packs": rows,
                              "inproc": list(ref.values())}))
            ok = True
        else:
            ok = _print_packs(rows, ref, load=load)
        if keep or not ok:
            print(f"\nrun directories kept in {work_dir}", file=sys.stderr)
        else:
            shutil.rmtree(work_dir, ignore_errors=True)
        return 1 if strict and not ok else 0
    work_dir = Path(tempfile.mkdtemp(prefix="bench_fleet_"))
    runs: dict[tuple[int, str], list[dict[str, Any]]] = {}
    inruns: dict[tuple[int, str], list[dict[str, Any]]] = {}
    for rep in range(repeat):
        label = f" (repeat {rep + 1} of {repeat})" if repeat > 1 else ""
        (work_dir / f"r{rep}").mkdir(exist_ok=True)
        for n in sizes:
            if transport in ("zenoh", "both"):
                for d in zenoh_diss:
                    print(f"[{time.strftime('%H:%M:%S')}] zenoh: {n} agents, {d}{label} (load {load_average()})",
                          file=sys.stderr, flush=True)  # fmt: skip
                    runs.setdefault((n, d), []).append(measure_zenoh(
                        n, dissemination=d, work_dir=work_dir / f"r{rep}", startup_timeout=startup_timeout,
                        router=router, spawn=spawn,
                    ))  # fmt: skip
                if floor:
                    print(f"[{time.strftime('%H:%M:%S')}] transport floor: {n} echo processes{label}",
                          file=sys.stderr, flush=True)  # fmt: skip
                    for d, fig in measure_floor(n, [runs[(n, d)][-1] for d in zenoh_diss]).items():
                        runs[(n, d)][-1]["floor"] = fig
            if transport in ("inproc", "both"):
                for d in DISSEMINATIONS:
                    print(f"[{time.strftime('%H:%M:%S')}] in-process: {n} agents, {d}{label}", file=sys.stderr, flush=True)
                    inruns.setdefault((n, d), []).append(measure_inproc(n, dissemination=d))
    zenoh = {key: median_run(figs) for key, figs in runs.items()}
    inproc = {key: median_run(figs) for key, figs in inruns.items()}
    if as_json:
        ok = True
        print(json.dumps({
            "sizes": list(sizes), "load": load, "cpus": os.cpu_count(),
            "zenoh": [v for _, v in sorted(zenoh.items())], "inproc": [v for _, v in sorted(inproc.items())],
        }))
    else:
        ok = _print_report(zenoh, inproc, sizes=sizes, zenoh_diss=zenoh_diss if zenoh else (), load=load)
    failed = any(not z["complete"] for z in zenoh.values())
    if keep or failed:
        print(f"\nrun directories kept in {work_dir}", file=sys.stderr)
    else:
        shutil.rmtree(work_dir, ignore_errors=True)
    return 1 if strict and not ok else 0


def _csv(kind: type, text: str) -> list[Any]:
    return [kind(part) for part in text.split(",") if part.strip()]


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="5,25,100", help="agent counts, comma-separated")
    ap.add_argument("--transport", choices=["zenoh", "inproc", "both"], default="both")
    ap.add_argument("--zenoh-dissemination", default="broadcast",
                    help=f"disseminations to run over Zenoh, comma-separated ({', '.join(DISSEMINATIONS)})")
    ap.add_argument("--startup-timeout", type=float, default=240.0, help="seconds for all agents to come up")
    ap.add_argument("--router", choices=["world", "launcher"], default="world",
                    help="who hosts the Zenoh router over Zenoh (auvfleet run --router)")
    ap.add_argument("--spawn", choices=["auto", "fork", "exec"], default="auto",
                    help="how agent processes start over Zenoh (auvfleet run --spawn)")
    ap.add_argument("--agents-per-process", default="1",
                    help="K agents per process over Zenoh (auvfleet run --agents-per-process), comma-separated: "
                         "with more than K = 1, every size with every K, one table (the first --zenoh-dissemination)")
    ap.add_argument("--max-processes", type=int, default=10_000,
                    help="with --agents-per-process: skip a configuration of more agent processes than this")
    ap.add_argument("--write-scenario", type=Path, metavar="PATH",
                    help="only write the grid scenario of the first --sizes to PATH (for auvfleet run) and exit")
    ap.add_argument("--no-floor", dest="floor", action="store_false",
                    help="skip the transport floor (bench_echo) at each size over Zenoh")
    ap.add_argument("--repeat", type=int, default=1,
                    help="run every configuration this many times (interleaved); report the median run")
    ap.add_argument("--keep", action="store_true", help="keep the run directories")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--strict", action="store_true", help="exit 1 when a target is missed")
    ap.add_argument("--role", choices=["bench", "inproc", "zenoh"], default="bench", help=argparse.SUPPRESS)
    ap.add_argument("--work-dir", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--dissemination", choices=DISSEMINATIONS, default="broadcast", help=argparse.SUPPRESS)
    args = ap.parse_args()
    sizes = _csv(int, args.sizes)
    per_process = _csv(int, args.agents_per_process)
    if args.write_scenario is not None:
        write_scenario(grid_scenario_dict(sizes[0], dissemination=args.dissemination), args.write_scenario)
        print(args.write_scenario)
        sys.exit(0)
    if args.role == "inproc":
        _inproc_child(sizes[0], dissemination=args.dissemination)
        sys.exit(0)
    if args.role == "zenoh":
        _zenoh_child(sizes[0], dissemination=args.dissemination, work_dir=args.work_dir,
                     startup_timeout=args.startup_timeout, router=args.router, spawn=args.spawn,
                     per_process=per_process[0])  # fmt: skip
        sys.exit(0)
    diss = _csv(str, args.zenoh_dissemination)
    bad = [d for d in diss if d not in DISSEMINATIONS] + [str(n) for n in sizes + per_process if n < 1]
    if args.repeat < 1:
        ap.error(f"--repeat must be at least 1, got {args.repeat}")
    if bad:
        ap.error(f"not a dissemination or agent count: {', '.join(bad)}")
    try:
        sys.exit(main(sizes=sizes, transport=args.transport, zenoh_diss=diss, startup_timeout=args.startup_timeout,
                      keep=args.keep, as_json=args.json, strict=args.strict, router=args.router,
                      floor=args.floor, repeat=args.repeat, spawn=args.spawn, per_process=per_process,
                      max_processes=args.max_processes))
    except BenchFleetError as exc:
        sys.exit(f"bench_fleet: {exc}")
