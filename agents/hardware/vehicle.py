"""The world's part of the agent's loop, done with a vehicle's devices (sans-IO; docs/at-sea.md).

In simulation the world hands :class:`~auvfleet.agents.core.AgentCore` its Steps (fixes
with clock readings, frames heard, timers) and applies its Acks (frames, a dive, timers,
records). On a vehicle, :class:`Vehicle` does that from the drivers' reports, with the
vehicle's own clock, and the core is unchanged:

- the **clock**: the mission's local clock is t0 + (monotonic time since the first fix);
  it never steps. The wall clock is compared with GPS time at every TPV
  (:class:`~.gpsd.ClockOffset`, logged), and a wall clock that steps against the
  monotonic one is logged as a clock jump; neither changes the mission clock.
- **Start**: the first fix that passes the rule (:class:`~.gpsd.FixRule`) with the
  autopilot's link up is stop 0 at t0.
- a **Dive** goes to the autopilot (:class:`~.mavlink.Autopilot`); when the local clock
  reads its ``until`` the vehicle climbs; once the telemetry says surfaced (or, with the
  autopilot's link lost, once a fix comes), the next fix that passes the rule is the
  ``Fix`` of the next stop, at the local clock's reading then. Frames heard meanwhile
  are held and handed over after the fix in the same step, with the reports of the
  agents the core asked to gather (``Listen.gather``), until each has come or the radio
  was quiet for ``radio.quiet`` s: the order the simulation gives.
- **Tx** frames go to the modem (:mod:`auvfleet.protocol.framing`); frames heard pass
  the core's ``Listen`` filter (as the world's radio applies it) and become ``Rx``.
- **timers**: one due later fires when the clock reads it (a dive cancels those, as in
  simulation); an end-of-instant one (due now) once the radio has been quiet for
  ``radio.quiet`` s, lower ``patience`` first.
- **records**: every StopRecord is written to the vehicle's own stops record (the
  simulation's stop schema: what only the world knows is null), estimates and
  leadership changes as the world journals them.

Faults (docs/at-sea.md, "Faults at sea"): a dive the autopilot refuses or does not
acknowledge (or decided with its link lost) is commanded again ``dive_retries`` times while
time is left, then leaves the vehicle surfaced with a ``dive_failed`` record, and the stop
comes at the dive's end as usual (its drift says the vehicle did not move); no accepted
fix: the vehicle stays surfaced and listening, warns every ``gps.no_fix_warn`` s, and after ``gps.no_fix_give_up`` s
(if set) ends its mission ``stopped``; garbage on the modem is counted and dropped.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from auvfleet.mission.geo import Datum
from auvfleet.protocol.codec import DecodeError, decode_ack, encode, peek_frame_kind
from auvfleet.protocol.framing import FrameDecoder, FramingError, RadioFrame, encode_frame
from auvfleet.protocol.messages import Fix, Rx, Shutdown, Start, Step, Timer

from ..core import AgentCore
from ..modes import Mode
from .gpsd import ClockOffset, FixRule, Tpv
from .mavlink import ApEvent, Autopilot

__all__ = ["Vehicle", "Output", "MAX_HELD"]

#: frames held while waiting for a fix, at most (then the oldest are dropped, counted)
MAX_HELD = 1000
_EPS = 1e-9


@dataclass
class Output:
    """What the I/O loop must do after a call: bytes to write, lines to record and log."""

    radio: bytearray = field(default_factory=bytearray)
    autopilot: bytearray = field(default_factory=bytearray)
    records: list[dict[str, Any]] = field(default_factory=list)  # {"kind": "stop"|"estimate"|..., ...}
    log: list[str] = field(default_factory=list)

    def extend(self, other: "Output") -> None:
        self.radio += other.radio
        self.autopilot += other.autopilot
        self.records += other.records
        self.log += other.log


@dataclass
class _Timer:
    at: float
    tag: str
    patience: int
    end_of_instant: bool
    seq: int
    set_at: float = 0.0  # monotonic time it was set


@dataclass
class Vehicle:
    """One vehicle's agent: its core, its drivers' state machines, and its clock."""

    core: AgentCore
    datum: Datum
    rule: FixRule
    autopilot: Autopilot
    radio: FrameDecoder
    t0: float
    quiet: float = 0.3
    no_fix_warn: float = 30.0
    no_fix_give_up: float = 0.0
    partial_timeout: float = 2.0
    start_utc: float | None = None  # the mission's t0 as GPS (UTC) time; None: at the first fix
    max_fix_age: float = 2.0  # s: with start_utc, the fix of stop 0 is at most this old
    dive_retries: int = 1  # a failed dive is commanded again this many times (autopilot.dive_retries)
    clock: ClockOffset = field(default_factory=ClockOffset)
    # state
    phase: str = "waiting"  # waiting | surfaced | diving | climbing | fixing | done
    m0: float | None = None  # monotonic time of stop 0
    step_no: int = 0
    dive_until: float | None = None
    fix_wait_since: float | None = None
    last_warn: float | None = None
    last_rx: float | None = None  # monotonic time of the last frame heard
    held: list[Rx] = field(default_factory=list)
    pending_fix: Fix | None = None
    fixed_at: float = 0.0  # monotonic time of the pending fix
    gather_left: set[int] = field(default_factory=set)
    finished: str | None = None
    finished_at: float | None = None
    counters: dict[str, int] = field(default_factory=dict)
    listen: dict[str, Any] = field(default_factory=lambda: {"waypoints": True, "reports": True, "report_srcs": None,
                                                             "gather": []})
    _timers: list[_Timer] = field(default_factory=list)
    _seq: int = 0
    _last_fix_time: float | None = None
    _wall_minus_mono: float | None = None
    _last_tpv: Tpv | None = None
    _last_offset: float | None = None
    _last_bytes: float | None = None  # monotonic time of the last bytes from the modem
    _start_fix: tuple[float, Tpv] | None = None  # (monotonic time, TPV) of the last fix before the start
    _early: list[tuple[float, RadioFrame]] = field(default_factory=list)  # frames heard before the start
    _deferred_dive: tuple[float, float] | None = None  # a dive's u, commanded at the end of the step
    _leaving: bool = False  # firing the end-of-instant timers of a departure
    _dive_u: tuple[float, float] | None = None  # the dive being commanded (for a retry)
    _dive_tries: int = 0  # times it was commanded
    _retry_at: float | None = None  # monotonic time of its next try

    @property
    def me(self) -> int:
        return self.core.cfg.agent_id

    def local(self, mono: float) -> float:
        """The mission's local clock at monotonic time ``mono``."""
        return self.t0 + (mono - (self.m0 if self.m0 is not None else mono))

    def _count(self, what: str, n: int = 1) -> None:
        self.counters[what] = self.counters.get(what, 0) + n

    # ------------------------------------------------------------ the core
    def _step(self, events: list, mono: float) -> Output:
        out = Output()
        step = Step(step=self.step_no, agent=self.me, events=events)
        self.step_no += 1
        data = self.core.on_step_bytes(encode(step))
        out.log += [f"core: {line}" for line in self.core.log]
        self.core.log.clear()
        if data is None:
            return out
        try:
            ack = decode_ack(data)
        except DecodeError as exc:  # (the core's own bytes: never, but never silently)
            out.log.append(f"the core's ack does not decode: {exc}")
            return out
        now = self.local(mono)
        dived = False
        for a in ack.actions:
            if a.type == "tx":
                try:
                    out.radio += encode_frame(a.data, src=self.me, dst=a.dst, max_payload=self.radio.max_payload)
                    self._count("tx frames")
                except FramingError as exc:
                    self._count("tx refused")
                    out.log.append(f"radio: {exc}: not sent")
            elif a.type == "dive":
                dived = True
                self._dive(a.u, a.until, mono, out)
            elif a.type == "set_timer":
                eoi = a.at <= now + _EPS
                if dived and not eoi:
                    continue  # a timer due later, set after the dive of the same ack, is not set (docs/protocol.md)
                self._seq += 1
                self._timers.append(_Timer(a.at, a.tag, a.patience, eoi, self._seq, mono))
            elif a.type == "cancel_timer":
                self._timers = [t for t in self._timers if t.tag != a.tag]
            elif a.type == "listen":
                for key in ("waypoints", "reports", "report_srcs", "gather"):
                    value = getattr(a, key)
                    if value is not None:
                        self.listen[key] = value
            elif a.type == "stop":
                out.records.append({"kind": "stop", **self._stop_record(a)})
            elif a.type == "estimate":
                out.records.append({"kind": "estimate", "t_local": now, **a.model_dump(exclude={"type"})})
            elif a.type == "lead":
                out.records.append({"kind": "lead", "t_local": now, **a.model_dump(exclude={"type"})})
                out.log.append(f"leadership at stop {a.k}: follows a{a.leader} ({a.reason})")
            elif a.type == "finish":
                self.finished = a.status
                self.finished_at = mono
                self.phase = "done"  # (at a stop: surfaced) frames and timers still reach the core: it relays
                out.records.append({"kind": "finish", "t_local": now, "status": a.status, "k": self.core.k})
                out.log.append(f"mission finished: {a.status} at stop {self.core.k}")
        if self._deferred_dive is not None and not self._leaving:
            # the vehicle leaves now: the instant is over for it, so its end-of-instant timers fire first,
            # lower patience first, and what they send goes out while the antenna is up
            self._leaving = True
            try:
                while True:
                    eoi = [t for t in self._timers if t.end_of_instant]
                    if not eoi or self.core.mode is Mode.STOPPED:
                        break
                    low = min(t.patience for t in eoi)
                    group = sorted((t for t in eoi if t.patience == low), key=lambda t: (t.at, t.seq))
                    self._timers = [t for t in self._timers if t not in group]
                    out.extend(self._step([Timer(t=now, tag=t.tag) for t in group], mono))
            finally:
                self._leaving = False
            self._timers = [t for t in self._timers if not t.end_of_instant]
            self._start_dive(mono, out)
        return out

    def _stop_record(self, a) -> dict[str, Any]:
        tpv = self._last_tpv
        return {
            "k": a.k, "t": a.t, "x": list(a.x),
            "waypoint": list(a.waypoint) if a.waypoint is not None else None,
            "drift": list(a.drift) if a.drift is not None else None,
            "u": list(a.u) if a.u is not None else None,
            "u_requested": list(a.u_requested) if a.u_requested is not None else None,
            "clipped": a.clipped, "lost": a.lost, "rejoined": a.rejoined, "alone": a.alone,
            "x_fix": list(a.x), "t_local": a.t, "t_depart": None,
            # what only the world knows in simulation: the true position is "x" there, here the fix
            "u_applied": None, "neighbors": None,
            **({"resync": True} if a.resync else {}),
            "gps": None if tpv is None else {"time": tpv.time, "lat": tpv.lat, "lon": tpv.lon, "mode": tpv.mode,
                                             "eph": tpv.horizontal_error, "clock_offset": self._last_offset},
        }

    def _dive(self, u, until: float, mono: float, out: Output) -> None:
        self.dive_until = until
        self.phase = "diving"
        self._timers = [t for t in self._timers if t.end_of_instant]  # a dive cancels the timers due later
        self._deferred_dive = (float(u[0]), float(u[1]))  # started at the end of the step (_step)

    def _start_dive(self, mono: float, out: Output) -> None:
        """Command the dive (at the end of the step that decided it, after its end-of-instant timers).

        In simulation a vehicle diving at an instant still talks until the instant is over: its
        end-of-instant timers fire and what they send goes out before it is under. On a vehicle the dive
        starts at once (the control was computed for it) and those timers fire just before it, so their
        frames leave while the antenna is up.
        """
        if self._deferred_dive is None or self.dive_until is None:
            return
        u, until = self._deferred_dive, self.dive_until
        self._deferred_dive = None
        now = self.local(mono)
        data, events = self.autopilot.dive(tuple(u), mono)
        self._dive_u, self._dive_tries, self._retry_at = (float(u[0]), float(u[1])), 1, None
        out.autopilot += data
        out.records.append({"kind": "depart", "k": self.core.k, "t_local": now, "u": list(u), "until": until})
        out.log.append(f"dive from stop {self.core.k}: u = ({u[0]:.3f}, {u[1]:.3f}) m/s until t={until:.3f}")
        self._ap_events(events, mono, out)

    # ------------------------------------------------------------ drivers' reports in
    def on_tpv(self, report: dict[str, Any], *, mono: float, wall: float) -> Output:
        """A TPV report from gpsd, received at monotonic ``mono`` and wall clock ``wall``."""
        out = Output()
        tpv = Tpv.of(report)
        if tpv.time is not None:
            off, jumped = self.clock.measure(tpv.time, wall)
            self._last_offset = off
            if jumped is not None:
                out.log.append(f"clock jump: GPS - vehicle clock offset changed by {jumped:+.3f} s (now {off:+.3f} s); "
                               "the mission clock (monotonic) is unaffected")
                self._count("clock jumps")
                self._last_fix_time = None  # the receiver's time line moved: "not after the last fix" means nothing
        if tpv.time is not None and self._last_fix_time is not None and tpv.time <= self._last_fix_time:
            return out  # the same epoch again (gpsd reports GGA and RMC of one fix apart), or older
        why = self.rule.check(tpv)
        if why is not None:
            self._count("fixes refused")
            if self.phase in ("waiting", "fixing"):
                out.log.append(f"gps: fix refused: {why}")
            return out
        if self.phase == "waiting":
            self._take(tpv)
            self._start_fix = (mono, tpv)
            if not self.autopilot.linked:
                out.log.append("gps: fix accepted, waiting for the autopilot's HEARTBEAT to start")
                return out
            if self.start_utc is None:
                out.extend(self._start(mono, mono, tpv))
            return out
        if self.phase == "fixing":
            self._take(tpv)
            x = self.datum.to_xy(tpv.lat, tpv.lon)
            now = self.local(mono)
            waited = now - (self.dive_until if self.dive_until is not None else now)
            out.log.append(f"fix ({x[0]:.2f}, {x[1]:.2f}) m at t={now:.3f} ({waited:.2f} s after the dive's end)")
            self.phase = "surfaced"
            self.fix_wait_since = None
            self.pending_fix = Fix(t=now, x=x)
            self.fixed_at = mono
            self.gather_left = set(self.listen["gather"] or [])
            for rx in self.held:
                self.gather_left.discard(rx.src)
            out.extend(self._deliver_fix(mono, force=False))
        return out

    def _start(self, mono: float, m0: float, tpv: Tpv) -> Output:
        """Stop 0: the mission's clock reads t0 at monotonic ``m0``; the fix ``tpv`` is x_0."""
        self.m0 = m0
        x = self.datum.to_xy(tpv.lat, tpv.lon)
        out = Output()
        out.log.append(f"stop 0: fix ({x[0]:.2f}, {x[1]:.2f}) m at t={self.local(mono):.3f}, clock offset "
                       f"{self._last_offset if self._last_offset is not None else float('nan'):+.3f} s")
        self.phase = "surfaced"
        t = self.local(mono)
        early = [Rx(t=t, src=f.src, data=f.payload) for heard, f in self._early if mono - heard <= self.quiet]
        self._count("rx frames", len(early))
        self._count("rx before the start, dropped", len(self._early) - len(early))
        self._early = []
        out.extend(self._step([Start(t=t, x=x), *early], mono))
        return out

    def _take(self, tpv: Tpv) -> None:
        self._last_tpv = tpv
        self._last_fix_time = tpv.time

    def _quiet_since(self, mono: float, since: float) -> bool:
        """The radio has been quiet for ``quiet`` s, counting from ``since`` at the earliest."""
        last = since if self.last_rx is None else max(since, self.last_rx)
        return mono - last >= self.quiet

    def _deliver_fix(self, mono: float, *, force: bool) -> Output:
        if self.pending_fix is None:
            return Output()
        if self.gather_left and not force:
            # the reports gathered are waited for as the world waits for them: until the radio is quiet,
            # and at least one quiet period per end-of-instant slot this agent's relay waits (its patience),
            # so that deeper agents give up first (SetTimer.patience; TAG's depth slots)
            slots = 1 + self.core.role.report_patience
            if not (self._quiet_since(mono, self.fixed_at) and mono - self.fixed_at >= slots * self.quiet):
                return Output()
        # one step is one instant: its events carry the clock's reading now ("now" is the t of a step's
        # events, docs/protocol.md), so the control is computed for a dive that starts now
        t = self.local(mono)
        events: list = [Fix(t=t, x=self.pending_fix.x), *(Rx(t=t, src=r.src, data=r.data) for r in self.held)]
        self.pending_fix = None
        self.held = []
        self.gather_left = set()
        return self._step(events, mono)

    def on_radio_bytes(self, data: bytes, *, mono: float) -> Output:
        """Bytes from the modem."""
        out = Output()
        self._last_bytes = mono
        before = self.radio.dropped_total
        frames = self.radio.feed(data)
        if self.radio.dropped_total > before:
            out.log.append(f"radio: {self.radio.dropped_total - before} damaged frames dropped "
                           f"(so far {dict(sorted(self.radio.dropped.items()))})")
        for f in frames:
            out.extend(self.on_frame(f, mono=mono))
        return out

    def _filtered(self, f: RadioFrame) -> bool:
        if f.src == self.me or (f.dst is not None and f.dst != self.me):
            return True
        if self.phase in ("climbing", "fixing"):
            # held for the fix's step: the core's receive filter is the one it will say with the fix (a late fix
            # must not lose the waypoint that came before it); the core ignores what it does not want
            return False
        try:
            kind = peek_frame_kind(f.payload)
        except DecodeError:
            return False  # the core refuses it, counted
        if kind == "waypoint" and not self.listen["waypoints"]:
            return True
        if kind == "report":
            srcs = self.listen["report_srcs"]
            return not self.listen["reports"] or (srcs is not None and f.src not in srcs)
        return False

    def on_frame(self, f: RadioFrame, *, mono: float) -> Output:
        """One frame heard on the radio."""
        self.last_rx = mono
        if self._filtered(f):
            self._count("rx filtered")
            return Output()
        if self.phase == "waiting":
            # heard before our stop 0 (another vehicle's clock a few ms ahead, or ours behind): kept for the
            # start, as a modem buffers them; those older than a quiet period at the start are dropped there
            self._early.append((mono, f))
            del self._early[:-MAX_HELD]
            return Output()
        self._count("rx frames")
        rx = Rx(t=self.local(mono), src=f.src, data=f.payload)
        if self.phase in ("climbing", "fixing") or self.pending_fix is not None:
            self.held.append(rx)
            if len(self.held) > MAX_HELD:
                self.held.pop(0)
                self._count("rx dropped while waiting for a fix")
            self.gather_left.discard(f.src)
            return self._deliver_fix(mono, force=False) if self.pending_fix is not None else Output()
        return self._step([rx], mono)

    def on_autopilot_bytes(self, data: bytes, *, mono: float) -> Output:
        out = Output()
        self._ap_events(self.autopilot.feed(data, mono), mono, out)
        return out

    def _ap_events(self, events: list[ApEvent], mono: float, out: Output) -> None:
        for e in events:
            out.log.append(f"autopilot: {e.kind}" + (f" ({e.why})" if e.why else ""))
            if e.kind == "dive failed":
                self._dive_failed(e.why, mono, out)
            elif e.kind == "surfaced" and self.phase == "climbing":
                self._start_fixing(mono, out)

    def _dive_failed(self, why: str, mono: float, out: Output) -> None:
        """A dive the autopilot refused or did not acknowledge: commanded again ``dive_retries`` times,
        ``autopilot.ack_timeout`` s apart, while that leaves time before the dive's end; then the vehicle
        stays surfaced, a ``dive_failed`` record says so, and the stop comes at the dive's end as usual."""
        wait = self.autopilot.ack_timeout
        if (self.phase == "diving" and self._dive_tries <= self.dive_retries and self.dive_until is not None
                and self.local(mono) + wait < self.dive_until):
            self._retry_at = mono + wait
            self._count("dive retries")
            out.log.append(f"autopilot: dive of stop {self.core.k} failed (try {self._dive_tries} of "
                           f"{self.dive_retries + 1}); commanding it again in {wait:g} s")
            return
        self._retry_at = None
        self._count("dives failed")
        out.records.append({"kind": "dive_failed", "k": self.core.k, "t_local": self.local(mono), "why": why,
                            "tries": self._dive_tries})
        out.log.append("autopilot: the vehicle stays surfaced; the stop comes at the dive's end as usual")

    def _start_fixing(self, mono: float, out: Output) -> None:
        self.phase = "fixing"
        self.fix_wait_since = mono
        self.last_warn = mono

    # ------------------------------------------------------------ the clock
    def tick(self, *, mono: float, wall: float) -> Output:
        """Everything due at monotonic ``mono``: the autopilot's sends, the dive's end, timers, warnings."""
        out = Output()
        wm = wall - mono
        if self._wall_minus_mono is not None and abs(wm - self._wall_minus_mono) > self.clock.jump:
            out.log.append(f"clock jump: the vehicle's wall clock stepped by {wm - self._wall_minus_mono:+.3f} s; "
                           "the mission clock (monotonic) is unaffected")
            self._count("clock jumps")
        self._wall_minus_mono = wm
        data, events = self.autopilot.poll(mono)
        out.autopilot += data
        self._ap_events(events, mono, out)
        if self.radio.pending() and self._last_bytes is not None and mono - self._last_bytes > self.partial_timeout:
            self.radio.flush_partial()
            out.log.append(f"radio: a partial frame dropped (no end for {self.partial_timeout:g} s)")
        if self.phase == "waiting":
            if self.start_utc is not None and self._last_offset is not None and self._start_fix is not None:
                gps_now = wall + self._last_offset  # the wall clock corrected to GPS time (ClockOffset)
                got, tpv = self._start_fix
                if gps_now >= self.start_utc and self.autopilot.linked:
                    if mono - got > self.max_fix_age:
                        if self.last_warn is None or mono - self.last_warn >= self.no_fix_warn:
                            self.last_warn = mono
                            out.log.append(f"start time passed {gps_now - self.start_utc:.1f} s ago, no fix of the "
                                           f"last {self.max_fix_age:g} s: waiting for one")
                    else:
                        out.extend(self._start(mono, mono - (gps_now - self.start_utc), tpv))
            return out
        now = self.local(mono)
        if self.phase == "diving" and self._retry_at is not None and mono >= self._retry_at \
                and self._dive_u is not None and self.dive_until is not None and now < self.dive_until - _EPS:
            self._retry_at = None
            self._dive_tries += 1
            out.log.append(f"autopilot: dive of stop {self.core.k} commanded again (try {self._dive_tries})")
            data, events = self.autopilot.dive(self._dive_u, mono)
            out.autopilot += data
            self._ap_events(events, mono, out)
        if self.phase == "diving" and self.dive_until is not None and now >= self.dive_until - _EPS:
            self._retry_at = None
            data, events = self.autopilot.surface(mono)
            out.autopilot += data
            self._ap_events(events, mono, out)
            self.phase = "climbing"
            out.log.append(f"dive's end at t={now:.3f}: surfacing")
            if self.autopilot.state == "idle":  # the dive never started: already at the surface
                self._start_fixing(mono, out)
        if self.phase == "climbing" and not self.autopilot.linked:
            out.log.append("autopilot: link lost while surfacing; the first accepted fix says the vehicle is up")
            self._start_fixing(mono, out)
        if self.phase == "fixing" and self.fix_wait_since is not None:
            waited = mono - self.fix_wait_since
            if self.last_warn is not None and mono - self.last_warn >= self.no_fix_warn:
                self.last_warn = mono
                out.log.append(f"gps: no accepted fix for {waited:.0f} s; staying surfaced and listening")
                self._count("no fix warnings")
            if self.no_fix_give_up and waited >= self.no_fix_give_up:
                out.log.append(f"gps: no accepted fix for {waited:.0f} s (gps.no_fix_give_up): ending the mission")
                self.phase = "surfaced"
                self.fix_wait_since = None
                out.extend(self._step([Shutdown(reason=f"no GPS fix for {waited:.0f} s")], mono))
                self.phase = "done"
                return out
        if self.pending_fix is not None:
            out.extend(self._deliver_fix(mono, force=False))
        out.extend(self._fire_timers(mono))
        return out

    def _fire_timers(self, mono: float) -> Output:
        out = Output()
        if not self._timers or self.pending_fix is not None or self.phase in ("climbing", "fixing", "waiting"):
            return out
        now = self.local(mono)
        due = [t for t in self._timers if not t.end_of_instant and t.at <= now + _EPS]
        if not due:
            # end-of-instant timers: patience p fires once the radio is quiet and (1 + p) quiet periods
            # after it was set, lower patience first (the world's patience groups, on a real clock)
            eoi = [t for t in self._timers if t.end_of_instant]
            if not eoi:
                return out
            low = min(t.patience for t in eoi)
            due = [t for t in eoi if t.patience == low]
            first = min(t.set_at for t in due)
            if not (self._quiet_since(mono, first) and mono - first >= (1 + low) * self.quiet):
                return out
        due.sort(key=lambda t: (t.at, t.seq))
        fired = {id(t) for t in due}
        self._timers = [t for t in self._timers if id(t) not in fired]
        if self.core.mode is Mode.STOPPED:
            return out
        out.extend(self._step([Timer(t=now, tag=t.tag) for t in due], mono))
        if out.records or out.radio:
            self.last_rx = mono  # what this group caused is radio traffic of the instant
        return out

    def shutdown(self, reason: str, *, mono: float) -> Output:
        """End the mission (a signal, the end of the linger): the core finishes ``stopped`` if it had not."""
        if self.phase == "waiting":
            return Output()
        return self._step([Shutdown(reason=reason)], mono)
