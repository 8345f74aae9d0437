"""The world simulator's sans-IO core: virtual-time event queue and acknowledgement-based advance.

The world owns true time, the vehicles (dynamics, clocks, GPS), the current field
and the radio relay. It runs a discrete-event simulation: :meth:`WorldCore.advance`
pops every event of the earliest instant, turns them into one
:class:`~protocol.messages.Step` per vehicle concerned, and waits until each of
those agents has answered with its :class:`~protocol.messages.Ack`
(:meth:`WorldCore.on_ack`). Only then are the actions applied, in agent-id order
(so the order in which acks arrive over the network cannot change the run), and
virtual time may move on. Same scenario + same seed => same record, whatever the
transport.

Within one instant, a vehicle that commands a dive is still surfaced until the
instant is over: frames sent at that instant (zero latency) still reach it. Timers
fire after all radio traffic of their instant, in increasing ``patience`` (each group
after the radio the groups before it caused). A dive cancels the vehicle's timers,
except an end-of-instant timer (set for "now"), which fires once the instant's radio
is quiet while the vehicle is still at the surface.

An agent may ask to *gather* its report children's frames (``Listen.gather``): from
its surfacing on, its inputs are held until a report frame from each has arrived, or
until the instant's radio is quiet, and then handed over in one step, in the order
they arrived. Nothing moves in virtual time; the agent sees the same events in fewer
steps, which is what a step costs (one process wake-up and round trip).

Every fact the record is built from (a stop, an estimate, a connectivity snapshot, a
vehicle's status, a rejection, the counters) is also appended to :attr:`WorldCore.journal`
as it happens (world/journal.py), for the shell to drain and write after each batch.

This file is the queue and the advance (acks in, steps out, a batch's actions applied);
the class's other behaviour has files of its own: :mod:`auvfleet.world.dives` (surfacing with a
fix, a dive with the current, u_max), :mod:`world.membership` (agents refused, dead,
re-admitted, their faults) and :mod:`world.facts` (stops, estimates, leadership and
connectivity as recorded); :mod:`auvfleet.world.vehicle` is a vehicle's true state and
:mod:`world.queue` the order of events within an instant.
"""

from __future__ import annotations

import heapq
import math
from typing import Any, Sequence

import numpy as np

from auvfleet.mission.schedule import waypoint_schedule
from auvfleet.protocol.codec import DecodeError, decode_ack, encode, peek_frame_kind
from auvfleet.protocol.messages import PROTOCOL_VERSION, Rx, Shutdown, Start, Step, Timer, step_of, version_mismatch
from auvfleet.protocol.scenario import Scenario

from .clock import VehicleClock
from .dives import Dives
from .facts import Facts
from .forgery import Forgery
from .journal import header
from .membership import Membership
from .queue import PRIO_RADIO as _PRIO_RADIO
from .queue import PRIO_TIMER as _PRIO_TIMER
from .relay import Geometry, Relay
from .physics import DivePhysics
from .vehicle import Vehicle as _Vehicle

__all__ = ["WorldCore", "Outgoing", "WorldError"]

Outgoing = tuple[int, bytes]


class WorldError(RuntimeError):
    """An inconsistency inside the world simulator (a bug, not bad input)."""


