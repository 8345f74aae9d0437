"""The journal's cost to the world's mission loop: events.jsonl written on the loop, or by a thread of its own.

A third arm, ``stdlib json``, is the writer on the loop with the lines encoded by the
standard library's ``json`` as before issue 24 item 7 (``encode_lines`` replaced by it for
that arm only), against orjson's (what the world writes).

An example's journal is taken batch by batch from an in-process run (what the world's
shell drains after each batch) and handed to :class:`auvfleet.world.events.EventsWriter`
twice, alternating: ``background=False`` (encoded and written on the caller, one write a
batch) and ``background=True`` (the world's: handed over, written by the writer's
thread). After each batch the loop pauses ``--gap-us`` (the world waiting for acks, the
GIL free). Printed per stop record: the time the caller spent in ``write`` (what the
mission loop pays) and the process's CPU time including the thread's (what the machine
pays), medians over the repeats with min and max, and the load average.

Run from the repository root::

    .venv/bin/python -m bench.bench_journal [--scenario examples/example3.toml] [--repeat 20] [--gap-us 200]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from auvfleet.engine import build_agents
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.core import WorldCore
from auvfleet.world import events as events_module
from auvfleet.world.events import EventsWriter, json_default

__all__ = ["journal_batches", "measure", "split", "main"]

ROOT = Path(__file__).resolve().parents[1]


def journal_batches(scenario: Path) -> tuple[list[list[dict[str, Any]]], int]:
    """The journal of one in-process run as the world's shell drains it (a list per batch), and its stop records."""
    scn = load_scenario(scenario)
    world = WorldCore(scn)
    agents = build_agents(scn, strategy=scn.strategy, dissemination=scn.dissemination)
    out = world.start()
    batches = [world.drain_journal()]
    while True:
        for i, data in out:
            if world.vehicles[i].status != "dead":
                world.on_ack(i, agents[i].on_step_bytes(data))
        batches.append(world.drain_journal())
        if world.done:
            break
        out = world.advance()
    batches.append(world.drain_journal())
    batches = [b for b in batches if b]
    return batches, sum(e["kind"] == "stop" for b in batches for e in b)


_STDLIB = json.JSONEncoder(default=json_default, check_circular=False)


def stdlib_lines(entries: list[dict[str, Any]]) -> bytes:
    """The journal's lines as the standard library's json wrote them before orjson (``", "`` and ``": "``)."""
    return "".join([_STDLIB.encode(e) + "\n" for e in entries]).encode("utf-8")


def measure(batches: list[list[dict[str, Any]]], *, background: bool, gap_s: float,
            stdlib: bool = False) -> tuple[float, float]:
    """(seconds in ``write`` on the caller, process CPU seconds incl. the writer's thread) for one run's journal."""
    folder = Path(tempfile.mkdtemp(prefix="bench_journal_"))
    kept = events_module.encode_lines
    if stdlib:
        events_module.encode_lines = stdlib_lines
    try:
        cpu0 = time.process_time()
        loop = 0.0
        with EventsWriter(folder, background=background) as events:
            for batch in batches:
                t0 = time.perf_counter()
                events.write(batch)
                loop += time.perf_counter() - t0
                time.sleep(gap_s)
        return loop, time.process_time() - cpu0
    finally:
        events_module.encode_lines = kept
        shutil.rmtree(folder, ignore_errors=True)


def split(batches: list[list[dict[str, Any]]], repeat: int) -> dict[str, list[float]]:
    """Seconds of each part of the journal's work over one run's batches, ``repeat`` times, the parts alternating.

    The parts: the lines encoded by the stdlib's json and by :func:`~auvfleet.world.events.encode_lines`
    (orjson), the ``os.write`` of each batch's lines, and the classification of one ack's
    key (``keys.classify`` and ``keys.agent_id_from_key``, the world's input check) as many
    times as there are batches' entries of kind ``actions`` (one per ack).
    """
    from auvfleet.protocol import keys

    acks = sum(e["kind"] == "actions" for b in batches for e in b)
    datas = [events_module.encode_lines(b) for b in batches]
    key = keys.ack_key("fleet", 3)
    folder = Path(tempfile.mkdtemp(prefix="bench_journal_"))

    def t_stdlib() -> None:
        for b in batches:
            stdlib_lines(b)

    def t_orjson() -> None:
        for b in batches:
            events_module.encode_lines(b)

    def t_write() -> None:
        fd = os.open(folder / "events.jsonl", os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644)
        try:
            for data in datas:
                os.write(fd, data)
        finally:
            os.close(fd)

    def t_classify() -> None:
        for _ in range(acks):
            keys.classify(key, "fleet")
            keys.agent_id_from_key(key)

    parts = {"encode, stdlib json": t_stdlib, "encode, orjson": t_orjson, "os.write": t_write,
             "classify the acks' keys": t_classify}
    out: dict[str, list[float]] = {name: [] for name in parts}
    try:
        for _ in range(repeat):
            for name, fn in parts.items():
                t0 = time.perf_counter()
                fn()
                out[name].append(time.perf_counter() - t0)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", type=Path, default=ROOT / "examples" / "example3.toml")
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--gap-us", type=float, default=200.0, help="pause after each batch (the wait for acks)")
    args = ap.parse_args()
    batches, stops = journal_batches(args.scenario)
    names = ("stdlib json", "on the loop", "writer thread")
    rows: dict[str, dict[str, list[float]]] = {n: {"loop": [], "cpu": []} for n in names}
    load = os.getloadavg()
    for r in range(args.repeat):
        for name in (names if r % 2 == 0 else names[::-1]):
            loop, cpu = measure(batches, background=name == "writer thread", gap_s=args.gap_us * 1e-6,
                                stdlib=name == "stdlib json")
            rows[name]["loop"].append(loop / stops * 1e6)
            rows[name]["cpu"].append(cpu / stops * 1e6)
    print(f"{args.scenario}: {len(batches)} batches, {stops} stop records, {args.repeat} alternating repeats, "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (after: {os.getloadavg()[0]:.2f})")
    print(f"  {'':16}{'mission loop us/stop':>28}{'process CPU us/stop':>28}")
    for name, v in rows.items():
        cells = [f"{statistics.median(x):7.1f} ({min(x):.1f}-{max(x):.1f})" for x in (v["loop"], v["cpu"])]
        print(f"  {name:16}{cells[0]:>28}{cells[1]:>28}")
    print("  the parts, back to back without pauses (us/stop):")
    for name, v in split(batches, args.repeat).items():
        x = [s / stops * 1e6 for s in v]
        print(f"    {name:26}{statistics.median(x):7.1f} ({min(x):.1f}-{max(x):.1f})")


if __name__ == "__main__":
    main()
