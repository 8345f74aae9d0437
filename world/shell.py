"""The world process's thin Zenoh shell: waits for the agents, drives the core, writes the record.

It subscribes to every agent's ack key and to the agents' liveliness tokens,
declares its own token, waits until every expected agent is alive (the readiness
handshake: an agent declares its token only after subscribing to its step key),
then runs the core: publish the steps of a batch, collect the acks, advance.
Steps that stay unanswered are re-sent (agents answer duplicates idempotently),
so a put lost on the way cannot stall the run. ``speed`` paces virtual time at
``speed`` times wall time. On SIGINT/SIGTERM the run is aborted and a valid
partial record is still written. The core's journal is appended to ``events.jsonl``
as the run goes (world/events.py), flushed before every wait for input: a SIGKILL of
the world leaves every instant up to the kill on disk, and the record can be rebuilt
from it (``auvfleet record RUN_DIR``). While an observer (``auvfleet view``) subscribes,
the same lines also go to ``auv/<fleet>/world/view``, never waited for (world/observe.py).
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from auvfleet.protocol import keys
from auvfleet.protocol.codec import encode
from auvfleet.protocol.limits import message_max_bytes
from auvfleet.protocol.messages import Progress
from auvfleet.protocol.scenario import Scenario
from auvfleet.protocol.security import Security
from auvfleet.protocol.transport import Bus, InboxItem
from auvfleet.protocol.zenoh_config import make_config

from .core import WorldCore
from .disk import DiskError, aborted_by
from .events import EventsWriter, write_record
from .freeze import FreezeWatch, LinkHold
from .observe import Observers
from .record import apply_outcome, build_record, exit_code

__all__ = ["default_startup_timeout", "run_world", "write_record"]

#: start-up CPU of one agent process on this kind of machine (interpreter, numpy,
#: pydantic, scipy, zenoh, its config): about 0.9 s, measured; twice that is allowed
_STARTUP_CPU_S = 2.0


def default_startup_timeout(n_agents: int, *, cores: int | None = None) -> float:
    """Seconds to allow a fleet of ``n_agents`` processes to come up: 30 s + 2 s x agents / cores.

    Processes started together share the cores while they import: 100 agents on 2
    cores took 45 s to come up here, so a fixed 30 s fails a large fleet that is only
    slow, not stuck. One or two agents keep about 30 s.
    """
    cores = cores or os.cpu_count() or 1
    return 30.0 + _STARTUP_CPU_S * max(0, int(n_agents)) / max(1, cores)

log = logging.getLogger("auvfleet.world")

#: what the world refuses on the fleet's keys it does not take input from: (reason, why)
_NOT_OURS = {
    "progress": ("not from the world", "progress not published by the world"),
    "view": ("not from the world", "a view not published by the world"),
}

#: write events.jsonl from a thread of its own (world/events.py)? Measured (docs/performance.md, "The
#: journal off the mission loop"): it takes ~65 us a stop off the loop but the mission is no faster and
#: the world spends 10-18 % more CPU on 2 cores (the hand-over's wake-ups), so the loop writes it itself,
#: after each batch has left, before it waits for the acks
JOURNAL_THREAD = False

RESEND_AFTER_S = 0.5
PROGRESS_EVERY_S = 0.1


class _Unanswered:
    """When each agent's outstanding step was first sent: which to re-send, which never answer."""

    def __init__(self, timeout: float | None, *, exempt: Sequence[int] = ()) -> None:
        self.timeout = timeout
        self.exempt = frozenset(exempt)
        self._sent: dict[int, float] = {}  # agent -> when its outstanding step first left

    def sent(self, agent_id: int, now: float) -> None:
        """A new step left for ``agent_id`` (not a re-send)."""
        self._sent[agent_id] = now

    def due(self, core: WorldCore, now: float, after: float) -> list[tuple[int, bytes]]:
        """The outstanding steps first sent more than ``after`` s ago (to re-send)."""
        return [(i, b) for i, b in core.outstanding() if now - self._sent.get(i, now) >= after]

    def overdue(self, core: WorldCore, now: float) -> list[int]:
        """The agents waited for whose step has gone unanswered for longer than the timeout."""
        if self.timeout is None:
            return []
        return [i for i in sorted(core.waiting)
                if i not in self.exempt and now - self._sent.get(i, now) > self.timeout]


