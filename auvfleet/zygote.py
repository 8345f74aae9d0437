"""Start a fleet's agent processes fast: import once, then fork one process per agent.

A fresh interpreter per agent spends 0.5-0.9 s of CPU on imports (numpy, pydantic,
the Zenoh binding, and scipy where a spanning tree needs it) before it does anything
of its own, so 100 agents on 2 cores took 30-42 s to come up. The zygote is one
interpreter that imports those modules once and then forks a child per agent. It
never loads zenoh (``../shared/ZENOH_NOTES.md``: a session opened before a fork is
broken in the child, and a fresh open there can hang; never fork after zenoh is
loaded): it refuses a preload that brings zenoh in, and each child imports zenoh and
the Zenoh shell (:mod:`protocol.transport`, :mod:`agents.shell`, a few ms) and opens
its own session after the fork, exactly as ``auvfleet agent ARGS`` would.

Each child is a process of its own, as with a fresh interpreter: its own pid and
session (``setsid``), its own stdin (``/dev/null``), stdout and stderr (its
``agent-N.stderr`` file), its own lower CPU priority (as :func:`auvfleet.launcher.
yield_to_world` gives), and a process title (``/proc/PID/cmdline``, what ``ps``
shows) that is the command line it stands for, fleet name included. It waits for a
starting gun (a pipe that reads end-of-file once every child is forked, so that
forking does not compete with children already at work), then runs the CLI with the
job's arguments and exits with the CLI's exit code. The zygote also parses the
fleet's scenario file once (``--scenario``, :func:`protocol.scenario.preload_scenario`),
so that no child parses it again while its text is unchanged, and works out the
formation's tree and hop depths for it once (kept with that scenario by
:mod:`agents.config`).

The launcher marks itself a child subreaper (``PR_SET_CHILD_SUBREAPER``) before it
starts the zygote (:func:`fork_agents`, the launcher's side), and the zygote exits as
soon as every child is forked: the children are then re-parented to the launcher,
which waits for them, reads their exit codes and CPU time and signals them as if it
had started them (:class:`Adopted`). A child forked but never announced (the zygote
killed or too slow) is found by its parent and command line and killed.

The protocol is JSON over pipes: the launcher writes the job list to the zygote's
stdin and closes it; the zygote prints a line ``{"name": ..., "pid": ...}`` for each
child it forked, then exits 0 (2 if a job is malformed or a preload fails, before
forking). This module is only process plumbing.
"""

from __future__ import annotations

import argparse
import ctypes
import errno
import gc
import importlib
import json
import os
import select
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

__all__ = ["Adopted", "PRELOAD", "TREE_PRELOAD", "cmdline", "fork_agents", "main", "pid_alive", "set_child_subreaper"]

