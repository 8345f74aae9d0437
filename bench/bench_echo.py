"""The fleet's transport floor: N echo processes stepped in batches, as the world steps agents.

One driver process is the router (as the world is its fleet's router) and N client
processes each echo every step they get, doing nothing else. The driver sends a step
to a batch of ``--batch`` of them and waits for all their acks before the next batch,
round after round, like the world's mission loop. What it measures is what Zenoh and
N Python processes on this machine cost per step with none of auvfleet's work: the
wall time per step, and the CPU per step of the echo processes and of the driver.

With ``--active K`` all N processes are started and connected but only the first K
are stepped (round robin over those K; a batch is at most K): the other N - K sit idle
with their Zenoh sessions open. Against the same K run alone and all N stepped, this
separates what the mere existence of N sessions costs per step from what cycling
through N active processes costs. The echo CPU figure is that of all N processes,
idle ones included.

bench_fleet runs it at each fleet size with that run's own batch size and step size,
so a fleet's per-step cost can be read against the floor of the same number of
processes (``--floor``): the part of the growth that is the machine's, not the code's.

Run from the repository root::

    .venv/bin/python -m bench.bench_echo --agents 25 --batch 5
    .venv/bin/python -m bench.bench_echo --agents 100 --batch 10 --payload 2400
    .venv/bin/python -m bench.bench_echo --agents 100 --active 25 --batch 5
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from contextlib import contextmanager
from typing import Any, Iterator, Sequence

from auvfleet.protocol.transport import Bus
from auvfleet.protocol.zenoh_config import free_loopback_port, loopback_endpoint, make_config

__all__ = ["echo_floor", "echo_replay", "main"]

ROOT = Path(__file__).resolve().parents[1]
_STEP, _ACK, _ALIVE = "echo/step/{}", "echo/ack/*", "echo/alive/{}"
_BYE = b""


def _echo(endpoint: str, index: int) -> None:
    """One echo process: every step back as its ack (the first 64 bytes), until an empty step."""
    with Bus(make_config(mode="client", connect=[endpoint], connect_timeout_ms=60_000)) as bus:
        bus.subscribe(_STEP.format(index), "step")
        bus.declare_token(_ALIVE.format(index))  # after subscribing: the driver's handshake
        ack = f"echo/ack/{index}"
        while (item := bus.inbox.get(timeout=60.0)) is not None and item.payload != _BYE:
            bus.publish(ack, item.payload[:64])


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (/proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def echo_floor(
    n: int,
    *,
    configs: Sequence[tuple[float, int]],
    steps: int = 2000,
    startup_timeout: float = 300.0,
    active: int | None = None,
) -> list[dict[str, Any]]:
    """Step ``n`` echo processes ``steps`` times for each (batch, payload) of ``configs``.

    Each config is timed on the same processes, one after the other: steps in batches
    of about ``batch`` (a fractional batch mixes the two nearest sizes so that the mean
    is ``batch``) carrying ``payload`` bytes. ``active`` (default ``n``): all ``n``
    processes are started and connected but only the first ``active`` are stepped,
    round robin. Returns one figure dict per config. Every process started is stopped
    before returning.
    """
    if n < 1 or steps < 1 or not configs or any(b < 1 or p < 1 for b, p in configs):
        raise ValueError(f"n and steps must be >= 1, batches and payloads >= 1 (an empty step means leave; got {n}, {steps}, {configs})")
    active = n if active is None else active
    if not 1 <= active <= n:
        raise ValueError(f"active must be between 1 and n = {n} (the processes stepped are some of those started; got {active})")
    with _echo_fleet(n, startup_timeout=startup_timeout) as (bus, procs):
        return [_timed(bus, procs, n, batch=b, payload=p, steps=steps, active=active) for b, p in configs]


@contextmanager
def _echo_fleet(n: int, *, startup_timeout: float = 300.0) -> Iterator[tuple[Bus, list[subprocess.Popen]]]:
    """Start ``n`` echo processes, clients of a router in this process; stop them all on leaving."""
    endpoint = loopback_endpoint(free_loopback_port())
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    procs: list[subprocess.Popen] = []
    with Bus(make_config(mode="router", listen=[endpoint])) as bus:
        bus.subscribe(_ACK, "ack")
        bus.watch_liveliness(_ALIVE.format("*"), "alive")
        try:
            for i in range(n):
                procs.append(subprocess.Popen(
                    [sys.executable, "-m", "bench.bench_echo", "--role", "echo", "--endpoint", endpoint, "--index", str(i)],
                    cwd=ROOT, env=env, stdin=subprocess.DEVNULL,
                ))  # fmt: skip
            up: set[str] = set()
            deadline = time.monotonic() + startup_timeout
            while len(up) < n:
                item = bus.inbox.get(timeout=max(0.1, deadline - time.monotonic()))
                if item is None or time.monotonic() > deadline:
                    raise RuntimeError(f"{n - len(up)} of {n} echo processes did not come up in {startup_timeout:g} s")
                if item.tag == "alive" and item.kind == "put":
                    up.add(item.key)
            time.sleep(0.5)  # subscriptions settled
            yield bus, procs
        finally:
            for i in range(len(procs)):
                bus.publish(_STEP.format(i), _BYE)
            for p in procs:
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(timeout=5)


def echo_replay(
    n: int, batches: Sequence[Sequence[tuple[int, int]]], *, repeats: int = 5, startup_timeout: float = 300.0
) -> list[float]:
    """Replay a mission's batches on ``n`` echo processes: the transport floor of that very mission.

    ``batches`` is the mission's sequence of batches as the world sent them, each a list
    of (process index, step size in bytes): every batch's steps are published and all
    their acks awaited before the next, as the world's mission loop does, with nothing
    computed on either side. Returns the wall time in seconds of each of ``repeats``
    replays of the whole sequence (on the same processes, one after the other).
    """
    if n < 1 or repeats < 1 or not batches:
        raise ValueError(f"n and repeats must be >= 1 and batches not empty (got {n}, {repeats}, {len(batches)})")
    bad = sorted({i for batch in batches for i, _ in batch if not 0 <= i < n})
    if bad or any(size < 1 for batch in batches for _, size in batch):
        raise ValueError(f"process indexes must be in 0..{n - 1} and sizes >= 1 (an empty step means leave); bad {bad}")
    payloads = [[(_STEP.format(i), bytes(size)) for i, size in batch] for batch in batches]
    walls: list[float] = []
    with _echo_fleet(n, startup_timeout=startup_timeout) as (bus, _procs):
        for _ in range(repeats):
            t0 = time.perf_counter()
            for batch in payloads:
                for key, data in batch:
                    bus.publish(key, data)
                got = 0
                while got < len(batch):
                    item = bus.inbox.get(timeout=30.0)
                    if item is None:
                        raise RuntimeError("an echo process stopped answering")
                    got += item.tag == "ack"
            walls.append(time.perf_counter() - t0)
    return walls


def _timed(
    bus: Bus, procs: list[subprocess.Popen], n: int, *, batch: float, payload: int, steps: int, active: int | None = None
) -> dict[str, Any]:
    """Time ``steps`` steps over the first ``active`` (default ``n``) of the ``n`` processes.

    The CPU figures cover every process in ``procs``, stepped or idle.
    """
    active = n if active is None else active
    data = bytes(payload)
    sizes: list[int] = []
    done = total = nxt = 0
    acc = 0.0
    while total < steps:  # batches of floor/ceil(batch), averaging batch
        acc += batch
        size = min(active, max(1, int(round(acc)) - done))
        done += size
        sizes.append(size)
        total += size
    cpu0 = sum(_cpu_s(p.pid) for p in procs)
    host0, t0 = time.process_time(), time.perf_counter()
    for size in sizes:
        for _ in range(size):
            bus.publish(_STEP.format(nxt), data)
            nxt = (nxt + 1) % active
        got = 0
        while got < size:
            item = bus.inbox.get(timeout=30.0)
            if item is None:
                raise RuntimeError("an echo process stopped answering")
            got += item.tag == "ack"
    wall = time.perf_counter() - t0
    host = time.process_time() - host0
    cpu = sum(_cpu_s(p.pid) for p in procs) - cpu0
    return {
        "n": n, "active": active, "batch": batch, "payload": payload, "steps": total,
        "us_per_step": wall / total * 1e6, "echo_cpu_us_per_step": cpu / total * 1e6,
        "driver_cpu_us_per_step": host / total * 1e6,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=25, help="echo processes")
    ap.add_argument("--active", type=int, help="echo processes stepped, the first K of --agents (default: all)")
    ap.add_argument("--batch", type=float, default=5.0, help="mean steps per batch")
    ap.add_argument("--payload", type=int, default=600, help="bytes per step")
    ap.add_argument("--steps", type=int, default=2000, help="steps to time")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--role", choices=["bench", "echo"], default="bench", help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    ap.add_argument("--index", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role == "echo":
        _echo(args.endpoint, args.index)
        return 0
    if args.active is not None and not 1 <= args.active <= args.agents:
        ap.error(f"--active must be between 1 and --agents ({args.agents}); got {args.active}")
    try:
        fig = echo_floor(args.agents, configs=[(args.batch, args.payload)], steps=args.steps, active=args.active)[0]
    except (ValueError, RuntimeError) as exc:
        print(f"bench_echo: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(fig))
    else:
        stepped = "" if fig["active"] == fig["n"] else f" ({fig['active']} stepped)"
        print(f"{fig['n']} echo processes{stepped}, batches of {fig['batch']:g}, {fig['payload']} B steps, {fig['steps']} steps: "
              f"{fig['us_per_step']:.0f} us per step (wall), echo CPU {fig['echo_cpu_us_per_step']:.0f} us, "
              f"driver CPU {fig['driver_cpu_us_per_step']:.0f} us per step")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
