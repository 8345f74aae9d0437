"""CPU priority of the processes a run starts: the world first, the agents below it, watchers below all.

Linux schedules every session as its own autogroup (every process a run starts has its
own session), so a group's nice is what weighs against the others, and a process's own
nice where autogroups are off; both are set. Lowering a priority needs no privilege;
failures (another OS, a container without /proc access) are ignored: only the order in
which processes get the CPU changes, never what they compute.
"""

from __future__ import annotations

import os

__all__ = ["lower", "watch_idle", "IDLE_NICE"]

#: a watcher's nice (and its autogroup's) beside the idle scheduling class
IDLE_NICE = 19


def lower(pid: int, nice: int) -> None:
    """Process ``pid`` (0: this one) at ``nice`` or lower still, and its session's autogroup too (best effort).

    Never raises a priority: a process already nicer than ``nice`` (a run started under ``nice``) keeps its own.
    """
    if nice <= 0:
        return
    try:
        os.setpriority(os.PRIO_PROCESS, pid, max(nice, os.getpriority(os.PRIO_PROCESS, pid)))
    except (AttributeError, OSError):
        pass
    group = f"/proc/{pid or 'self'}/autogroup"
    try:
        with open(group, encoding="ascii") as fh:  # "/autogroup-123 nice 0"
            now = int(fh.read().split()[-1])
        with open(group, "w", encoding="ascii") as fh:
            fh.write(str(max(nice, now)))
    except (OSError, ValueError, IndexError):
        pass


def watch_idle() -> bool:
    """Put this process below everything else on the machine: Linux's ``SCHED_IDLE`` class and nice 19.

    A process of the idle class runs only on a CPU nothing else wants, and gives it up at
    once to any other process that wakes (the world, an agent): a watcher (the browser
    viewer, the Foxglove server) that takes its work from the world's journal can never
    delay a step. Every thread of the process gets the class, and the threads started after
    it (Zenoh's, the servers') inherit it. Returns whether the class was set.
    """
    lower(0, IDLE_NICE)
    try:
        threads = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        threads = [0]
    done = False
    for tid in threads:
        try:
            os.sched_setscheduler(tid, os.SCHED_IDLE, os.sched_param(0))
            done = True
        except (AttributeError, OSError):
            pass
    return done