class WorldCore(Membership, Dives, Facts, Forgery):
    """Discrete-event world: events in (acks, deaths), steps out."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        seed: int | None = None,
        strategy: str | None = None,
        dissemination: str | None = None,
        transport: str = "inproc",
        forced: Sequence[str] = (),
        field: Any = None,
    ) -> None:
        """``field``: the current field (world/field.py) of a ``current.model = "field"`` scenario,
        read by the shell (world/field_io.py, load_field); not needed to rebuild a record."""
        self.scn = scenario
        self.forced = [str(f) for f in forced]  # refusals overridden by the user (--force), recorded
        self.seed = scenario.seed if seed is None else int(seed)
        self.strategy = strategy or scenario.strategy
        self.dissemination = dissemination or scenario.dissemination
        self.transport = transport
        m = scenario.mission
        self.t = m.t0
        self.schedule = waypoint_schedule(t0=m.t0, t_target=m.t_target, epsilon=m.epsilon, gamma=m.gamma)
        # the latest instant a run may reach: the mission, a margin, and the worst clock error
        stops = self.schedule.last_stop + 1
        clock_slack = max(
            abs(a.clock.offset) + stops * (abs(a.clock.tau) + 4 * a.clock.tau_std)
            + abs(a.clock.skew) / (1 - abs(a.clock.skew)) * (m.t_target - m.t0)
            for a in scenario.agents
        )
        self.t_end = (
            m.t_target + 2 * self.schedule.t_eps + scenario.comms.listen_window + scenario.comms.hold + 1.0 + clock_slack
        )
        self.vehicles: dict[int, _Vehicle] = {}
        for spec in scenario.agents:
            start = np.asarray(scenario.start(spec.id), dtype=float)
            clock = VehicleClock.start(spec.clock, seed=self.seed, agent_id=spec.id, t0=m.t0)
            v = _Vehicle(id=spec.id, role="leader" if spec.id == scenario.leader_id else "follower", x=start, clock=clock)
            v.t_surfaced, v.x_surfaced = m.t0, start.copy()
            if scenario.vehicle.model == "unicycle":
                tgt = np.asarray(scenario.target(spec.id))
                d = tgt - start
                v.theta = scenario.vehicle.heading if scenario.vehicle.heading is not None else math.atan2(d[1], d[0])
            self.vehicles[spec.id] = v
        self.ids = sorted(self.vehicles)
        self._physics = DivePhysics(scenario, seed=self.seed, field=field)  # how a dive moves (world/physics.py)
        self._ocean = self._physics.ocean  # world/ocean.py: the current field of this run (model "field")
        self._up_cache: tuple[list[int], np.ndarray] | None = None  # surfaced vehicles, this instant
        self._geometry: Geometry | None = None  # the relay's view, rebuilt when someone surfaces, dives or dies
        self._batch_ids: list[int] = []  # the agents stepped in the batch in flight
        self._held: set[int] = set()  # agents whose inputs are held for a gather at this instant
        self.relay = Relay(scenario.radio, seed=self.seed)
        self._queue: list[tuple[float, int, int, str, int, Any]] = []
        self._seq = 0
        self._waiting: set[int] = set()
        self._batch_t = self.t
        self._started = False
        self._finished = False
        self.aborted: str | None = None
        self.rejected_world = 0
        self.rejections: list[dict[str, Any]] = []
        #: the world process's own freezes the shell noticed (world/freeze.py): the record's world_freezes
        self.freezes: list[dict[str, Any]] = []
        self.link_outages: list[dict[str, Any]] = []  # the world's own link down (world_link_outages)
        self.rejected_by: dict[str, dict[str, int]] = {}  # key -> reason -> count
        #: facts not yet drained (world/journal.py): the shell appends them to events.jsonl
        self.journal: list[dict[str, Any]] = []
        self._journal_ended = False
        self.connectivity: list[dict[str, Any]] = []
        self.estimates: dict[int, dict[str, Any]] = {}
        # leadership changes as the agents report them (Lead actions), and the deaths of
        # agents leading; recorded with leadership succession on (scenario [leadership])
        self.leadership: list[dict[str, Any]] = []
        self._leading: set[int] = set()
        if scenario.leadership is not None:
            lid = scenario.leader_id
            self.leadership.append({"k": 0, "t": float(m.t0), "agent": lid, "leader": lid, "reason": "scenario"})
            self._leading.add(lid)
        self.stop_count = 0
        self.batches = 0  # batches of steps sent (start included): the causal waves of the run
        self.steps_sent = 0  # steps sent (re-sends of the same step not counted)
        self.acks_taken = 0  # acks accepted (each answers one step)
        #: Shutdown steps for agents refused (_refuse_agent), for the shell to send and clear
        self.refused: list[Outgoing] = []
        self.journal.append(header(
            scenario=scenario, seed=self.seed, strategy=self.strategy, dissemination=self.dissemination,
            transport=transport, forced=self.forced, schedule=self.schedule.to_dict(),
        ))

    # ---------------------------------------------------------------- queries
    @property
    def live(self) -> set[int]:
        return {i for i, v in self.vehicles.items() if v.status != "dead"}

    @property
    def waiting(self) -> set[int]:
        return set(self._waiting)

    @property
    def done(self) -> bool:
        return self._finished

    @property
    def started(self) -> bool:
        return self._started

    @property
    def ready(self) -> bool:
        """True when no ack is outstanding and there is a next batch to send."""
        return self._started and not self._waiting and not self._finished

    @property
    def next_time(self) -> float | None:
        if self._held:
            return self.t  # the held inputs are handed over before anything else
        return self._queue[0][0] if self._queue else None

    def outstanding(self) -> list[Outgoing]:
        """Steps sent but not yet acknowledged (for re-sending after a loss)."""
        return [(i, self.vehicles[i].outstanding_bytes) for i in sorted(self._waiting) if self.vehicles[i].outstanding_bytes]

    def progress(self) -> dict[str, Any]:
        return {
            "t": float(self.t),
            "t_end": float(self.scn.mission.t_target),
            "stops": self.stop_count,
            "live": len(self.live),
            "done": self._finished,
        }

    # ---------------------------------------------------------------- journal
    def _journal(self, kind: str, **fields: Any) -> None:
        """Record one fact of the run (world/journal.py lists the kinds and replays them)."""
        self.journal.append({"kind": kind, **fields})

    def note_freeze(self, *, at: float, for_s: float) -> None:
        """The world's own process was stopped for ``for_s`` s, running again at wall clock ``at``.

        Noticed by the shell (world/freeze.py), not by the mission: a fact of the run all
        the same, journaled so that a rebuilt record has it (``world_freezes``; volatile).
        """
        entry = {"t": float(self.t), "at": float(at), "for_s": round(float(for_s), 3)}
        self.freezes.append(entry)
        self._journal("freeze", freeze=entry)

    def note_link_outage(self, *, at: float, for_s: float) -> None:
        """The world's own link to its router was down for ``for_s`` s, back at wall clock ``at``.

        Noticed by the shell (a client world whose agents' tokens all went with its link):
        journaled so that a rebuilt record has it (``world_link_outages``; volatile).
        """
        entry = {"t": float(self.t), "at": float(at), "for_s": round(float(for_s), 3)}
        self.link_outages.append(entry)
        self._journal("link", outage=entry)

    def _set_vehicle(self, v: _Vehicle, **changes: Any) -> None:
        """Change attributes of a vehicle that the record shows, and journal the change."""
        for name, value in changes.items():
            setattr(v, name, value)
        self._journal("vehicle", t=self.t, agent=v.id, **changes)

    def drain_journal(self) -> list[dict[str, Any]]:
        """The facts since the last drain, and the end (with the last counters) once the run is over.

        Cheap when nothing happened (the shell calls it before every wait for input).
        """
        if self._finished and not self._journal_ended:
            self._journal_ended = True
            extra = {"field": self._ocean.summary()} if self._ocean is not None else {}
            self._journal("end", aborted=self.aborted, **self._totals(), **extra)
        out, self.journal = self.journal, []
        return out

    def _totals(self) -> dict[str, Any]:
        """The world's counters now (of the radio's, those that are not zero: a shorter line)."""
        radio = vars(self.relay.counters)  # (not asdict: 10 us a call)
        totals = {"t": self.t, "steps": self.steps_sent, "batches": self.batches, "rejected_world": self.rejected_world,
                  "radio": {k: v for k, v in radio.items() if v}}
        if self.rejected_by:  # every refusal by key and reason (the rejection entries keep only the first 1000)
            totals["rejected_by"] = {k: dict(r) for k, r in self.rejected_by.items()}
        return totals

    # ---------------------------------------------------------------- driving
    def start(self) -> list[Outgoing]:
        """Stop 0: every vehicle is surfaced at t0 with its first fix."""
        if self._started:
            raise WorldError("start() called twice")
        self._started = True
        self._batch_t = self.t
        out: list[Outgoing] = []
        self._batch_ids = list(self.ids)
        self.batches += 1
        for i in self.ids:
            v = self.vehicles[i]
            fix = self._gps_fix(v)
            out.append(self._send(v, [Start(t=v.clock.local(self.t), x=fix, protocol=PROTOCOL_VERSION)]))
        self._snapshot_connectivity()
        return out

    def on_ack(self, agent_id: int, data: bytes) -> None:
        """Take an agent's ack (bytes from its ack key). Bad input is rejected and counted."""
        v = self.vehicles.get(agent_id)
        if v is None:
            self.reject_input(f"ack on the key of unknown agent {agent_id}", source=agent_id,
                              key=f"agent/{agent_id}/ack", reason="unknown agent")
            return
        try:
            ack = decode_ack(data)
        except DecodeError as exc:
            self.reject_input(f"agent {agent_id}: {exc}", source=agent_id, key=f"agent/{agent_id}/ack", reason="undecodable")
            return
        if ack.agent != agent_id:
            self.reject_input(f"ack says agent {ack.agent} but came on the key of agent {agent_id}", source=agent_id,
                              key=f"agent/{agent_id}/ack", reason="wrong agent")
            return
        if agent_id not in self._waiting or ack.step != v.outstanding:
            if self._second_ack(v, ack.step, data):
                return  # the same ack again (the step was re-sent), or a conflicting one (counted: world/forgery.py)
            if agent_id not in self._waiting and v.outstanding is not None and ack.step == v.outstanding:
                return  # a duplicate of the ack already taken for this step (the step was re-sent)
            self.reject_input(f"agent {agent_id}: unexpected ack for step {ack.step} (outstanding {v.outstanding})",
                              source=agent_id, key=f"agent/{agent_id}/ack", reason="unexpected step")
            return
        if ack.step == v.version_step:  # the answer to its Start, or to a Resync (a new process)
            stated = ack.protocol if "protocol" in ack.model_fields_set else None  # (absent on the wire: not stated)
            mismatch = version_mismatch(agent_id=agent_id, agent=stated)
            if mismatch is not None:
                self._refuse_agent(v, mismatch)
                return
        v.acked = ack
        self._remember_ack(v, ack.step, data)
        self.acks_taken += 1
        if ack.pid is not None and ack.pid != v.pid:
            self._set_vehicle(v, pid=ack.pid)
        if ack.rejected > v.rejected_reported:
            self._set_vehicle(v, rejected_reported=ack.rejected)
        self._waiting.discard(agent_id)
        if not self._waiting:
            self._apply_batch()

    def abort(self, reason: str) -> None:
        """Stop the run now (Ctrl-C, timeout): the record is marked incomplete."""
        if not self._finished:
            self.aborted = reason
            self._finished = True

    def shutdown_steps(self, reason: str = "mission complete") -> list[Outgoing]:
        """Final Shutdown to every live agent (not waited for)."""
        out = []
        for i in self.ids:
            v = self.vehicles[i]
            if v.status != "dead":
                step = Step(step=v.step_seq, agent=i, events=[Shutdown(reason=reason)])
                v.step_seq += 1
                out.append((i, encode(step)))
        return out

    def advance(self) -> list[Outgoing]:
        """Pop every event of the next instant and return the steps to send."""
        if not self.ready:
            raise WorldError("advance() while waiting for acks or after the end")
        while True:
            if self._held and not self._radio_now():
                return self._release_held()  # the instant's radio is quiet: hand over what waits
            if not self._queue:
                self._finished = True
                return []
            out = self._advance_once()
            if out or not self._held or self._finished:
                if not out:
                    self._check_finished()
                return out
            # every input of this batch went to agents that are gathering: go on

    def _radio_now(self) -> bool:
        """Is radio (or a surfacing) still queued at the current instant?"""
        return bool(self._queue) and self._queue[0][0] == self.t and self._queue[0][1] == _PRIO_RADIO

    def _advance_once(self) -> list[Outgoing]:
        t = self._queue[0][0]
        if t > self._batch_t:
            self._end_instant()
        if t > self.t_end:
            self.abort(f"virtual time passed {self.t_end:.3f} s with agents still running")
            return []
        self.t = t
        self._batch_t = t
        prio = self._queue[0][1]
        events: dict[int, list] = {}
        surfaced_now = False
        while self._queue and self._queue[0][0] == t and self._queue[0][1] == prio:
            _, _, seq, kind, agent, payload = heapq.heappop(self._queue)
            v = self.vehicles[agent]
            if kind == "resync":
                if v.status != "running" or not v.surfaced:
                    continue  # dead again before it could be resynchronised
                events.setdefault(agent, []).append(self._resync(v))
                continue
            if kind == "surface":
                if v.status == "dead":
                    continue
                if v.resync_pending:  # back while it dived: its surfacing is its resynchronisation
                    self._surface(v)
                    surfaced_now = True
                    events.setdefault(agent, []).append(self._resync(v))
                    continue
                fix = self._surface(v)
                surfaced_now = True
                if v.gather:  # hold the fix until the report children's frames are in
                    self._held.add(agent)
                    v.gather_wait = set(v.gather)
                    v.held = [fix]
                else:
                    events.setdefault(agent, []).append(fix)
            elif kind == "deliver":
                src, data, frame_kind = payload
                if v.status == "dead":
                    self.relay.dropped_at_delivery(dead=True)
                elif not v.surfaced:
                    self.relay.dropped_at_delivery(dead=False)
                else:
                    self.relay.delivered(len(data))
                    if not v.hears(frame_kind, src):
                        self.relay.filtered()
                        continue
                    rx = Rx(t=v.clock.local(t), src=src, data=data)
                    if v.held is None:
                        events.setdefault(agent, []).append(rx)
                    else:
                        v.held.append(rx)
                        if frame_kind == "report":
                            v.gather_wait.discard(src)
                        if not v.gather_wait:  # all gathered: hand over now, in arrival order
                            events.setdefault(agent, []).extend(self._unhold(v))
            elif kind == "timer":
                epoch, tag = payload
                if v.status == "dead" or not v.surfaced:
                    continue
                if epoch is not None and (epoch != v.timer_epoch or v.departing):
                    continue  # cancelled by a dive
                if seq < v.cancelled.get(tag, -1) or seq < v.timers_void_before:
                    continue  # cancelled by the agent, or set by a process that has gone since
                events.setdefault(agent, []).append(Timer(t=v.clock.local(t), tag=tag))
        if surfaced_now:
            self._snapshot_connectivity()
        return self._send_batch(events)

    def _unhold(self, v: _Vehicle) -> list:
        held, v.held = v.held or [], None
        self._held.discard(v.id)
        return held

    def _release_held(self) -> list[Outgoing]:
        """The instant's radio is quiet: every agent still gathering gets what it holds."""
        events = {}
        for i in sorted(self._held):
            held = self._unhold(self.vehicles[i])
            if held:
                events[i] = held
        out = self._send_batch(events)
        if not out:
            self._check_finished()
        return out

    def _send_batch(self, events: dict[int, list]) -> list[Outgoing]:
        self._batch_ids = sorted(events)
        out = [self._send(self.vehicles[i], events[i]) for i in self._batch_ids]
        if out:
            self.batches += 1
        return out

    # ---------------------------------------------------------------- internals
    def _send(self, v: _Vehicle, events: list) -> Outgoing:
        step = step_of(step=v.step_seq, agent=v.id, events=events)  # (events built here: not validated again)
        data = encode(step)
        v.outstanding = v.step_seq
        v.outstanding_bytes = data
        v.step_seq += 1
        self.steps_sent += 1
        v.acked = None
        self._waiting.add(v.id)
        return (v.id, data)

    def _push(self, t: float, prio: int, kind: str, agent: int, payload: Any) -> None:
        heapq.heappush(self._queue, (t, prio, self._seq, kind, agent, payload))
        self._seq += 1

    def reject_input(
        self, why: str, *, source: int | None, key: str | None = None, reason: str | None = None, count: int = 1
    ) -> None:
        """Count and remember an input refused by a shell or the core (recorded in rejected_inputs).

        ``key`` is the input's key below ``auv/<fleet>/`` (e.g. ``agent/2/ack``) and
        ``reason`` a short category ("too large", "undecodable", ...): the record counts
        every refusal by both (``rejections.by_key``); ``why`` says it in full for the
        first ones. ``count`` refusals of the same kind at once (an inbox overflow).
        """
        self.rejected_world += count
        by_reason = self.rejected_by.setdefault(key or "-", {})
        reason = reason or "invalid"
        by_reason[reason] = by_reason.get(reason, 0) + count
        if len(self.rejections) < 1000:
            self.rejections.append({"t": self.t, "source": source, "key": key, "reason": reason, "why": why,
                                    **({"count": count} if count != 1 else {})})
            self._journal("rejection", rejection=self.rejections[-1])

    def _end_instant(self) -> None:
        """Dives commanded during the instant now take effect; the instant's counters are journaled."""
        self._journal("totals", **self._totals())
        self._moved()
        for v in self.vehicles.values():
            if v.departing:
                v.departing = False
                v.surfaced = False
        self._check_stalled()

    def _moved(self) -> None:
        """Someone surfaced, dived or died: the views of who is where are stale."""
        self._up_cache = None
        self._geometry = None

    def _apply_batch(self) -> None:
        t = self.t
        if self._geometry is None:
            everyone = self.ids
            self._geometry = Geometry.build(
                everyone,
                {i: self.vehicles[i].x for i in everyone},
                {i for i in everyone if self.vehicles[i].surfaced},
                self.live,
            )
        geometry = self._geometry
        for i in self._batch_ids:
            v = self.vehicles[i]
            ack, v.acked = v.acked, None
            if ack is None:
                continue
            self._journal("actions", t=t, agent=i, out=[a.type for a in ack.actions])
            for a in ack.actions:
                kind = a.type
                if kind == "tx":
                    if v.status == "dead":
                        continue
                    if a.dst is not None and a.dst not in self.vehicles:
                        self.reject_input(f"agent {i}: frame to unknown agent {a.dst}", source=i,
                                          key=f"agent/{i}/ack", reason="unknown destination")
                        continue
                    frame_kind = peek_frame_kind(a.data)  # for the receivers' Listen filters
                    for j, when in self.relay.transmit(t=t, src=i, dst=a.dst, data=a.data, geometry=geometry):
                        self._push(when, _PRIO_RADIO, "deliver", j, (i, a.data, frame_kind))
                elif kind == "dive":
                    self._dive(v, np.asarray(a.u, dtype=float), a.until)
                elif kind == "set_timer":
                    when = max(v.clock.true_at(a.at), t)
                    if v.surfaced and when <= t + 1e-9:  # "now", up to the clock's rounding
                        # an end-of-instant timer: fires once the radio of this instant is
                        # quiet, even if the vehicle dives at this instant (it is surfaced
                        # until the instant is over)
                        self._push(t, _PRIO_TIMER + a.patience, "timer", i, (None, a.tag))
                    elif v.surfaced and not v.departing:
                        self._push(when, _PRIO_TIMER + a.patience, "timer", i, (v.timer_epoch, a.tag))
                elif kind == "listen":
                    if a.waypoints is not None:
                        v.hear_waypoints = a.waypoints
                    if a.reports is not None:
                        v.hear_reports = a.reports
                    if a.report_srcs is not None:
                        v.report_srcs = frozenset(a.report_srcs)
                    if a.gather is not None:
                        unknown = sorted(set(a.gather) - set(self.vehicles))
                        if unknown:
                            self.reject_input(f"agent {i}: gather from unknown agents {unknown}", source=i,
                                              key=f"agent/{i}/ack", reason="unknown agent")
                        v.gather = frozenset(a.gather) - set(unknown)
                elif kind == "cancel_timer":
                    v.cancelled[a.tag] = self._seq
                elif kind == "stop":
                    self._record_stop(v, a)
                elif kind == "estimate":
                    self._record_estimate(v, a)
                elif kind == "lead":
                    self._record_lead(v, a)
                elif kind == "finish":
                    if v.status == "running":
                        self._set_vehicle(v, status=a.status)
        self._check_finished()

    def _check_finished(self) -> None:
        if self._waiting or self._finished or self._held:
            return
        if not self._queue:
            self._finished = True
            return
        if all(v.status != "running" for v in self.vehicles.values()) and self._queue[0][0] > self.t:
            self._finished = True


