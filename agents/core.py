"""The agent's onboard state machine: events in, actions out, no I/O (a sans-IO core).

One :class:`AgentCore` per AUV. The world hands it :class:`~protocol.messages.Step`
batches (a fix, radio frames, timers); it returns one :class:`~protocol.messages.Ack`
with the actions they caused. Its modes and their transitions are the table
:data:`TRANSITIONS`; an event that is not in the table for the current mode is a
protocol error: it is rejected (logged and counted in ``rejected``, which reaches the
run record) and leaves the state unchanged.

Modes::

    init --start--> (leader: plan) / (follower: listening)
    listening --rx waypoint--> holding | diving        (W^j from the frame)
    listening --timer window--> diving alone | stopped (lost for this round)
    holding --timer resend--> holding (re-send)        --timer hold--> diving
    diving --fix--> listening | holding | diving | arrived
    any --shutdown--> stopped

The leader plans W_{k+1} with h1 (eq. 2.27), h2 (eq. 2.34) or the final approach
(theorem 3) and disseminates it by flooding (eq. 3.14) or along the spanning tree
(eq. 3.15); followers compute W^j = w + c_Lj - c_L,basis and dive with
u = (W^j - x^j) / (t_{k+1} - now). Each agent measures its mean disturbance
w_bar_k = delta_k / dt (eq. 4.3) and reports it towards the leader, who folds every
report into one estimate (eqs. 4.6, 4.7; section 4.3). The leader's waypoints carry a
receipt for the reports it holds (stamped as the frame leaves, at the end of the
step), which nobody re-sends; each ack may also tell the radio which frames this agent
would ignore now (``Listen``), so they cost no step, and whose reports it waits for at
each stop (``Listen.gather``), so that its fix and those reports come in one step.

The core keeps the state machine and the stop's bookkeeping; what it does at a stop
is done by parts it composes, each owning its state: the :class:`~agents.role.Role`
(who leads, the trees rooted at it), the :class:`~agents.planner.Planner` (the law and
the schedule in force), the dissemination scheme (:mod:`agents.dissemination`), and
either the leader's part (:class:`~auvfleet.agents.leading.Leading`: estimator and frames) or
a follower's :class:`~auvfleet.agents.report_relay.ReportRelay`. With leadership succession
(scenario ``[leadership]``, issue 12) the leader can change at a round: the parts
rooted at the old leader are replaced (:meth:`AgentCore._set_role`)::

    listening --timer window, takeover_rounds silent--> follow the next in rank
                                                        (itself: take over and plan)
    any --rx waypoint of a higher-ranked origin--> follow it (a leader steps down)
    any --rx waypoint of a lower-ranked origin--> ignore it; answer the claimant once a
                                                  round with this round's waypoint

The class's behaviour is in three files: this one (the wire API, the handlers of
:data:`TRANSITIONS`, what happens at a stop), :mod:`agents.diving` (from a plan to a
dive, the finish, the stop record) and :mod:`agents.succession` (the leadership rules);
its modes are :class:`agents.modes.Mode`.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from auvfleet.mission.estimation import RecursiveEstimate
from auvfleet.protocol.codec import DecodeError, decode_frame, decode_step, encode, peek_frame_kind
from auvfleet.protocol.messages import (
    PROTOCOL_VERSION,
    Ack,
    EstimateRecord,
    Fix,
    Listen,
    ReportFrame,
    Resync,
    Rx,
    SetTimer,
    Shutdown,
    Start,
    Step,
    Timer,
    WaypointFrame,
    ack_of,
)
from auvfleet.protocol.reports import NO_RECEIPT, Reports, fleet_index, read_receipt

from .config import AgentConfig
from .dissemination import dissemination_for
from .diving import Diving, _vec
from .fleet_estimate import FleetEstimate
from .leading import Leading
from .modes import Mode
from .planner import MIN_DIVE, Plan, Planner
from .report_relay import ReportRelay
from .role import Role
from .succession import Succession

__all__ = ["AgentCore", "TRANSITIONS"]


class AgentCore(Succession, Diving):
    """The sans-IO onboard software of one AUV."""

    #: ask the world to gather the report children's frames into one step (Listen.gather).
    #: Off only to show that it changes no outcome (tests).
    gather = True

    def __init__(self, config: AgentConfig, *, pid: int | None = None) -> None:
        self.cfg = config
        self.pid = pid
        self.mode = Mode.INIT
        self.rejected = 0
        self.k = 0  # index of the stop the vehicle is at (or dived from)
        self.t = 0.0  # local clock at the last event
        self.t_fix = 0.0  # local clock at the last fix (stop k)
        self.x: np.ndarray | None = None  # last GPS fix x_k
        self.aimed: np.ndarray | None = None  # W_k, the waypoint the last dive aimed for
        self.drift = np.zeros(2)  # delta_k = x_k - W_k (eq. 2.25); delta_0 = 0
        self.u_last: np.ndarray | None = None  # control of the dive that ended at stop k
        self.u_req_last: np.ndarray | None = None
        self.clipped_last = False
        self.dive_from: np.ndarray | None = None
        self.dive_final = False
        self.plan: Plan | None = None
        self.alone = False  # navigating alone after being lost
        self.alone_last_leg = False  # alone only for the last leg of the schedule (_on_window_closed)
        self.lost_at_stop = False
        self.rejoined_at_stop = False
        self.lost_rounds: list[int] = []
        self.rejoined_rounds: list[int] = []
        self.my_reports = Reports.empty()  # this agent's last report_history reports
        self.hold_until = 0.0
        self.plan_arrival_dt = 0.0  # local length of the current dive
        self._last_step: int | None = None
        self._last_ack: bytes | None = None
        self._last_step_data: bytes | None = None  # the step answered last, to tell a re-send from a forgery
        self.log: list[str] = []  # human-readable trace, drained by the shell
        self.shutdown_received = False
        self.shutdown_reason = ""
        self._fleet = tuple(sorted(config.ids))  # the bit order of the leader's receipts
        self._fleet_index = fleet_index(self._fleet)
        self._listening: tuple[bool, bool] | None = None  # (waypoints, reports) told to the radio
        # leadership succession (issue 12)
        self.silent_rounds = 0  # rounds running without a waypoint
        self._last_waypoint: WaypointFrame | None = None  # the last one adopted: it carries the leader's estimate
        self._role_changed = False  # a Listen with every filter is due
        self._answer: WaypointFrame | None = None  # this round's waypoint as relayed, for lower-ranked claimants
        self._answered: set[tuple[int, int]] = set()  # (claimant, round) told of it
        self._resynced = False  # the stop in hand is a resync's (no dive ended there)
        self.catching_up = False  # re-admitted follower, no waypoint heard since: lost rounds fly the line (eq. 2.37)
        # the parts: the planner, and those rooted at the leader (_set_role replaces them)
        self.planner = Planner(config, self.log.append)
        self.role = Role.initial(config)
        self.scheme = dissemination_for(config, self.role)
        self.leading: Leading | None = None  # the leader's part (estimator, frames)
        self.relay: ReportRelay | None = None  # a follower's part (reports towards the leader)
        self._build_parts()

    def _build_parts(self, *, estimate: FleetEstimate | None = None) -> None:
        """The parts for the role in force: the leader's, or a follower's relay."""
        self.scheme = dissemination_for(self.cfg, self.role)
        if self.role.is_leader:
            self.leading = Leading(self.cfg, self.role, fleet=self._fleet, reject=self._reject, estimate=estimate)
            self.relay = None
        else:
            acked = self.relay.acked if self.relay is not None else NO_RECEIPT
            self.leading = None
            self.relay = ReportRelay(self.role, acked=acked)

    # -- views kept for readers of the core (tests, records)
    @property
    def estimate(self) -> RecursiveEstimate:
        """The fleet's disturbance estimate this agent holds (empty unless it leads)."""
        return self.leading.estimate.estimate if self.leading is not None else RecursiveEstimate()

    @property
    def ingested(self) -> set[int]:
        return self.leading.estimate.ingested if self.leading is not None else set()

    # ------------------------------------------------------------------ wire API
    def on_step_bytes(self, data: bytes) -> bytes | None:
        """Handle one encoded Step; return the encoded Ack, or None if rejected.

        A duplicate of the last step (the world re-sent it) gets the same Ack again,
        so re-sending is idempotent. Anything else out of sequence is rejected.
        """
        try:
            step = decode_step(data)
        except DecodeError as exc:
            self._reject(f"step: {exc}")
            return None
        if step.agent != self.cfg.agent_id:
            self._reject(f"step for agent {step.agent} delivered to agent {self.cfg.agent_id}")
            return None
        if self._last_step is not None and step.step == self._last_step:
            if data != self._last_step_data:  # not the world's re-send: one of the two is forged (plain mode)
                self._reject(f"step {step.step} differs from the step {step.step} already answered: one of the two "
                             "was not the world's (the first was acted on)")
            return self._last_ack
        expected = 0 if self._last_step is None else self._last_step + 1
        resync = step.events[0].type == "resync"  # (re-)admitted: the sequence starts anew from it
        if step.step != expected and not resync:
            self._reject(f"step {step.step} out of sequence (expected {expected})")
            return None
        ack = self.handle(step)
        self._last_step = step.step
        self._last_step_data = data
        self._last_ack = encode(ack)
        return self._last_ack

    def handle(self, step: Step) -> Ack:
        """Process every event of a step in order; return the one Ack for it."""
        actions: list = []
        for event in step.events:
            handler = TRANSITIONS.get((self.mode, event.type))
            if handler is None:
                self._reject(f"illegal event {event.type!r} in mode {self.mode.value}")
                continue
            self.t = getattr(event, "t", self.t)
            actions.extend(handler(self, event))
        leading = self.leading
        if leading is not None and leading.estimate.changed:
            actions = self._restamp_receipt(actions)
        if self.relay is not None:
            actions.extend(self.relay.end_of_step(me=self.cfg.agent_id))
        if leading is not None and leading.estimate.changed:
            actions.append(self._estimate_record())
            leading.estimate.changed = False
        listen = self._listen_update()
        if listen is not None:
            actions.append(listen)
        # (its actions are models this core built: not validated again, ack_of)
        return ack_of(step=step.step, agent=self.cfg.agent_id, actions=actions, pid=self.pid, rejected=self.rejected)

    def _listen_update(self) -> Listen | None:
        """Tell the radio to drop what this agent would ignore now (no step for it).

        Waypoint frames matter only to a follower listening for its next waypoint
        (_on_waypoint), or to a successor leading (a higher rank makes it step down);
        flooded reports only from agents farther from the leader (_on_rx's hop
        gradient); nothing once stopped (TRANSITIONS). Exactly what the handlers
        ignore, so the run is the same, with fewer steps. A new role says every filter.
        """
        cfg, role = self.cfg, self.role
        # with succession a follower hears waypoints in every mode: a lower-ranked claimant's get an answer
        hears = self.mode is Mode.LISTENING or cfg.succession_on
        want = ((not role.is_leader and hears) or self._claimant(), self.mode is not Mode.STOPPED)
        if want == self._listening and not self._role_changed:
            return None
        old = self._listening or (None, None)  # nothing told yet: say everything
        srcs = gather = None
        if self._role_changed:  # a new leader: every filter anew
            old = (None, None)
            srcs = list(cfg.ids)
            gather = list(role.report_children) if self.gather else None
        if self._listening is None or self._role_changed:
            if not role.is_leader and not role.reports_on_tree:
                me = role.depth.get(cfg.agent_id, 0)
                srcs = [j for j in cfg.ids if role.depth.get(j, 0) > me]
            if self.gather and role.report_children:
                gather = list(role.report_children)  # the reports waited for at each stop (_on_fix), in one step
        self._listening = want
        self._role_changed = False
        return Listen(
            waypoints=want[0] if want[0] != old[0] else None,
            reports=want[1] if want[1] != old[1] else None,
            report_srcs=srcs,
            gather=gather,
        )

    def _reject(self, why: str) -> None:
        self.rejected += 1
        self.log.append(f"rejected: {why}")

    def reject(self, why: str, *, count: int = 1) -> None:
        """Count inputs the shell refused before they reached the core (too large, inbox full)."""
        self.rejected += count
        self.log.append(f"rejected: {why}")

    # ------------------------------------------------------------------ handlers
    def _on_start(self, ev: Start) -> list:
        if ev.protocol is not None and ev.protocol != PROTOCOL_VERSION:  # the world will refuse this agent
            self.log.append(f"the world speaks protocol version {ev.protocol}, this agent {PROTOCOL_VERSION}")
        self.k = 0
        self.x = np.asarray(ev.x, dtype=float)
        self.t_fix = ev.t
        self.aimed = self.x.copy()
        self.drift = np.zeros(2)
        return self._at_stop()

    def _on_fix(self, ev: Fix) -> list:
        assert self.dive_from is not None and self.u_last is not None and self.aimed is not None
        self.k += 1
        # (2-vectors element by element: the same float operations as the array forms, without array calls)
        x0, x1 = ev.x
        a0, a1 = self.aimed.tolist()
        self.x = np.array([x0, x1])
        self.t_fix = ev.t
        self.drift = np.array([x0 - a0, x1 - a1])  # delta_k = x_k - W_k (eq. 2.25)
        dt = self.plan_arrival_dt
        # w_bar_k = (x_k - where the applied control alone would have taken us) / dt
        # (eq. 4.3); with no clipping that is delta_k / dt.
        f0, f1 = self.dive_from.tolist()
        u0, u1 = self.u_last.tolist()
        w_bar = ((x0 - (f0 + u0 * dt)) / dt, (x1 - (f1 + u1 * dt)) / dt)
        entry = Reports.one(origin=self.cfg.agent_id, round=self.k, w_bar=w_bar, dt=dt)
        self.my_reports = (self.my_reports + entry).tail(self.cfg.report_history)
        self.lost_at_stop = False
        self.rejoined_at_stop = False
        self._answer = None  # a new round
        actions: list = []
        if self.leading is not None:
            self.leading.ingest(entry)
        elif self.relay is not None:
            actions += self.relay.at_stop(self.my_reports, t=self.t)
        actions += self._at_stop()
        return actions

    def _at_stop(self) -> list:
        """Decide what to do on reaching stop k (after start or a fix)."""
        self.plan = None
        if self.dive_final:
            return self._finish("arrived")
        if self.leading is not None:
            plan = self._leader_plan()
            if plan is None:
                self.log.append(f"no stop of the schedule left at t={self.t:.3f}: mission time is over")
                return self._finish("stopped")
            if plan.replanned:
                self.leading.estimate.changed = True
            return self._adopt(plan)
        self.mode = Mode.LISTENING
        if self.cfg.listen_window <= 0:
            return self._on_window_closed()
        return [SetTimer(at=self.t + self.cfg.listen_window, tag="window")]

    def _on_rx(self, ev: Rx) -> list:
        cfg, role = self.cfg, self.role
        kind = peek_frame_kind(ev.data)
        if kind == "waypoint" and (role.is_leader or self.mode is not Mode.LISTENING) and not (
            self._claimant() or (cfg.succession_on and not role.is_leader)
        ):
            return []  # a duplicate, or the leader's own frame back (_on_waypoint): not even decoded
        if kind == "report" and not role.is_leader and not role.reports_on_tree:
            # Reports are flooded towards the leader: only agents nearer the leader (in
            # hops of the nominal graph) than the sender repeat them. A report from an
            # agent as near or nearer is of no use here and is not even decoded.
            if role.depth.get(ev.src, 0) <= role.depth.get(cfg.agent_id, 0):
                return []
        try:
            frame = decode_frame(ev.data)
        except DecodeError as exc:
            self._reject(f"frame from {ev.src}: {exc}")
            return []
        if frame.src != ev.src:
            self._reject(f"frame says src {frame.src} but came from agent {ev.src}")
            return []
        if frame.kind == "report":
            return self._on_report(frame, ev.data)
        return self._on_waypoint(frame)

    def _on_waypoint(self, frame: WaypointFrame) -> list:
        cfg = self.cfg
        valid_origin = frame.origin in cfg.offsets if cfg.succession_on else frame.origin == cfg.leader_id
        if not valid_origin or frame.basis not in cfg.offsets:
            self._reject(f"waypoint from {frame.src}: origin {frame.origin} / basis {frame.basis} not valid")
            return []
        if cfg.succession_on and frame.origin != self.role.leader_id:
            ranked = self._ranks_decide(frame)
            if ranked is not None:
                return ranked
        if self.role.is_leader or self.mode is not Mode.LISTENING:  # (_on_rx skips these undecoded)
            return []  # the leader's own frame coming back, or a duplicate: nothing to do
        if frame.round <= self.k or frame.arrival - self.t < MIN_DIVE:
            self.log.append(f"stale waypoint round {frame.round} (at stop {self.k}, t={self.t:.3f})")
            return []
        (cj0, cj1), (cb0, cb1), (w0, w1) = cfg.offsets[cfg.agent_id], cfg.offsets[frame.basis], frame.w
        w_j = np.array([w0 + cj0 - cb0, w1 + cj1 - cb1], dtype=float)  # eqs. 3.14 / 3.15 (w + c_Lj - c_L,basis)
        assert self.relay is not None
        self.relay.acked = read_receipt(self._fleet_index, frame.acked_to, frame.acked)
        self.silent_rounds = 0
        self._last_waypoint = frame
        if cfg.succession_on:
            self._answer = frame.model_copy(update={"src": cfg.agent_id, "basis": cfg.agent_id, "w": _vec(w_j)})
        frames = self.scheme.relay(frame, me=cfg.agent_id, w_j=w_j)
        if self.alone:
            self.alone = False
            self.rejoined_at_stop = True
            self.rejoined_rounds.append(self.k)
        self.catching_up = False
        return self._adopt(Plan(round=frame.round, waypoint=w_j, arrival=frame.arrival, final=frame.final, frames=frames))

    def _on_report(self, frame: ReportFrame, raw: bytes = b"") -> list:
        if self.leading is not None:
            self.leading.on_report(frame)
        elif self.relay is not None and not self.relay.on_report(frame, raw, me=self.cfg.agent_id, k=self.k):
            self.log.append(f"report frame of a{frame.src} left out: not a report child under a{self.role.leader_id}")
        return []

    def _estimate_record(self) -> EstimateRecord:
        est = self.estimate
        return EstimateRecord(
            k=self.k,
            n=est.n,
            mu=_vec(est.mu),
            sigma=(_vec(est.sigma[0]), _vec(est.sigma[1])),
            gamma=self.planner.gamma_in_use,
            replanned=self.planner.replans > 0,
        )

    def _on_timer(self, ev: Timer) -> list:
        if ev.tag == "flush":
            # the instant's radio is quiet: children still missing will not report now
            if self.relay is not None:
                self.relay.on_flush_timer()
            return []  # handle() sends the outbox
        if ev.tag == "window":
            return self._on_window_closed() if self.mode is Mode.LISTENING else []
        if self.mode is not Mode.HOLDING:
            return []
        if ev.tag == "resend":
            assert self.plan is not None
            actions: list = list(self.plan.frames)
            nxt = self.t + self.cfg.resend_interval
            if nxt < self.hold_until - MIN_DIVE:
                actions.append(SetTimer(at=nxt, tag="resend"))
            return actions
        if ev.tag == "hold":
            assert self.plan is not None
            # one last transmission as it leaves, for agents that surfaced late
            return list(self.plan.frames) + self._dive()
        self._reject(f"unknown timer tag {ev.tag!r}")
        return []

    def _on_flush_timer(self, ev: Timer) -> list:
        if ev.tag != "flush":
            self._reject(f"timer {ev.tag!r} in mode {self.mode.value}")
            return []
        return self._on_timer(ev)

    def _on_window_closed(self) -> list:
        """No waypoint when the window closed: lost for this round (section 5.2.2)."""
        self.lost_at_stop = True
        self.lost_rounds.append(self.k)
        self.log.append(f"lost at stop {self.k} (t={self.t:.3f}); on_lost={self.cfg.on_lost}")
        if self.cfg.succession_on:
            took = self._succession_timeout()
            if took is not None:
                return took
        if self.cfg.on_lost == "stop":
            return self._finish("lost")
        was_alone, self.alone = self.alone, True
        plan = self._catch_up_plan() if self.catching_up else self._alone_plan()
        if plan is None:
            return self._finish("lost")
        # lost for the last leg only: it knows that waypoint (its own target, theorem 3), so
        # flying it alone is flying the formation's plan; it finishes arrived (or missed)
        self.alone_last_leg = plan.final and not was_alone
        return self._adopt(plan)

    def _on_resync(self, ev: Resync) -> list:
        """(Re-)admitted to a running mission at the fleet's round ``k`` (issue 12, rejoin).

        Whatever this agent was doing when its process stopped counting (frozen past
        its lease, or a fresh process started with ``--rejoin``), its vehicle is now
        surfaced at the fix ``x``: stop ``k`` is taken as its own, with no dive behind it
        (no drift, no report), and it rejoins as at the start: the leader plans from
        here, a follower listens for the next waypoint. Having missed rounds, a follower
        may be behind and out of range: until it hears a waypoint, its lost rounds fly to
        its slot of the formation's line (:meth:`Planner.line_plan`, eq. 2.37) rather than
        on from its own position.
        """
        self.k = int(ev.k)
        self.x = np.asarray(ev.x, dtype=float)
        self.t_fix = ev.t
        self.aimed = self.x.copy()
        self.drift = np.zeros(2)
        self.u_last = self.u_req_last = self.dive_from = None
        self.clipped_last = self.dive_final = False
        self.alone = self.lost_at_stop = self.rejoined_at_stop = self.alone_last_leg = False
        self.silent_rounds = 0
        self._answer = None
        self._resynced = True  # its stop record says so, with nothing of a dive
        # a follower may have missed rounds: until it hears a waypoint, it flies to its slot
        # of the formation's line rather than on from where its vehicle drifted (_on_window_closed)
        self.catching_up = not self.role.is_leader
        self._listening = None  # every receive filter anew (the world forgot them)
        self.log.append(f"resynchronised at stop {self.k} (t={self.t:.3f}), at {ev.x}")
        self._build_parts(estimate=self.leading.estimate if self.leading is not None else None)
        return self._at_stop()

    def _on_shutdown(self, ev: Shutdown) -> list:
        self.shutdown_received = True
        self.shutdown_reason = ev.reason
        if self.mode in (Mode.ARRIVED, Mode.STOPPED):
            self.mode = Mode.STOPPED
            return []
        return self._finish("stopped")

    def _ignore(self, ev: object) -> list:
        return []