#: what every agent imports before it does anything of its own, zenoh and its shell aside
PRELOAD = (
    "numpy", "msgpack", "pydantic", "typer", "rich",
    "protocol.codec", "protocol.messages", "protocol.scenario", "protocol.reports",
    "agents.config", "agents.core", "auvfleet.cli",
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
    under its name as an :class:`~auvfleet.zygote.Adopted` as soon as the zygote says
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


def _check_jobs(jobs: Any) -> list[dict[str, Any]]:
    if not isinstance(jobs, list):
        raise ValueError("the jobs must be a JSON list")
    for n, job in enumerate(jobs):
        if not (
            isinstance(job, dict) and isinstance(job.get("name"), str) and isinstance(job.get("log"), str)
            and isinstance(job.get("argv"), list) and all(isinstance(a, str) for a in job["argv"])
            and isinstance(job.get("nice", 0), int)
        ):
            raise ValueError(f"job {n} needs name (str), argv (list of str), log (path) and an int nice: {job!r}")
    return jobs


def _lower_priority(nice: int) -> None:
    """This process's nice and its (new) session's autogroup's: see launcher.yield_to_world."""
    if nice <= 0:
        return
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError:
        pass
    try:
        with open("/proc/self/autogroup", "w", encoding="ascii") as fh:
            fh.write(str(nice))
    except OSError:
        pass


def _title(argv: Sequence[str]) -> None:
    try:
        from setproctitle import setproctitle
    except ImportError:  # the zygote's own command line (it names the fleet) stays
        return
    setproctitle(shlex.join(["auvfleet", *argv]))


def _child(job: dict[str, Any], gun: int) -> None:
    """In the forked child: become the agent process of ``job``; never returns.

    It waits for the starting gun (``gun`` reads end-of-file once the zygote has forked
    every child) before it does any work of its own.
    """
    code: Any = 1
    try:
        while os.read(gun, 1):
            pass
        os.close(gun)
        os.setsid()
        _lower_priority(int(job.get("nice", 0)))
        out = os.open(job["log"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(out, 1)
        os.dup2(out, 2)
        os.close(out)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        _title(job["argv"])
        gc.enable()
        from auvfleet.cli import app

        try:
            app(args=job["argv"], prog_name="auvfleet", standalone_mode=True)
            code = 0
        except SystemExit as exc:
            code = exc.code
    except BaseException:  # noqa: BLE001 - the child must exit here, whatever happened
        import traceback

        traceback.print_exc()
        code = 1
    finally:
        try:
            import logging

            logging.shutdown()
            sys.stdout.flush()
            sys.stderr.flush()
        except BaseException:  # noqa: BLE001
            pass
        if code is None:
            code = 0
        elif not isinstance(code, int):
            print(code, file=sys.stderr, flush=True)
            code = 1
        os._exit(code)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m auvfleet.zygote", description=__doc__.splitlines()[0])
    ap.add_argument("--fleet", default="", help="the fleet's name (only so that the command line names it)")
    ap.add_argument("--preload", action="append", default=[], help="a module to import before forking (repeatable)")
    ap.add_argument("--scenario", action="append", default=[], help="a scenario file to parse before forking")
    ap.add_argument("--dissemination", help="the fleet's dissemination, if not the scenario's")
    args = ap.parse_args(argv)
    try:
        jobs = _check_jobs(json.loads(sys.stdin.read() or "null"))
        for name in args.preload:
            importlib.import_module(name)
            if "zenoh" in sys.modules:  # never fork after zenoh is loaded (ZENOH_NOTES.md)
                raise ImportError(f"preloading {name} loaded zenoh: a zygote must not fork with zenoh loaded")
        if args.scenario:
            from agents.config import AgentConfig
            from protocol.scenario import ScenarioError, preload_scenario

            for path in args.scenario:
                try:
                    scenario = preload_scenario(path)
                    # the formation's tree and hop depths, the same for every agent, computed once
                    # here (5-15 ms a child at 100-200 agents) and kept with the preloaded scenario
                    AgentConfig.from_scenario(scenario, scenario.leader_id, dissemination=args.dissemination)
                except (ScenarioError, ValueError) as exc:  # each child reports it itself, as without a zygote
                    print(f"zygote: {exc}", file=sys.stderr, flush=True)
    except (ValueError, ImportError) as exc:
        print(f"zygote: {exc}", file=sys.stderr, flush=True)
        return 2
    gc.collect()
    gc.freeze()  # the imported objects stay shared with the children: no collection touches them
    gc.disable()  # the child enables it again
    # The starting gun: every child waits until all are forked. Children that started at
    # once would each be a scheduling group of their own (own session) competing with
    # the zygote's: 100 agents took 3 s to fork instead of a fraction of one.
    gun, trigger = os.pipe()
    for job in jobs:
        sys.stdout.flush()
        sys.stderr.flush()
        try:
            pid = os.fork()
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.ENOMEM):
                print(f"zygote: fork of {job['name']} failed: {exc}", file=sys.stderr, flush=True)
                return 1
            raise
        if pid == 0:
            os.close(trigger)
            _child(job, gun)  # never returns
        print(json.dumps({"name": job["name"], "pid": pid}), flush=True)
    os.close(trigger)  # fire: every child reads end-of-file and starts
    return 0


if __name__ == "__main__":
    sys.exit(main())
