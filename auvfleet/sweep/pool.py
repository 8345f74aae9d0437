"""Running a sweep's chunks in this process or in a ``spawn`` process pool; Ctrl-C drains, a second abandons."""

from __future__ import annotations

import multiprocessing
import signal
from concurrent.futures import FIRST_COMPLETED, CancelledError, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from .chunks import _Chunk, _run_chunk, _run_one, _size, _worker_init

__all__ = []


def _run_serial(chunks: list[_Chunk], results: list, bar, task_id) -> tuple[bool, int]:
    """Run in this process; return (interrupted, missions abandoned mid-run)."""
    for chunk in chunks:
        p, scn, seeds, engine = chunk
        try:
            if engine == "batch":
                results.extend(_run_chunk(chunk))
                bar.advance(task_id, len(seeds))
                continue
            for n, seed in enumerate(seeds):
                results.append((p.index, seed, _run_one(p, scn, seed)))
                bar.advance(task_id)
        except KeyboardInterrupt:
            return True, 1 if engine == "event" else len(seeds)  # the missions that were running are dropped
    return False, 0


def _submit(pool: ProcessPoolExecutor, chunk: _Chunk, *, workers: int) -> Future:
    """Submit a chunk; while the pool may still start a worker, with SIGINT ignored.

    A spawned worker inherits an ignored SIGINT through exec, so a Ctrl-C sent to the
    process group while it is still importing cannot kill it (which would break the
    pool); :func:`_worker_init` keeps it ignored. The parent misses a Ctrl-C only if
    one lands in those few milliseconds.
    """
    starting = len(getattr(pool, "_processes", None) or {}) < workers
    if not starting:
        return pool.submit(_run_chunk, chunk)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        return pool.submit(_run_chunk, chunk)
    finally:
        signal.signal(signal.SIGINT, previous)


def _run_pool(chunks: list[_Chunk], results: list, bar, task_id, *, workers: int, console) -> tuple[bool, int]:
    """Run in a spawn pool; return (interrupted, missions abandoned mid-run)."""
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init)
    # Keep two chunks per worker in flight: one running, one queued, so no worker idles
    # while the parent collects, and a Ctrl-C has little queued work to cancel.
    window = 2 * workers
    pending = iter(chunks)
    inflight: dict[Future, int] = {}  # submitted and not yet collected -> missions in it
    lost = 0
    abandon = False

    def collect(f: Future, *, draining: bool) -> None:
        nonlocal lost
        if f not in inflight:
            return
        try:
            rows = f.result()
        except (CancelledError, BrokenProcessPool):
            if not draining:
                raise
            lost += inflight.pop(f)
            return
        del inflight[f]
        results.extend(rows)
        bar.advance(task_id, len(rows))

    try:
        try:
            while True:
                while len(inflight) < window and (chunk := next(pending, None)) is not None:
                    inflight[_submit(pool, chunk, workers=workers)] = _size(chunk)
                if not inflight:
                    return False, 0
                # A timeout so that Ctrl-C is seen promptly while waiting.
                done, _ = wait(list(inflight), timeout=0.25, return_when=FIRST_COMPLETED)
                for f in done:
                    collect(f, draining=False)
        except KeyboardInterrupt:
            for f in list(inflight):
                if f.cancel():
                    del inflight[f]
            console.print(
                f"interrupted: cancelled queued missions; finishing the {sum(inflight.values())} "
                "already handed to workers (Ctrl-C again to abandon them)",
                style="yellow",
            )
            try:
                while inflight:
                    done, _ = wait(list(inflight), timeout=0.25, return_when=FIRST_COMPLETED)
                    for f in done:
                        collect(f, draining=True)
            except KeyboardInterrupt:
                abandon = True
                for f in [f for f in inflight if f.done()]:
                    collect(f, draining=True)
            return True, lost + sum(inflight.values())
    finally:
        if abandon:
            # Private, but the only handle on the workers; they are ours and mid-mission.
            procs = list((getattr(pool, "_processes", None) or {}).values())
            for proc in procs:
                proc.terminate()
            for proc in procs:
                proc.join(timeout=2.0)
        pool.shutdown(wait=not abandon, cancel_futures=True)