Handler = Callable[[AgentCore, object], list]

#: (mode, event type) -> handler. Anything missing is an illegal event.
TRANSITIONS: dict[tuple[Mode, str], Handler] = {
    (Mode.INIT, "start"): AgentCore._on_start,
    (Mode.DIVING, "fix"): AgentCore._on_fix,
    (Mode.LISTENING, "rx"): AgentCore._on_rx,
    (Mode.HOLDING, "rx"): AgentCore._on_rx,
    (Mode.DIVING, "rx"): AgentCore._on_rx,  # frames heard at the instant of departure
    (Mode.ARRIVED, "rx"): AgentCore._on_rx,
    (Mode.STOPPED, "rx"): AgentCore._ignore,
    (Mode.LISTENING, "timer"): AgentCore._on_timer,
    (Mode.HOLDING, "timer"): AgentCore._on_timer,
    (Mode.DIVING, "timer"): AgentCore._on_flush_timer,  # end-of-instant timers outlive the dive
    (Mode.ARRIVED, "timer"): AgentCore._on_flush_timer,
    **{(m, "shutdown"): AgentCore._on_shutdown for m in Mode},
    # (re-)admitted to the running mission; an agent that has finished has nothing to rejoin
    **{(m, "resync"): AgentCore._on_resync for m in (Mode.INIT, Mode.LISTENING, Mode.HOLDING, Mode.DIVING)},
    (Mode.ARRIVED, "resync"): AgentCore._ignore,
    (Mode.STOPPED, "resync"): AgentCore._ignore,
}