def run_world(
    *,
    scenario: Scenario,
    fleet: str,
    connect: Sequence[str],
    out_dir: Path,
    seed: int | None = None,
    strategy: str | None = None,
    dissemination: str | None = None,
    speed: float | None = None,
    startup_timeout: float | None = None,
    stall_timeout: float = 60.0,
    listen: Sequence[str] = (),
    forced: Sequence[str] = (),
    answer_timeout: float | None = 30.0,
    exempt: Sequence[int] = (),
    security: Security | None = None,
) -> int:
    """Run the world process. Returns the exit code of the record's outcome (auvfleet.world.record.EXIT_CODES).

    With ``listen`` the world's own session is the fleet's router (the agents and the
    launcher connect to it): a step and its ack then cross one link each way instead
    of two. Otherwise it is a client of the router at ``connect``. ``forced``: the
    refusals (auvfleet.plan.refusals) the user overrode with ``--force``, for the record.

    An agent that has not answered its step for ``answer_timeout`` seconds of wall time
    while its liveliness token is still there (a hung process, or a token someone else
    declared on its key) is counted dead with a ``timeout`` fault, and the mission goes
    on without it (None: wait for it forever, up to ``stall_timeout`` for the whole
    fleet). Agents in ``exempt`` (started by hand, perhaps in a debugger) never time out.

    ``security``: the world's profile (auvfleet.protocol.security; with ``listen``, the router's too).
    """
    keys.validate_fleet(fleet)
    if startup_timeout is None:
        startup_timeout = default_startup_timeout(len(scenario.agents))
    from .field_io import field_for  # (the scenario's current field, when it is one: read here, the shell)

    core = WorldCore(scenario, seed=seed, strategy=strategy, dissemination=dissemination, transport="zenoh", forced=forced,
                     field=field_for(scenario))
    events = EventsWriter(out_dir, background=JOURNAL_THREAD)
    events.write(core.drain_journal())  # the header: the journal exists from the start
    expected = set(core.ids)
    alive: set[int] = set()
    if listen:
        config = make_config(mode="router", listen=list(listen), connect=list(connect), security=security)
    else:
        config = make_config(mode="client", connect=list(connect), security=security)
    with events, Bus(config) as bus:
        interrupted: dict[str, Any] = {"sig": None}

        def on_signal(signum, frame):  # noqa: ARG001 - signal API
            interrupted["sig"] = signum
            bus.inbox.put_nowait(InboxItem(tag="signal", key="", payload=b""))

        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):  # (a hang-up too: a record, not a rebuild)
            signal.signal(sig, on_signal)
        # everything under the fleet's keys but the world's own publications: acks, and
        # whatever else anyone puts there, refused and counted by key and reason
        prefix = keys.fleet_prefix(fleet)
        bus.subscribe(prefix + "**", "fleet", max_bytes=message_max_bytes(len(expected)), remote_only=True)
        bus.watch_liveliness(keys.agent_token_wildcard(fleet), "agent")
        bus.declare_token(keys.world_token(fleet))
        journal = Observers(bus, fleet, events)  # events.jsonl, and the view while anyone watches
        progress_key = keys.progress_key(fleet)
        unanswered = _Unanswered(answer_timeout, exempt=exempt)
        freeze = FreezeWatch()
        held_deaths: dict[int, float] = {}  # agent -> wall clock its token went, held (a freeze of ours, our link)
        link = LinkHold()  # a client world's own link to its router (world/freeze.py)
        settling: dict[int, float] = {}  # agent -> monotonic time its loss waits for: did our link go with it?
        returned: set[int] = set()  # settling agents whose token is back already (decided when they settle)
        lost_at: dict[int, float] = {}  # agent -> monotonic time its token last went (a client world)

        def readmit(agent_id: int) -> None:
            if core.on_agent_back(agent_id):
                log.warning("agent %d is back (liveliness token again) at t=%.3f: re-admitted", agent_id, core.t)
            else:
                log.warning("agent %d is back at t=%.3f, but has nothing to rejoin (it had finished)", agent_id, core.t)

        def why_held() -> str:
            return "freeze" if freeze.recent() else "link's outage" if link.down_since is not None else ""

        def link_down(now: float) -> None:
            if link.went(now):
                log.warning("this world's link to its router is down at t=%.3f: agents' lost tokens "
                            "held for up to %.0f s", core.t, link.hold_s)
        log.info("world for %s (fleet %s): waiting for agents %s", scenario.name, fleet, sorted(expected))

        def publish(out: list[tuple[int, bytes]], *, new: bool = True) -> None:
            # never waits on a receiver that does not read (a frozen agent): a step
            # that cannot leave is dropped and re-sent until it is acknowledged
            now = time.monotonic()
            for agent_id, data in out:
                bus.publish(keys.step_key(fleet, agent_id), data, block=False)
                if new:
                    unanswered.sent(agent_id, now)

        def refuse(item: InboxItem, reason: str, why: str, source: int | None = None) -> None:
            core.reject_input(f"{item.key}: {why}", source=source, key=item.key[len(prefix):], reason=reason)

        def handle(item: InboxItem) -> None:
            if bus.inbox.overflow:
                for key, n in bus.inbox.take_overflow().items():
                    core.reject_input(f"{key}: {n} inputs dropped, the inbox was full", source=None,
                                      key=key[len(prefix):] if key.startswith(prefix) else key,
                                      reason="inbox full", count=n)
            if item.tag == "signal":
                name = signal.Signals(interrupted["sig"]).name
                log.warning("%s: aborting the run", name)
                core.abort(f"interrupted by signal {interrupted['sig']} ({name})")
                return
            if item.refused is not None:
                refuse(item, "too large", item.refused)
                return
            if item.tag == "fleet":
                role = keys.classify(item.key, fleet)
                if role == "step":  # forged: counted, and what its agent may make of it said (world/forgery.py)
                    try:
                        whose: int | None = keys.agent_id_from_key(item.key)
                    except ValueError:
                        whose = None
                    core.on_forged_step(whose, item.key[len(prefix):], item.payload)
                    return
                if role != "ack":
                    refuse(item, *_NOT_OURS.get(role, ("unexpected key", "nothing is published on this key")))
                    return
            try:
                agent_id = keys.agent_id_from_key(item.key)
            except ValueError:
                if item.kind == "put":  # (a token's going is not a second input)
                    refuse(item, "unknown agent", "no agent id in the key")
                return
            if item.tag == "agent":
                if agent_id not in expected:
                    if item.kind == "put":
                        refuse(item, "unknown agent", f"liveliness token of agent {agent_id}, not in the scenario")
                    return
                if item.kind == "put":
                    alive.add(agent_id)
                    if agent_id in settling and not why_held():
                        returned.add(agent_id)  # ours or its own link? decided when it settles
                        return
                    if held_deaths.pop(agent_id, None) is not None:
                        settling.pop(agent_id, None)
                        returned.discard(agent_id)
                        log.warning("agent %d is back after our %s: it goes on", agent_id, why_held())
                        return
                    if core.started and core.vehicles[agent_id].status == "dead":
                        readmit(agent_id)
                else:
                    alive.discard(agent_id)
                    if core.started and freeze.recent():
                        # our own freeze cut its link (its lease expired while we were stopped):
                        # it is waiting for our token to come back; give it the time to reconnect
                        log.warning("agent %d's token went just after a freeze of this world: holding it "
                                    "for %.0f s", agent_id, freeze.hold_s)
                        held_deaths.setdefault(agent_id, time.time())
                    elif core.started and not listen:
                        # a client of the fleet's router: our own link may have gone, and every
                        # agent's token with it (they wait for ours, their --rejoin-grace, and Zenoh
                        # reconnects us); the first tokens can go before the link is seen gone, so
                        # each loss waits LinkHold.settle_s before it counts
                        now = time.monotonic()
                        lost_at[agent_id] = now
                        running = [i for i in core.ids if core.vehicles[i].status == "running"]
                        burst = len(running) > 1 and all(now - lost_at.get(i, -1e9) < link.settle_s for i in running)
                        if burst or not bus.linked():  # (every agent at once: the reconnection can be that quick)
                            link_down(now)
                        held_deaths.setdefault(agent_id, time.time())
                        settling[agent_id] = now + link.settle_s
                        returned.discard(agent_id)
                    elif core.started:
                        log.warning("agent %d died (liveliness token gone) at t=%.3f", agent_id, core.t)
                        core.on_agent_dead(agent_id, noticed_at=time.time())
                return
            if core.started:
                core.on_ack(agent_id, item.payload)
            else:
                refuse(item, "before the mission", "ack before the mission started", source=agent_id)

        # ---- readiness handshake, its progress published while it lasts
        t_wait = time.monotonic()
        told = {"up": -1, "at": 0.0}

        def tell_start_up() -> None:
            up = len(expected & alive)
            now = time.monotonic()
            # on each change (at most every PROGRESS_EVERY_S), and once a second regardless:
            # a launcher that subscribed late still hears how far the start-up got
            changed = up != told["up"] and (now - told["at"] >= PROGRESS_EVERY_S or up == len(expected))
            if changed or now - told["at"] >= 1.0:
                told.update(up=up, at=now)
                bus.publish(progress_key, block=False, payload=encode(Progress(
                    **{**core.progress(), "live": up, "starting": True, "agents": len(expected)}
                )))

        while not expected <= alive:
            tell_start_up()
            if core.done:
                break
            left = startup_timeout - (time.monotonic() - t_wait)
            if left <= 0:
                missing = sorted(expected - alive)
                core.abort(f"agents {missing} did not come up within {startup_timeout:.0f} s")
                log.error("%s", core.aborted)
                break
            item = bus.inbox.get(timeout=min(left, 0.5))
            if item is not None:
                handle(item)
        tell_start_up()
        started_at = time.time()
        t_mission = time.perf_counter()
        cpu_mission = time.process_time()
        if not core.done:
            log.info("all agents alive; mission starts")
            publish(core.start())
        last_progress = 0.0
        logged = {"n": 0}
        last_activity = time.monotonic()
        next_check = last_activity + RESEND_AFTER_S
        wall0 = time.monotonic()
        t_virtual0 = core.t
        while not core.done:
            if core.ready:
                wait = 0.0
                if speed and core.next_time is not None:
                    wait = (wall0 + (core.next_time - t_virtual0) / speed) - time.monotonic()
                if wait <= 0:
                    publish(core.advance())
                    last_activity = time.monotonic()
                    now = time.monotonic()
                    if now - last_progress > PROGRESS_EVERY_S:
                        last_progress = now
                        bus.publish(progress_key, encode(Progress(**core.progress())), block=False)
                    continue
                journal.write(core.drain_journal())  # what the applied batch made known
                item = bus.inbox.get(timeout=min(wait, 0.5))
            else:
                journal.write(core.drain_journal())  # after the batch left: off the steps' path
                item = bus.inbox.get(timeout=RESEND_AFTER_S)
            if events.failed is not None:  # the file system refused the journal (world/disk.py): stop cleanly
                log.error("%s", events.failed)
                core.abort(events.failed)
                break
            if item is not None:
                taken = core.acks_taken
                handle(item)
                if core.refused:  # an agent refused (its protocol version): it is told why
                    for i, _ in core.refused:
                        log.error("agent %d refused: %s", i, core.vehicles[i].fault["why"])
                    publish(core.refused, new=False)
                    core.refused.clear()
                if core.acks_taken != taken:  # an agent answered (junk on its key is not an answer)
                    last_activity = time.monotonic()
            # on the clock, not on a quiet inbox: a flood of junk must not starve the re-sends
            now = time.monotonic()
            while len(core.freezes) < len(freeze.freezes):  # (noticed by the heartbeat's thread)
                at, gap = freeze.freezes[len(core.freezes)]
                log.warning("this world was frozen for %.1f s (SIGSTOP, a debugger, a paused machine?)", gap)
                core.note_freeze(at=at, for_s=gap)
            if settling and link.down_since is None and not bus.linked():
                link_down(now)
            outage = link.poll(now, linked=link.down_since is not None and bus.linked())
            if outage is not None:
                log.warning("this world's link to its router is back after %.1f s", outage)
                core.note_link_outage(at=time.time(), for_s=outage)
            why = why_held()
            for i in sorted(i for i in returned if now >= settling[i]):  # settled, its token back
                went = held_deaths.pop(i)
                settling.pop(i)
                returned.discard(i)
                if why:
                    log.warning("agent %d is back after our %s: it goes on", i, why)
                else:  # its own link went and came back: dead then, re-admitted now
                    log.warning("agent %d died (liveliness token gone) at t=%.3f", i, core.t)
                    core.on_agent_dead(i, noticed_at=went)
                    readmit(i)
            if held_deaths and not freeze.recent(now) and not link.holding(now):  # not back in time: dead after all
                for i in sorted(i for i in held_deaths if now >= settling.get(i, 0.0)):
                    if why:
                        log.warning("agent %d did not come back after our %s: counted dead at t=%.3f", i, why, core.t)
                    else:
                        log.warning("agent %d died (liveliness token gone) at t=%.3f", i, core.t)
                    core.on_agent_dead(i, noticed_at=held_deaths.pop(i))
                    settling.pop(i, None)
            if not held_deaths and link.down_since is not None and not link.holding(now):
                link.clear()
            if not core.ready and not core.done and now >= next_check:
                next_check = now + RESEND_AFTER_S / 4
                if now - last_activity > stall_timeout:
                    core.stalled(stall_timeout)
                    break
                for i in unanswered.overdue(core, now):
                    log.warning("agent %d: no answer to step %d for %.0f s: counted dead (timeout)",
                                i, core.vehicles[i].outstanding, answer_timeout)
                    core.mark_fault(i, "timeout", f"no answer to its step for {answer_timeout:g} s, "
                                    "its liveliness token still there (a hung process, or a token held by another)",
                                    noticed_at=time.time())
                    core.on_agent_dead(i)
                resend = unanswered.due(core, now, RESEND_AFTER_S)
                if resend:
                    log.info("re-sending %d unanswered step(s) to %s", len(resend), [i for i, _ in resend])
                    publish(resend, new=False)
                continue
            if item is None:
                continue
            if core.rejected_world > logged["n"]:
                for r in core.rejections[logged["n"]:logged["n"] + 20]:
                    log.warning("rejected input (source %s): %s", r["source"], r["why"])
                if core.rejected_world > logged["n"] + 20:
                    log.warning("... %d more rejected inputs", core.rejected_world - logged["n"] - 20)
                logged["n"] = core.rejected_world
        mission_s = time.perf_counter() - t_mission
        freeze.close()
        mission_cpu_s = time.process_time() - cpu_mission
        publish(core.shutdown_steps(("aborted: " + core.aborted)[:200] if core.aborted else "mission complete"))
        journal.write(core.drain_journal(), final=True)  # the last facts and the end
        record = build_record(core)
        record["wall_s"] = mission_s
        record["mission_s"] = mission_s
        record["world_cpu_s"] = mission_cpu_s  # the world process's CPU time over the mission (all threads)
        record["started_at"] = started_at
        if events.failed is not None and record.get("aborted") != events.failed:  # (refused at the very end)
            record["aborted"] = events.failed
            apply_outcome(record)
        try:
            write_record(record, out_dir)
            log.info("record written to %s (outcome %s)", out_dir / "summary.json", record["outcome"])
        except DiskError as exc:  # the journal is what is left: say what of it is whole
            said = events.failed or aborted_by(exc, out_dir / "summary.json", t=core.t, whole=events.whole(),
                                               run_dir=out_dir)
            record["aborted"] = said
            apply_outcome(record)
            log.error("%s", said)
            print(f"world: aborted: {said}", file=sys.stderr, flush=True)
        bus.publish(progress_key, encode(Progress(**{**core.progress(), "done": True,
                                                     "aborted": (record["aborted"] or None) and record["aborted"][:1000]})),
                    block=False)
        log.info("view: %s", journal.summary())
        for aid, a in record["agents"].items():
            if a["fault"] is not None:
                log.warning("agent %s: %s: %s", aid, a["fault"]["kind"], a["fault"]["why"])
        # give the shutdown steps a moment to leave before the session closes
        time.sleep(0.05)
    return exit_code(record["outcome"])
