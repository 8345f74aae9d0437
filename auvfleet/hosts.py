"""``auvfleet agents``: one host's group of agent processes, started and supervised.

A fleet spread over several machines runs one Zenoh router per host (``auvfleet
router --listen ... --connect OTHER``, meshed by Zenoh's own router-to-router
routing), the world on one of them, and on every host a group of agents that are
clients of that host's router: only routers cross the network. This module starts
such a group as ``auvfleet run`` starts a fleet's agents (forked from a zygote when
they outnumber the cores, else an interpreter each: :mod:`auvfleet.zygote`), waits
for them, and on SIGINT/SIGTERM stops them all, leaving no process behind.

It writes ``OUT/agents.json`` with what it knows of each process (pid, exit code,
the wall time it was seen gone, whether the supervisor stopped it): the facts the
launcher has on one machine, which :func:`merge_host_facts` merges with the world's
record (auvfleet.faults): an agent the world saw vanish and whose process lost the
world (exit code :data:`agents.shell.EXIT_LOST_WORLD`) or outlived the notice was
cut off, ``lease``. This module is process plumbing; it never loads zenoh.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from auvfleet.protocol.scenario import Scenario

__all__ = ["AGENTS_FACTS", "GroupError", "merge_host_facts", "parse_ids", "read_host_facts", "run_agents"]

#: the file (in the group's --out directory) with each agent process's facts
AGENTS_FACTS = "agents.json"


class GroupError(ValueError):
    """An agent group was asked for agents that are not in the scenario, or none."""


def parse_ids(text: str, *, known: Sequence[int] | None = None) -> list[int]:
    """``"1-3,7"`` -> ``[1, 2, 3, 7]`` (sorted, unique); each id must be in ``known`` when given."""
    ids: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        m = re.fullmatch(r"([0-9]+)(?:-([0-9]+))?", part)
        if m is None:
            raise GroupError(f"--ids {text!r}: {part!r} is not an id or a range A-B")
        lo, hi = int(m[1]), int(m[2] or m[1])
        if hi < lo:
            raise GroupError(f"--ids {text!r}: range {part!r} is empty")
        ids.update(range(lo, hi + 1))
    if known is not None:
        unknown = sorted(ids - set(known))
        if unknown:
            raise GroupError(f"--ids {text!r}: agents {unknown} are not in the scenario (agents {list(known)})")
    return sorted(ids)


def run_agents(
    scenario: Scenario,
    *,
    scenario_path: Path,
    ids: Sequence[int],
    connect: Sequence[str],
    fleet: str,
    out_dir: Path,
    strategy: str | None = None,
    dissemination: str | None = None,
    log_level: str = "info",
    spawn: str = "auto",
    world_timeout: float = 60.0,
    grace_s: float = 3.0,
    say: Callable[[str], None] = print,
    per_process: int = 1,
) -> int:
    """Start agents ``ids`` as clients of the router at ``connect``; wait for all; return an exit code.

    0: every agent exited 0 (shut down by the world at the mission's end); 3: some did
    not; 130: interrupted (SIGINT/SIGTERM: every agent is stopped, SIGKILL after
    ``grace_s``). ``OUT/agents.json`` is written in every case. ``per_process`` K > 1
    packs K agents into each process (auvfleet.agents.pack): each agent's facts are its pack's.
    """
    from auvfleet.launcher import (
        AGENT_NICE, LaunchOptions, agent_args, agent_preload, pack_agents, pack_args, resolve_spawn, yield_to_world,
    )

    if not ids:
        raise GroupError("an agent group needs at least one agent id")
    out_dir.mkdir(parents=True, exist_ok=True)
    opts = LaunchOptions(scenario_path=scenario_path, out_dir=out_dir, strategy=strategy,
                         dissemination=dissemination, log_level=log_level)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    procs: dict[str, Any] = {}
    exited_at: dict[str, float] = {}
    stopped: set[str] = set()
    stop = {"sig": None}

    def on_signal(signum: int, frame: Any) -> None:  # noqa: ARG001 - signal API
        stop["sig"] = signum

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    logs = []
    try:
        members = pack_agents(ids, per_process)
        jobs = [(name, agent_args(opts, group[0], endpoint=connect[0], fleet=fleet, world_timeout=world_timeout)
                 if per_process == 1 else
                 pack_args(opts, name, group, endpoint=connect[0], fleet=fleet, world_timeout=world_timeout))
                for name, group in members.items()]
        for name, args in jobs:  # every endpoint given, not only the first
            j = args.index("--connect")
            args[j:j + 2] = [a for ep in connect for a in ("--connect", ep)]
        mode = resolve_spawn(spawn, len(jobs))
        if mode == "fork":
            from auvfleet.forking import fork_agents

            jobs = fork_agents(jobs, fleet=fleet, preload=agent_preload(scenario, opts), out_dir=out_dir, env=env,
                               timeout=max(30.0, world_timeout), started=procs, nice=AGENT_NICE,
                               scenarios=[str(scenario_path)], dissemination=dissemination)
            if jobs:
                say(f"note: {len(jobs)} agents start an interpreter each (see {out_dir / 'zygote.log'})")
        for name, args in jobs:
            if stop["sig"] is not None:
                break
            log = open(out_dir / f"{name}.stderr", "ab")
            logs.append(log)
            procs[name] = subprocess.Popen([sys.executable, "-m", "auvfleet.cli", *args], stdout=log,
                                           stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                                           start_new_session=True)
            yield_to_world(procs[name].pid)
        say(f"agents {list(ids)} of fleet {fleet} started ({len(procs)} processes), connected to {', '.join(connect)}")
        while stop["sig"] is None and any(p.poll() is None for p in procs.values()):
            _note_exits(procs, exited_at)
            time.sleep(0.05)
        _note_exits(procs, exited_at)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        from auvfleet.launcher import _terminate  # one way to stop a group of processes

        stopped |= _terminate(procs, grace=grace_s)
        _note_exits(procs, exited_at)
        for log in logs:
            log.close()
        _write_facts(out_dir, fleet, procs, exited_at, stopped, members=members if per_process > 1 else None)
    if stop["sig"] is not None:
        say(f"signal {stop['sig']}: agents stopped")
        return 130
    return 0 if all(p.returncode == 0 for p in procs.values()) else 3


def _note_exits(procs: Mapping[str, Any], exited_at: dict[str, float]) -> None:
    now = time.time()
    for name, p in procs.items():
        if name not in exited_at and p.poll() is not None:
            exited_at[name] = now


def _write_facts(out_dir: Path, fleet: str, procs: Mapping[str, Any], exited_at: Mapping[str, float],
                 stopped: set[str], *, members: Mapping[str, Sequence[int]] | None = None) -> None:
    """``agents.json``: each agent's process facts (a pack's agents: the pack's, and its name as ``process``)."""
    facts = {
        "fleet": fleet,
        "agents": {
            str(i): {"pid": p.pid, "returncode": p.returncode, "exited_at": exited_at.get(name),
                     "stopped_by_supervisor": name in stopped, **({"process": name} if members else {})}
            for name, p in procs.items()
            for i in (members[name] if members else [int(name.removeprefix("agent-"))])
        },
    }
    tmp = out_dir / (AGENTS_FACTS + ".tmp")
    tmp.write_text(json.dumps(facts, indent=1), encoding="utf-8")
    tmp.replace(out_dir / AGENTS_FACTS)


def read_host_facts(paths: Iterable[Path]) -> dict[int, Any]:
    """The :class:`~auvfleet.faults.ProcessFacts` of every agent in these ``agents.json`` files (or their dirs)."""
    from auvfleet.faults import ProcessFacts

    facts: dict[int, ProcessFacts] = {}
    for path in paths:
        path = path / AGENTS_FACTS if path.is_dir() else path
        data = json.loads(path.read_text(encoding="utf-8"))
        for aid, f in data["agents"].items():
            if int(aid) in facts:
                raise GroupError(f"{path}: agent {aid} is also in another group's facts")
            facts[int(aid)] = ProcessFacts(returncode=f["returncode"], exited_at=f["exited_at"],
                                           stopped_by_launcher=bool(f["stopped_by_supervisor"]))
    return facts


def merge_host_facts(record: dict[str, Any], paths: Iterable[Path]) -> dict[str, Any]:
    """The world's record with every host group's process facts merged (auvfleet.faults); returns it."""
    from auvfleet.faults import merge_process_faults

    return merge_process_faults(record, read_host_facts(paths))
