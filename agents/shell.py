"""The agent process's thin Zenoh shell: open the session, feed the core, publish its acks.

One process per AUV. It subscribes to its step key, declares its liveliness token
(only after the subscription, so the world's first step cannot be lost on the
way), watches the world's token, and then loops: a step in, the core's ack out.
It exits when the world shuts it down, when the world's token vanishes (nobody
left to talk to), or on SIGINT/SIGTERM. Bad input never crashes it: the core
rejects and counts it.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import time
from pathlib import Path
from typing import Sequence

from auvfleet.protocol import keys
from auvfleet.protocol.codec import DecodeError, decode_step
from auvfleet.protocol.limits import message_max_bytes
from auvfleet.protocol.scenario import Scenario
from auvfleet.protocol.security import Security
from auvfleet.protocol.transport import Bus, InboxItem
from auvfleet.protocol.zenoh_config import make_config

from .config import AgentConfig
from .core import AgentCore, Mode

__all__ = ["run_agent", "setup_logging"]

log = logging.getLogger("auvfleet.agent")

#: exit code of an agent the world refused (its protocol version is not the world's)
EXIT_REFUSED = 5


def setup_logging(*, name: str, level: str, log_file: Path | None) -> logging.Logger:
    """Log to the process's own log file in the run directory, if given, else to stderr.

    With a log file, records go to stderr too only when it is a terminal (someone
    started the process by hand): the launcher sends a process's stderr to its own file
    (``agent-N.stderr``), which then holds only what the logger did not (tracebacks,
    prints, the zygote's notes), not a second copy of ``agent-N.log``.
    """
    logger = logging.getLogger("auvfleet")
    logger.setLevel(getattr(logging, level.upper(), logging.INFO))
    fmt = logging.Formatter(f"%(asctime)s {name} %(levelname)s %(message)s")
    tee = log_file is None or sys.stderr.isatty()
    handlers: list[logging.Handler] = [logging.StreamHandler()] if tee else []
    if log_file is not None:
        log_file.parent.mkdir(parents=True, exist_ok=True)
        handlers.append(logging.FileHandler(log_file, mode="a", encoding="utf-8"))
    logger.handlers.clear()
    for h in handlers:
        h.setFormatter(fmt)
        logger.addHandler(h)
    logger.propagate = False
    return logger


def _describe_step(data: bytes) -> str:
    try:
        step = decode_step(data)
    except DecodeError:
        return "<undecodable>"
    return f"step {step.step}: " + ", ".join(
        e.type + (f"(src={e.src})" if e.type == "rx" else f"(t={getattr(e, 't', 0):.3f})") for e in step.events
    )


class _CpuSplit:
    """This process's CPU time before its first step and after it, and the core's share (a log line)."""

    def __init__(self) -> None:
        self.first: float | None = None  # process CPU at the first step
        self.core = 0.0  # CPU of the main thread inside the core's steps
        self.steps = 0
        self._t = 0.0

    def before_step(self) -> None:
        if self.first is None:
            self.first = time.process_time()
        self._t = time.thread_time()

    def after_step(self) -> None:
        self.core += time.thread_time() - self._t
        self.steps += 1

    def summary(self) -> str:
        now = time.process_time()
        first = now if self.first is None else self.first
        per = f", {1e6 * (now - first) / self.steps:.0f} us a step" if self.steps else ""
        return (f"cpu: {first:.3f} s to the first step; {now - first:.3f} s from it over {self.steps} steps{per}, "
                f"{self.core:.3f} s of it in the core")


def run_agent(
    *,
    scenario: Scenario,
    agent_id: int,
    fleet: str,
    connect: Sequence[str],
    strategy: str | None = None,
    dissemination: str | None = None,
    world_timeout: float = 60.0,
    rejoin: bool = False,
    rejoin_grace: float = 10.0,
    security: Security | None = None,
) -> int:
    """Run one agent process until the mission ends. Returns the exit code.

    ``rejoin``: the mission is already running (this agent's process was restarted): the
    world re-admits it with a resync instead of a start. ``rejoin_grace``: how long to
    wait for the link to come back when it went with the world's token (frozen past the
    lease, a network cut) before giving up. ``security``: this agent's profile
    (protocol.security), None for plain tcp.
    """
    keys.validate_fleet(fleet)
    cfg = AgentConfig.from_scenario(scenario, agent_id, strategy=strategy, dissemination=dissemination)
    core = AgentCore(cfg, pid=os.getpid())
    step_key = keys.step_key(fleet, agent_id)
    ack_key = keys.ack_key(fleet, agent_id)
    log.info("agent %d (%s) fleet %s connecting to %s", agent_id, "leader" if cfg.is_leader else "follower", fleet, ",".join(connect))
    # wait for the router as long as for the world: it may be the world itself, still starting
    config = make_config(mode="client", connect=list(connect), connect_timeout_ms=int(world_timeout * 1000),
                         security=security)
    with Bus(config) as bus:
        stop_signal = stop_on_signals(bus)
        # a step larger than any the world sends in this fleet is refused unread
        bus.subscribe(step_key, "step", max_bytes=message_max_bytes(len(scenario.agents)))
        bus.watch_liveliness(keys.world_token(fleet), "world")
        bus.declare_token(keys.agent_token(fleet, agent_id))
        log.info("ready: listening on %s%s", step_key,
                 " (rejoining a running mission: the world re-admits us with a resync)" if rejoin else "")
        t_open = time.monotonic()
        cpu = _CpuSplit()
        try:
            return _loop(bus, core, cpu, ack_key=ack_key, fleet=fleet, world_timeout=world_timeout, t_open=t_open,
                         stop_signal=stop_signal, rejoin_grace=rejoin_grace)  # fmt: skip
        finally:
            log.info("%s", cpu.summary())


def stop_on_signals(bus: Bus) -> dict:
    """SIGINT and SIGTERM put a ``signal`` item in the bus's inbox (the main loop then exits 130).

    Returns ``{"sig": None}``, where the handler writes the signal's number.
    """
    stop_signal: dict = {"sig": None}

    def on_signal(signum, frame):  # noqa: ARG001 - signal API
        stop_signal["sig"] = signum
        bus.inbox.put_nowait(InboxItem(tag="signal", key="", payload=b""))

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    return stop_signal


def _loop(
    bus: Bus, core: AgentCore, cpu: "_CpuSplit", *, ack_key: str, fleet: str, world_timeout: float, t_open: float,
    stop_signal: dict, rejoin_grace: float = 10.0,
) -> int:
    """Steps in, acks out, until the world shuts this agent down or goes away; returns the exit code."""
    seen_world = False
    cut_off_since: float | None = None  # our own link went with the world's token: waiting to rejoin
    while True:
        item = bus.inbox.get(timeout=1.0 if cut_off_since is None else 0.25)
        if cut_off_since is not None:
            gone = time.monotonic() - cut_off_since
            # our own link may hold while the world is cut off beyond it (behind a host's
            # router, issue 14): only the grace tells a world gone from a partition
            if gone > rejoin_grace:
                log.warning("world token gone for %.1f s (%s): exiting (mode %s, stop %d)", gone,
                            "our link holds" if bus.linked() else "no link to the fleet", core.mode.value, core.k)
                return 0 if core.mode in (Mode.ARRIVED, Mode.STOPPED) else 4  # auvfleet.faults.LOST_WORLD_RC
        if item is None:
            if not seen_world and time.monotonic() - t_open > world_timeout:
                log.error("no world on fleet %s after %.0f s; giving up", fleet, world_timeout)
                return 3
            continue
        if item.tag == "signal":
            log.warning("signal %s: exiting", stop_signal["sig"])
            return 130
        if item.tag == "world":
            if item.kind == "put":
                seen_world = True
                if cut_off_since is not None:
                    log.warning("link to the fleet back after %.1f s: waiting for the world to re-admit us",
                                time.monotonic() - cut_off_since)
                    cut_off_since = None
                log.debug("world is alive")
            elif core.mode in (Mode.ARRIVED, Mode.STOPPED):
                log.warning("world token vanished: exiting (mode %s, stop %d)", core.mode.value, core.k)
                return 0
            elif cut_off_since is None:
                # the world went, or our own link did (we were frozen past our lease, or the
                # network was cut): Zenoh reconnects by itself, the world's token comes back
                # and the world re-admits us with a resync (issue 12)
                cut_off_since = time.monotonic()
                log.warning("world token vanished (mode %s, stop %d; %s): waiting up to %.0f s for it",
                            core.mode.value, core.k, "our link holds" if bus.linked() else "our link is down",
                            rejoin_grace)
            continue
        if item.tag != "step":
            continue
        if bus.inbox.overflow:
            for key, n in bus.inbox.take_overflow().items():
                core.reject(f"{key}: {n} inputs dropped, the inbox was full", count=n)
        if item.refused is not None:
            core.reject(f"step: {item.refused}")
            continue
        if log.isEnabledFor(logging.DEBUG):
            log.debug("in  %s", _describe_step(item.payload))
        cpu.before_step()
        ack = core.on_step_bytes(item.payload)
        cpu.after_step()
        for line in core.log:
            log.info("%s", line)
        core.log.clear()
        if ack is None:
            continue
        bus.publish(ack_key, ack, block=False)  # lost or dropped: the world re-sends the step
        if log.isEnabledFor(logging.DEBUG):
            from auvfleet.protocol.codec import decode_ack

            a = decode_ack(ack)
            log.debug("out ack %d: %s (mode %s)", a.step, ", ".join(x.type for x in a.actions) or "-", core.mode.value)
        if core.mode is Mode.STOPPED and core.shutdown_received:
            if core.shutdown_reason.startswith("protocol version mismatch"):
                log.error("refused by the world: %s", core.shutdown_reason)
                return EXIT_REFUSED
            log.info("shut down by the world; lost rounds %s", core.lost_rounds)
            return 0
