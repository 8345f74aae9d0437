"""Several agents in one process: K agent cores behind one Zenoh session (``--agents-per-process K``).

A thousand agent processes cost a thousand interpreters (about 15 MB of PSS each,
forked from a zygote) and a thousand links into the world's router. A *pack* runs K
of them in one process instead, each still the AUV it was: its own
:class:`~agents.core.AgentCore`, its own step and ack keys, its own liveliness token
(Zenoh tokens are per key, so one session declares K of them), its own log file
(``agent-N.log``). The world cannot tell the difference, and the record is the same
as with one process per agent, or in process (world.record.comparable).

What the K share is the process and its one session: the world's token is watched
once for all of them, the steps arrive in one :class:`~protocol.transport.Inbox`
and are dispatched by key to their agent's core, one at a time (the cores are
sans-IO and independent). A pack dies as one: SIGKILL, a freeze past the lease, a
lost link end the K agents together, and the world sees their K tokens vanish at
once (the launcher then marks exactly these K agents, auvfleet.faults).

Under ``--secure`` every agent authenticates as itself (a certificate or password
of its own, and the router's access-control list allows each identity only its own
keys): a session has one identity, so a pack cannot carry K of them. ``auvfleet run
--secure`` refuses ``--agents-per-process`` above 1 (:data:`SECURE_REFUSAL`).
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from auvfleet.protocol import keys
from auvfleet.protocol.limits import INBOX_MAX_ITEMS, message_max_bytes
from auvfleet.protocol.scenario import Scenario
from auvfleet.protocol.transport import Bus, Inbox
from auvfleet.protocol.zenoh_config import make_config

from .config import AgentConfig
from .core import AgentCore, Mode
from .shell import EXIT_REFUSED, _CpuSplit, stop_on_signals

__all__ = ["run_pack", "SECURE_REFUSAL", "EXIT_NO_WORLD", "EXIT_SIGNAL", "EXIT_LOST_WORLD"]

log = logging.getLogger("auvfleet.pack")

#: why a secure run cannot pack agents (said by ``auvfleet run`` and ``auvfleet agent``)
SECURE_REFUSAL = ("--secure gives every agent its own identity (certificate or password) and a session has one: "
                  "--agents-per-process must be 1 with --secure")

EXIT_NO_WORLD = 3  # no world appeared in time (as agents.shell)
EXIT_LOST_WORLD = 4  # the world's token went and did not come back (auvfleet.faults.LOST_WORLD_RC)
EXIT_SIGNAL = 130


@dataclass
class _Member:
    """One agent of the pack: its core, its keys, its own logger and CPU split."""

    core: AgentCore
    ack_key: str
    log: logging.Logger
    cpu: _CpuSplit = field(default_factory=_CpuSplit)  # (only its core's share is its own)
    done: int | None = None  # its exit code, once it is over (shut down by the world, or refused)


def _agent_logger(agent_id: int, *, level: str, log_dir: Path | None) -> logging.Logger:
    """``auvfleet.pack.agent-N``: to ``log_dir/agent-N.log`` (as a lone agent's), else the pack's handlers."""
    logger = logging.getLogger(f"auvfleet.pack.agent-{agent_id}")
    logger.setLevel(getattr(logging, level.upper(), logging.INFO))
    logger.handlers.clear()
    if log_dir is None:
        logger.propagate = True  # into the pack's own log
        return logger
    log_dir.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(log_dir / f"agent-{agent_id}.log", mode="a", encoding="utf-8")
    handler.setFormatter(logging.Formatter(f"%(asctime)s agent-{agent_id} %(levelname)s %(message)s"))
    logger.addHandler(handler)
    logger.propagate = False
    return logger


def run_pack(
    *,
    scenario: Scenario,
    agent_ids: Sequence[int],
    fleet: str,
    connect: Sequence[str],
    strategy: str | None = None,
    dissemination: str | None = None,
    world_timeout: float = 60.0,
    rejoin_grace: float = 10.0,
    log_level: str = "info",
    log_dir: Path | None = None,
) -> int:
    """Run the agents ``agent_ids`` in this process over one session until each is over; the exit code.

    0 when every agent was shut down by the world (or had arrived when the world went);
    otherwise the worst of: 5 one was refused (protocol version), 4 the world was lost
    mid-mission, 3 no world appeared within ``world_timeout``, 130 a signal.
    """
    keys.validate_fleet(fleet)
    if not agent_ids:
        raise ValueError("a pack needs at least one agent id")
    pid = os.getpid()
    members: dict[str, _Member] = {}  # step key -> member
    for i in agent_ids:
        cfg = AgentConfig.from_scenario(scenario, i, strategy=strategy, dissemination=dissemination)
        m = _Member(AgentCore(cfg, pid=pid), keys.ack_key(fleet, i), _agent_logger(i, level=log_level, log_dir=log_dir))
        m.log.info("agent %d (%s) fleet %s, packed with %d others in process %d, connecting to %s", i,
                   "leader" if cfg.is_leader else "follower", fleet, len(agent_ids) - 1, pid, ",".join(connect))
        members[keys.step_key(fleet, i)] = m
    log.info("pack of %d agents (%s) fleet %s connecting to %s", len(agent_ids), ",".join(map(str, agent_ids)), fleet,
             ",".join(connect))
    config = make_config(mode="client", connect=list(connect), connect_timeout_ms=int(world_timeout * 1000))
    with Bus(config, inbox=Inbox(max_items=INBOX_MAX_ITEMS)) as bus:
        stop_signal = stop_on_signals(bus)
        limit = message_max_bytes(len(scenario.agents))
        for step_key in members:  # every subscription before any token: no first step is lost on the way
            bus.subscribe(step_key, "step", max_bytes=limit)
        bus.watch_liveliness(keys.world_token(fleet), "world")
        for i in agent_ids:
            bus.declare_token(keys.agent_token(fleet, i))
        for key, m in members.items():
            m.log.info("ready: listening on %s", key)
        cpu = _CpuSplit()
        try:
            return _loop(bus, members, cpu, fleet=fleet, world_timeout=world_timeout, t_open=time.monotonic(),
                         stop_signal=stop_signal, rejoin_grace=rejoin_grace)
        finally:
            for m in members.values():  # (the process's CPU is the pack's: said once, in its own log)
                m.log.info("core: %.3f s of CPU over %d steps, in a pack", m.cpu.core, m.cpu.steps)
            log.info("pack %s", cpu.summary())


def _worst(codes: Sequence[int]) -> int:
    for code in (EXIT_REFUSED, EXIT_LOST_WORLD, EXIT_NO_WORLD, EXIT_SIGNAL):
        if code in codes:
            return code
    return 0


def _loop(
    bus: Bus, members: dict[str, _Member], cpu: _CpuSplit, *, fleet: str, world_timeout: float, t_open: float,
    stop_signal: dict, rejoin_grace: float,
) -> int:
    """Steps in, each to its agent's core, acks out, until every agent is over (as auvfleet.agents.shell._loop, K times)."""
    seen_world = False
    cut_off_since: float | None = None
    live = len(members)
    while True:
        item = bus.inbox.get(timeout=1.0 if cut_off_since is None else 0.25)
        if cut_off_since is not None and time.monotonic() - cut_off_since > rejoin_grace:
            gone = time.monotonic() - cut_off_since
            for m in members.values():
                if m.done is None:
                    m.done = 0 if m.core.mode in (Mode.ARRIVED, Mode.STOPPED) else EXIT_LOST_WORLD
                    m.log.warning("world token gone for %.1f s (%s): exiting (mode %s, stop %d)", gone,
                                  "our link holds" if bus.linked() else "no link to the fleet", m.core.mode.value,
                                  m.core.k)
            return _worst([m.done for m in members.values() if m.done is not None])
        if item is None:
            if not seen_world and time.monotonic() - t_open > world_timeout:
                log.error("no world on fleet %s after %.0f s; giving up", fleet, world_timeout)
                return EXIT_NO_WORLD
            continue
        if item.tag == "signal":
            log.warning("signal %s: exiting", stop_signal["sig"])
            return EXIT_SIGNAL
        if item.tag == "world":
            if item.kind == "put":
                seen_world = True
                if cut_off_since is not None:
                    log.warning("link to the fleet back after %.1f s", time.monotonic() - cut_off_since)
                    cut_off_since = None
            elif all(m.done is not None or m.core.mode in (Mode.ARRIVED, Mode.STOPPED) for m in members.values()):
                log.warning("world token vanished: exiting")
                return _worst([m.done or 0 for m in members.values()])
            elif cut_off_since is None:
                cut_off_since = time.monotonic()
                log.warning("world token vanished: waiting up to %.0f s for it", rejoin_grace)
            continue
        if item.tag != "step":
            continue
        m = members.get(item.key)
        if m is None or m.done is not None:
            continue  # (a step to an agent that is over: the world has counted it out)
        if bus.inbox.overflow:
            for key, n in bus.inbox.take_overflow().items():
                owner = members.get(key, m)
                owner.core.reject(f"{key}: {n} inputs dropped, the inbox was full", count=n)
        if item.refused is not None:
            m.core.reject(f"step: {item.refused}")
            continue
        cpu.before_step()
        m.cpu.before_step()
        ack = m.core.on_step_bytes(item.payload)
        m.cpu.after_step()
        cpu.after_step()
        for line in m.core.log:
            m.log.info("%s", line)
        m.core.log.clear()
        if ack is None:
            continue
        bus.publish(m.ack_key, ack, block=False)  # lost or dropped: the world re-sends the step
        if m.core.mode is Mode.STOPPED and m.core.shutdown_received:
            if m.core.shutdown_reason.startswith("protocol version mismatch"):
                m.log.error("refused by the world: %s", m.core.shutdown_reason)
                m.done = EXIT_REFUSED
            else:
                m.log.info("shut down by the world; lost rounds %s", m.core.lost_rounds)
                m.done = 0
            live -= 1
            if live == 0:
                return _worst([m.done for m in members.values() if m.done is not None])
