"""The launcher's side of the zygote (:mod:`auvfleet.zygote`): fork a fleet's agents from it and adopt them.

The launcher marks itself a child subreaper (``PR_SET_CHILD_SUBREAPER``) before it
starts the zygote (``python -m auvfleet.zygote``, :func:`fork_agents`), and the zygote
exits as soon as every child is forked: the children are then re-parented to the
launcher, which waits for them, reads their exit codes and CPU time and signals them
as if it had started them (:class:`Adopted`). A child forked but never announced (the
zygote killed or too slow) is found by its parent and command line and killed.
:data:`PRELOAD` is what the launcher asks the zygote to import before it forks.
"""

from __future__ import annotations

import ctypes
import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

__all__ = ["Adopted", "PRELOAD", "TREE_PRELOAD", "cmdline", "fork_agents", "pid_alive", "set_child_subreaper"]

#: what every agent imports before it does anything of its own, zenoh and its shell aside
PRELOAD = (
    "numpy", "msgpack", "pydantic", "typer", "rich",
    "auvfleet.protocol.codec", "auvfleet.protocol.messages", "auvfleet.protocol.scenario", "auvfleet.protocol.reports",
    "auvfleet.agents.config", "auvfleet.agents.core", "auvfleet.cli",
)
#: what a tree-disseminating agent imports as well (0.2-0.37 s more)
TREE_PRELOAD = ("scipy.sparse.csgraph",)

_PR_SET_CHILD_SUBREAPER = 36
_PR_GET_CHILD_SUBREAPER = 37


def set_child_subreaper(on: bool) -> bool:
    """Make this process the reaper of its orphaned descendants (Linux); False where that is not possible."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_CHILD_SUBREAPER, int(bool(on)), 0, 0, 0) != 0:
            return False
        flag = ctypes.c_int(-1)
        libc.prctl(_PR_GET_CHILD_SUBREAPER, ctypes.byref(flag), 0, 0, 0)
        return flag.value == int(bool(on))
    except (OSError, AttributeError):
        return False


class Adopted:
    """A child this process did not start but reaps (a zygote's child re-parented to it).

    The part of :class:`subprocess.Popen` the launcher uses: ``pid``, ``returncode``,
    ``poll``, ``wait``, ``send_signal`` and ``kill``. ``returncode`` is as Popen's:
    the exit code, or ``-N`` for a process ended by signal N. A signal is only sent
    while the child is unreaped, so its pid cannot have been reused. Once reaped,
    ``cpu_s`` is the CPU time (user + system) the child used over its life.
    """

    def __init__(self, pid: int, args: Sequence[str] = ()) -> None:
        self.pid = pid
        self.args = list(args)
        self.returncode: int | None = None
        self.cpu_s: float | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status, usage = os.wait4(self.pid, os.WNOHANG)
            except ChildProcessError:
                # not ours to wait for (somebody else reaped it): gone, code unknown
                if not pid_alive(self.pid):
                    self.returncode = -255
                return self.returncode
            if pid == self.pid:
                self.returncode = os.waitstatus_to_exitcode(status)
                self.cpu_s = usage.ru_utime + usage.ru_stime
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        pause = 0.002
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(self.args or [str(self.pid)], timeout or 0.0)
            time.sleep(pause if deadline is None else max(0.0, min(pause, deadline - time.monotonic())))
            pause = min(pause * 2, 0.05)
        assert self.returncode is not None
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def __repr__(self) -> str:
        return f"Adopted(pid={self.pid}, returncode={self.returncode})"


def _stat(pid: int) -> list[str]:
    """The fields of ``/proc/PID/stat`` after the command name (state first); [] if gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return []


def cmdline(pid: int) -> str:
    """A process's command line, arguments joined by spaces ("" if it is gone)."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def pid_alive(pid: int) -> bool:
    """Is ``pid`` a running process (not gone, not a zombie)?"""
    stat = _stat(pid)
    return bool(stat) and stat[0] != "Z"


def _own_orphans(marker: str, known: set[int]) -> list[int]:
    """Children of this process whose command line names ``marker`` and that ``known`` lacks."""
    me = str(os.getpid())
    return [
        int(e.name) for e in Path("/proc").iterdir()
        if e.name.isdigit() and int(e.name) not in known and _stat(int(e.name))[1:2] == [me]
        and marker in cmdline(int(e.name))
    ]


def fork_agents(
    jobs: Sequence[tuple[str, list[str]]],
    *,
    fleet: str,
    preload: Sequence[str],
    out_dir: Path,
    env: dict[str, str],
    timeout: float,
    started: dict[str, Any],
    nice: int = 0,
    scenarios: Sequence[str | Path] = (),
    dissemination: str | None = None,
) -> list[tuple[str, list[str]]]:
    """The launcher's side: fork these jobs from a zygote; return the jobs it did not start.

    ``jobs`` are (name, ``auvfleet`` arguments) pairs; each child started is put in ``started``
    under its name as an :class:`Adopted` as soon as the zygote says
    its pid, so an interruption leaves nothing unknown behind. Where this process
    cannot be a child subreaper (not Linux) nothing is forked and every job is
    returned; if the zygote fails (its output goes to ``out_dir/zygote.log``) the jobs
    it did not reach are returned, for the caller to start another way.
    """
    if not jobs or not set_child_subreaper(True):
        return list(jobs)
    by_name = dict(jobs)
    payload = json.dumps([
        {"name": name, "argv": argv, "log": str(out_dir / f"{name}.stderr"), "nice": nice} for name, argv in jobs
    ]).encode()
    cmd = [sys.executable, "-m", "auvfleet.zygote", "--fleet", fleet, *(f"--preload={m}" for m in preload),
           *(f"--scenario={path}" for path in scenarios),
           *([f"--dissemination={dissemination}"] if dissemination else [])]
    zygote = None
    try:
        with open(out_dir / "zygote.log", "ab") as zlog:
            zygote = subprocess.Popen(
                cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=zlog, env=env, start_new_session=True,
            )
        assert zygote.stdin is not None and zygote.stdout is not None
        try:
            zygote.stdin.write(payload)
            zygote.stdin.close()
        except BrokenPipeError:  # it died at once: what it said is in zygote.log
            pass
        deadline = time.monotonic() + timeout
        buf = b""
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([zygote.stdout], [], [], left)[0]:
                break  # hung: killed below, and what it forked is found
            chunk = os.read(zygote.stdout.fileno(), 65536)
            if not chunk:
                break  # it exited
            buf += chunk
            *lines, buf = buf.split(b"\n")
            for line in lines:
                try:
                    said = json.loads(line)
                    name, pid = said["name"], int(said["pid"])
                    argv = by_name[name]
                except (ValueError, TypeError, KeyError):  # not the protocol: no child is known by it
                    continue  # (one forked under it is found as a stray below)
                started[name] = Adopted(pid, ["auvfleet", *argv])
    finally:
        if zygote is not None:
            if zygote.poll() is None:
                try:
                    zygote.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    zygote.kill()
            zygote.wait()
            zygote.stdout.close()  # type: ignore[union-attr]
            # a child forked but not yet announced when the zygote died is ours now: find it
            known = {p.pid for p in started.values()}
            for pid in _own_orphans(fleet, known):
                stray = Adopted(pid)
                stray.kill()
                stray.wait(timeout=5)
        set_child_subreaper(False)
    return [(name, c) for name, c in jobs if name not in started]
