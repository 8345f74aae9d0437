"""The units of work of a sweep (a grid point, some of its seeds, an engine) and what a worker runs for one.

A chunk is a pure function of its arguments, so it runs the same in this process, a
``spawn`` pool (:mod:`auvfleet.sweep.pool`) or on a Dask worker (:mod:`auvfleet.sweep.cluster`).
"""

from __future__ import annotations

import signal
import time
from typing import Any

from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import Scenario

from .grid import SPECIAL_NAMES, SweepPoint, SweepSpec, point_engine
from .rows import _error_row, mission_row

__all__ = []


_Task = tuple[SweepPoint, Scenario, int]


#: a unit of work: a grid point, its scenario, some of its seeds, and the engine to run them on
_Chunk = tuple[SweepPoint, Scenario, tuple[int, ...], str]


def _run_one(point: SweepPoint, scenario: Scenario, seed: int) -> dict[str, Any]:
    # One broken mission (an engine bug) must not throw away a long sweep: it becomes a row.
    try:
        record = run_inproc(scenario, seed=seed, strategy=point.strategy, dissemination=point.dissemination)
    except Exception as exc:  # noqa: BLE001 - reported in the row's error column
        return _error_row(point, seed, exc)
    return mission_row(record, point=point, seed=seed)


def _run_batch(point: SweepPoint, scenario: Scenario, seeds: tuple[int, ...]) -> list[dict[str, Any]]:
    """Rows of these seeds from the batch engine; the seeds it leaves (irregular) from the event engine."""
    from auvfleet.batch import mission_metrics, run_batch

    t0 = time.perf_counter()
    try:
        run = run_batch(scenario, seeds, strategy=point.strategy, dissemination=point.dissemination)
        metrics = mission_metrics(run)
    except Exception as exc:  # noqa: BLE001 - an engine bug: reported in the rows' error column
        return [_error_row(point, seed, exc, engine="batch") for seed in seeds]
    wall = (time.perf_counter() - t0) / max(1, len(seeds))
    rows = []
    base = {k: v for k, v in point.values.items() if k not in SPECIAL_NAMES}
    for n, seed in enumerate(seeds):
        if run.irregular[n]:
            rows.append(_run_one(point, scenario, seed))
            continue
        row = dict(base)
        row.update(seed=seed, strategy=point.strategy, dissemination=point.dissemination, **metrics[n],
                   wall_s=wall, error="", engine="batch")
        rows.append(row)
    return rows


def _run_chunk(chunk: _Chunk) -> list[tuple[int, int, dict[str, Any]]]:
    """Worker entry point: run a chunk of missions, return (point index, seed, row) each."""
    p, scn, seeds, engine = chunk
    if engine == "batch":
        return [(p.index, seed, row) for seed, row in zip(seeds, _run_batch(p, scn, seeds))]
    return [(p.index, seed, _run_one(p, scn, seed)) for seed in seeds]


def _size(chunk: _Chunk) -> int:
    return len(chunk[2])


def _worker_init() -> None:
    # Ctrl-C reaches the whole process group; only the parent decides what to do about it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _chunks(spec: SweepSpec, validated: list[tuple[SweepPoint, Scenario]], *, workers: int) -> list[_Chunk]:
    """Seed-major chunks (an interrupted sweep has about as many runs at every point).

    A batch chunk holds many seeds of one point (the engine's cost per round is paid
    once for all of them); an event chunk a few: little queued work to drain on
    Ctrl-C, while pickling one is ~1 ms next to a ~0.1 s mission.
    """
    seeds = list(range(spec.seed_base, spec.seed_base + spec.seeds))
    engines = [point_engine(spec, scn) for _, scn in validated]
    total = len(seeds) * len(validated)
    event_size = max(1, min(4, total // (workers * 8)))
    # ~2 batch chunks per worker, each of 64..2000 seeds: a chunk's rounds cost ~10 ms
    # whatever its size, ~0.2 ms a seed on top
    block = max(64, min(2000, -(-len(seeds) // (2 * workers))))
    out: list[_Chunk] = []
    for b in range(0, len(seeds), block):
        part = tuple(seeds[b : b + block])
        for (p, scn), engine in zip(validated, engines):
            if engine == "batch":
                out.append((p, scn, part, "batch"))
            else:
                out.extend((p, scn, part[i : i + event_size], "event") for i in range(0, len(part), event_size))
    return out
