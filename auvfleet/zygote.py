"""Start a fleet's agent processes fast: import once, then fork one process per agent.

A fresh interpreter per agent spends 0.5-0.9 s of CPU on imports (numpy, pydantic,
the Zenoh binding, and scipy where a spanning tree needs it) before it does anything
of its own, so 100 agents on 2 cores took 30-42 s to come up. The zygote is one
interpreter that imports those modules once and then forks a child per agent. It
never loads zenoh (docs/zenoh.md, fact 13: a session opened before a fork is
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
fleet's scenario file once (``--scenario``, :func:`auvfleet.protocol.scenario.preload_scenario`),
so that no child parses it again while its text is unchanged, and works out the
formation's tree and hop depths for it once (kept with that scenario by
:mod:`agents.config`).

The launcher's side (forking through the zygote, adopting the children, finding
strays) is :mod:`auvfleet.forking`; this module is the zygote process itself.

The protocol is JSON over pipes: the launcher writes the job list to the zygote's
stdin and closes it; the zygote prints a line ``{"name": ..., "pid": ...}`` for each
child it forked, then exits 0 (2 if a job is malformed or a preload fails, before
forking). This module is only process plumbing.
"""

from __future__ import annotations

import argparse
import errno
import gc
import importlib
import json
import os
import shlex
import sys
from typing import Any, Sequence

__all__ = ["main"]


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
    """This process's nice and its (new) session's autogroup's (auvfleet.priority.lower)."""
    from .priority import lower

    lower(0, nice)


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
            if "zenoh" in sys.modules:  # never fork after zenoh is loaded (docs/zenoh.md, fact 13)
                raise ImportError(f"preloading {name} loaded zenoh: a zygote must not fork with zenoh loaded")
        if args.scenario:
            from auvfleet.agents.config import AgentConfig
            from auvfleet.protocol.scenario import ScenarioError, preload_scenario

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
