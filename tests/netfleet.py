"""Run a mission over a :class:`tests.netns.NetLab`: the world on the shore, agent groups on the hosts.

Per host: ``auvfleet router --listen tcp/127.0.0.1:7447 --connect tcp/SHORE:7447``
and ``auvfleet agents SCENARIO --ids ... --connect tcp/127.0.0.1:7447``; on the
shore: ``auvfleet router`` and ``auvfleet world --connect`` to it. Exactly the
commands of the README's "several machines" section. :func:`run_fleet` waits for the
world's record (bounded), then for the groups, merges the groups' process facts into
the record (auvfleet.hosts.merge_host_facts) and stops everything it started.
"""

from __future__ import annotations

import json
import secrets
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from auvfleet.hosts import merge_host_facts
from tests.netns import NetLab

__all__ = ["FleetRun", "split_ids", "run_fleet", "mission_started"]

CLI = [sys.executable, "-m", "auvfleet.cli"]


def split_ids(ids: Sequence[int], hosts: int) -> dict[int, list[int]]:
    """Agents dealt to hosts 1..hosts in contiguous blocks (as even as possible)."""
    ids = list(ids)
    per, extra = divmod(len(ids), hosts)
    out, i = {}, 0
    for k in range(1, hosts + 1):
        n = per + (1 if k <= extra else 0)
        out[k] = ids[i:i + n]
        i += n
    return out


def _ids_text(ids: Sequence[int]) -> str:
    return ",".join(str(i) for i in ids)


def mission_started(world_log: Path) -> bool:
    """The world has said "mission starts" (every agent's token seen across the routers)."""
    try:
        return "mission starts" in world_log.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        return False


@dataclass
class FleetRun:
    """What :func:`run_fleet` gives back."""

    record: dict[str, Any] | None  # merged with the hosts' process facts (None: the world wrote none)
    world_rc: int | None
    group_rcs: dict[int, int | None]
    out_dir: Path
    wall_s: float
    notes: list[str] = field(default_factory=list)

    def world_log(self) -> str:
        return (self.out_dir / "world" / "world.log").read_text(encoding="utf-8", errors="replace")


def run_fleet(
    lab: NetLab,
    scenario_path: Path,
    *,
    out_dir: Path,
    groups: Mapping[int, Sequence[int]],
    seed: int | None = None,
    timeout_s: float = 120.0,
    world_args: Sequence[str] = (),
    during: Callable[[NetLab, Path], None] | None = None,
) -> FleetRun:
    """Start routers, world and agent groups in ``lab``; return the record once the world has written it.

    ``groups``: host k -> the agent ids it runs. ``during(lab, world_log)``: called in
    this thread once the world has said the mission starts (a partition, for example).
    Everything started is stopped before returning, whatever happens.
    """
    t0 = time.monotonic()
    fleet = f"net-{secrets.token_hex(3)}"
    logs = out_dir / "logs"
    world_dir = out_dir / "world"
    world_dir.mkdir(parents=True, exist_ok=True)
    notes: list[str] = []
    lab.start_routers(log_dir=logs)
    world = lab.start("world", lab.shore, [
        *CLI, "world", str(scenario_path), "--connect", lab.router_endpoint(), "--fleet", fleet,
        "--out", str(world_dir), "--log-file", str(world_dir / "world.log"),
        *(["--seed", str(seed)] if seed is not None else []), *world_args,
    ], log_dir=logs)
    group_procs: dict[int, subprocess.Popen] = {}
    for k, ids in groups.items():
        group_procs[k] = lab.start(f"agents-h{k}", lab.host(k), [
            *CLI, "agents", str(scenario_path), "--ids", _ids_text(ids), "--connect", lab.router_endpoint(k),
            "--fleet", fleet, "--out", str(out_dir / f"h{k}"),
        ], log_dir=logs)
    deadline = t0 + timeout_s
    called = during is None
    try:
        while world.poll() is None and time.monotonic() < deadline:
            if not called and mission_started(world_dir / "world.log"):
                called = True
                during(lab, world_dir / "world.log")
            time.sleep(0.05)
        if world.poll() is None:
            notes.append(f"the world did not finish within {timeout_s:g} s: stopped")
        for k, p in group_procs.items():  # they end on the world's shutdown (or its token's going)
            try:
                p.wait(timeout=max(5.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                notes.append(f"agents on host {k} still running after the world: stopped")
    finally:
        world_rc = lab.stop(world)
        group_rcs = {k: lab.stop(p) for k, p in group_procs.items()}
        for p in list(lab.procs):
            if p.name.startswith(("router", "relay")):
                lab.stop(p.popen)
    summary = world_dir / "summary.json"
    record = None
    if summary.exists():
        record = json.loads(summary.read_text(encoding="utf-8"))
        facts = [out_dir / f"h{k}" for k in groups if (out_dir / f"h{k}" / "agents.json").exists()]
        merge_host_facts(record, facts)
    return FleetRun(record=record, world_rc=world_rc, group_rcs=group_rcs, out_dir=out_dir,
                    wall_s=time.monotonic() - t0, notes=notes)


