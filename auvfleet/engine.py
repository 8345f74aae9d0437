"""The in-process engine: the same world and agent cores wired without Zenoh.

Every step and ack still goes through the msgpack codec, so the in-process run
exercises the same bytes as a run over Zenoh processes and gives the same record
for the same scenario and seed. Used by unit tests and Monte Carlo sweeps.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Sequence

from auvfleet.agents.config import AgentConfig
from auvfleet.agents.core import AgentCore
from auvfleet.protocol.scenario import Scenario
from auvfleet.world.core import WorldCore
from auvfleet.world.record import build_record

__all__ = ["run_inproc", "EngineError", "build_agents"]


class EngineError(RuntimeError):
    """The in-process run cannot continue (an agent refused a step: a bug)."""


def build_agents(
    scenario: Scenario, *, strategy: str, dissemination: str, ids: list[int] | None = None
) -> dict[int, AgentCore]:
    return {
        i: AgentCore(AgentConfig.from_scenario(scenario, i, strategy=strategy, dissemination=dissemination))
        for i in (ids or scenario.ids)
    }


def _field(scenario: Scenario):
    """The scenario's current field, read from its file (None when the current is not a field)."""
    if scenario.current.model != "field":
        return None
    from auvfleet.world.field_io import field_for

    return field_for(scenario)


def run_inproc(
    scenario: Scenario,
    *,
    seed: int | None = None,
    strategy: str | None = None,
    dissemination: str | None = None,
    kill: dict[int, float] | None = None,
    revive: dict[int, tuple[float, str]] | None = None,
    on_progress: Callable[[dict[str, Any]], None] | None = None,
    forced: Sequence[str] = (),
    journal: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Run one mission in this process and return its record.

    ``kill`` maps agent ids to a virtual time at which that agent's process "dies"
    (used to test agent loss without processes). ``revive`` maps a killed agent to a
    virtual time at which its process comes back, and how: ``"resume"`` (the same
    core, as a process frozen past its lease that resumed) or ``"restart"`` (a fresh
    core, as ``auvfleet agent --rejoin``). ``forced``: refusals the user
    overrode (``--force``), for the record. ``journal``, if given, is extended
    with the world's journal (world/journal.py: what events.jsonl holds).
    """
    t_wall = time.perf_counter()
    strategy = strategy or scenario.strategy
    dissemination = dissemination or scenario.dissemination
    world = WorldCore(
        scenario, seed=seed, strategy=strategy, dissemination=dissemination, transport="inproc", forced=forced,
        field=_field(scenario),
    )
    agents = build_agents(scenario, strategy=strategy, dissemination=dissemination)
    pending = dict(kill or {})
    coming_back = dict(revive or {})
    t_mission = time.perf_counter()
    out = world.start()
    while True:
        for i, data in out:
            if world.vehicles[i].status == "dead":
                continue
            ack = agents[i].on_step_bytes(data)
            if ack is None:
                raise EngineError(f"agent {i} refused step: {agents[i].log[-1] if agents[i].log else '?'}")
            world.on_ack(i, ack)
        if world.done:
            break
        for i, t_kill in list(pending.items()):
            nxt = world.next_time
            if nxt is not None and nxt >= t_kill:
                world.on_agent_dead(i)
                del pending[i]
        for i, (t_back, how) in list(coming_back.items()):
            nxt = world.next_time
            if i not in pending and nxt is not None and nxt >= t_back:
                if how == "restart":
                    agents[i] = build_agents(scenario, strategy=strategy, dissemination=dissemination, ids=[i])[i]
                elif how != "resume":
                    raise ValueError(f"revive agent {i}: {how!r} is not 'resume' or 'restart'")
                world.on_agent_back(i)
                del coming_back[i]
        if world.done:
            break
        if not world.ready:
            raise EngineError(f"world is waiting for {sorted(world.waiting)} but nobody will answer")
        out = world.advance()
        if on_progress is not None:
            on_progress(world.progress())
    for i, data in world.shutdown_steps():
        agents[i].on_step_bytes(data)
    mission_s = time.perf_counter() - t_mission
    record = build_record(world)
    entries = world.drain_journal()
    if journal is not None:
        journal.extend(entries)
    record["wall_s"] = time.perf_counter() - t_wall
    record["mission_s"] = mission_s
    record["agent_logs"] = {str(i): a.log[-50:] for i, a in agents.items() if a.log}
    return record
