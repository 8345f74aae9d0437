"""A watcher's CPU budget: at most a share of one CPU while the fleet runs.

A live watcher (the Foxglove server) does its work while the fleet's processes run. On a
machine of few CPUs every millisecond it spends then is taken from the mission, whatever
its priority: Linux's idle class gives the CPU back to the fleet at once, but a second
hardware thread of the same core still slows the first (bench/bench_view.py measured a
process that only burns CPU at the idle class costing a full-speed mission +40 % of its
wall time; docs/performance.md). So the watcher spends at most ``share`` of one CPU,
averaged, while the fleet is running, and catches up at full speed once it is not: the
fleet's pace is never set by its watcher, only the watcher's lag.

:class:`CpuBudget` is a token bucket of CPU time: credit accrues at ``share`` seconds of
CPU a second of wall time, up to ``burst_s``, from ``start_s`` (none) when it starts to apply,
and the process's CPU time (every thread of
it: the work a logged message causes in the sender's threads too) is taken from it. The
caller works while :meth:`CpuBudget.wait_s` is 0 and otherwise waits that long (until half
the burst is back: a turn of about 1 ms of work every 33 ms at 3 %). Starting with no
credit, a watcher lets a fleet that begins to run go first.
"""

from __future__ import annotations

import time
from typing import Callable

__all__ = ["CpuBudget", "DEFAULT_SHARE"]

#: the Foxglove server's share of one CPU while a fleet runs (``auvfleet foxglove --cpu-share``)
DEFAULT_SHARE = 0.03


class CpuBudget:
    """At most ``share`` of one CPU on average, with ``burst_s`` of CPU time at once (a token bucket)."""

    def __init__(self, share: float, *, burst_s: float = 0.002, start_s: float = 0.0,
                 cpu: Callable[[], float] = time.process_time, clock: Callable[[], float] = time.monotonic) -> None:
        if not 0.0 < share <= 1.0:
            raise ValueError(f"a CPU share is in (0, 1], not {share}")
        if not burst_s > 0.0:
            raise ValueError(f"a burst is a positive CPU time, not {burst_s}")
        if not 0.0 <= start_s <= burst_s:
            raise ValueError(f"the credit to start with is in [0, burst_s], not {start_s}")
        self.share, self.burst_s, self.start_s = share, burst_s, start_s
        self._cpu, self._clock = cpu, clock
        self.restart()

    def restart(self) -> None:
        """Credit ``start_s`` again, counted from now (the budget starts to apply: what was spent before is not owed)."""
        self._credit = self.start_s
        self._at, self._at_cpu = self._clock(), self._cpu()

    def credit(self) -> float:
        """CPU seconds the process may spend now (negative: owed)."""
        now, cpu = self._clock(), self._cpu()
        self._credit = min(self.burst_s, self._credit + self.share * (now - self._at) - (cpu - self._at_cpu))
        self._at, self._at_cpu = now, cpu
        return self._credit

    def wait_s(self) -> float:
        """0.0 if there is credit; otherwise the wall time until half the burst is back (fewer, longer turns)."""
        credit = self.credit()
        if credit > 0.0:
            return 0.0
        return (self.burst_s / 2 - credit) / self.share


class Pace:
    """How much of a growing journal a watcher feeds next: all of it, or what its budget allows while the fleet runs.

    The fleet counts as running while its journal has no end entry and grew within
    ``quiet_s`` (a world that died says nothing more: its watcher then catches up too).
    ``budget`` None: no limit, ever.
    """

    def __init__(self, budget: CpuBudget | None, *, batch: int = 16, quiet_s: float = 0.5,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.budget, self.batch, self.quiet_s, self._clock = budget, batch, quiet_s, clock
        self._known, self._grew_at = 0, -float("inf")  # (a journal that never grew: no fleet seen running yet)
        self.ended = False  # the journal's end entry seen
        self.running = False  # the budget applied at the last look
        self.held_s = 0.0  # wall time waited behind the fleet since :meth:`caught_up` last said so
        self._held_from: float | None = None  # when the present wait began
        self._said_at = -float("inf")  # when caught_up last said something

    def next(self, n: int, cursor: int, is_end: Callable[[], bool]) -> tuple[int, float]:
        """For a journal of ``n`` lines fed up to ``cursor``: (lines to feed now, 0.0), or (0, seconds to wait first).

        ``is_end()``: whether the journal's last line is its end entry (asked when it grew)."""
        now = self._clock()
        if n > self._known:
            self._known, self._grew_at = n, now
            self.ended = self.ended or is_end()
        running = self.budget is not None and not self.ended and now - self._grew_at < self.quiet_s
        if running and not self.running:
            self.budget.restart()
        self.running = running
        if not cursor and n:  # (the header first, at once: the watcher's set-up, see :meth:`forgive`)
            return 1, 0.0
        wait = self.budget.wait_s() if running and cursor < n else 0.0
        if wait > 0.0:
            if self._held_from is None:
                self._held_from = now
            return 0, wait
        if self._held_from is not None:
            self.held_s += now - self._held_from
            self._held_from = None
        if cursor >= n:
            return 0, 0.0
        return (min(self.batch, n - cursor) if running else n - cursor), 0.0

    def forgive(self) -> None:
        """What was spent so far is not owed (the watcher's set-up: the header's channels, its first catching up)."""
        if self.budget is not None:
            self.budget.restart()

    def caught_up(self, *, every_s: float = 10.0) -> float:
        """Level with the journal: the wall time held behind the fleet since last said, if it is to be said now, else 0.

        Said once the fleet no longer runs, at its end always, and otherwise (a paced fleet
        pausing between rounds) at most once every ``every_s``.
        """
        now = self._clock()
        if self.running or not self.held_s or not (self.ended or now - self._said_at >= every_s):
            return 0.0
        held, self.held_s, self._said_at = self.held_s, 0.0, now
        return held
