"""Messages between the world and the agents, declared once and validated on decode.

The world drives every agent with :class:`Step` messages (a batch of events that
happened to that vehicle at one virtual instant) and each agent answers each step
with exactly one :class:`Ack` carrying everything the events caused (radio frames,
a dive command, timers, its stop record). Times inside events and actions are the
*vehicle's local clock* (docs/architecture.md); only the world knows true time.

Radio payloads (:class:`WaypointFrame`, :class:`ReportFrame`) travel as opaque
``bytes`` inside ``Tx`` actions and ``Rx`` events and are decoded by the receiving
agent with the same codec.
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

from pydantic import ConfigDict, Field, PlainSerializer, PlainValidator, Strict, WithJsonSchema, model_validator

from .fields import AgentId, Blob, Count, Finite, Flag, Message, Vec2
from .reports import MAX_ENTRIES, ReportEntry, Reports, ReportsError  # (ReportEntry: a message of this catalogue)

__all__ = [
    "PROTOCOL_VERSION",
    "version_mismatch",
    "Vec2",
    "Start",
    "Fix",
    "Rx",
    "Timer",
    "Shutdown",
    "Resync",
    "Event",
    "Step",
    "Tx",
    "Dive",
    "SetTimer",
    "CancelTimer",
    "Listen",
    "StopRecord",
    "EstimateRecord",
    "Lead",
    "Finish",
    "Action",
    "Ack",
    "ack_of",
    "step_of",
    "Progress",
    "WaypointFrame",
    "ReportEntry",
    "ReportFrame",
    "Frame",
]


#: the version of this contract (docs/protocol.md). The world states it in the Start
#: event of step 0 (``Start.protocol``), and every agent states its own in its answer to
#: step 0 (``Ack.protocol``); the world refuses an agent whose version differs (or that
#: states none). Bump it whenever a message or its meaning changes incompatibly.
PROTOCOL_VERSION = 1


def version_mismatch(*, agent_id: int, agent: int | None, world: int = PROTOCOL_VERSION) -> str | None:
    """Why agent ``agent_id``, stating protocol version ``agent`` (None: none), is refused by a world speaking ``world``.

    None when it is not refused. The message names both versions (docs/protocol.md).
    """
    if agent == world:
        return None
    said = "did not state its protocol version (Ack.protocol)" if agent is None else f"speaks protocol version {agent}"
    return f"protocol version mismatch: agent {agent_id} {said}, the world speaks protocol version {world}"


# ---------------------------------------------------------------- world -> agent
class Start(Message):
    """The mission starts: the vehicle is surfaced at t0 with its first GPS fix (stop 0)."""

    type: Literal["start"] = "start"
    t: Finite
    x: Vec2
    #: the world's protocol version (:data:`PROTOCOL_VERSION`; None from a world before versions)
    protocol: Count | None = None


class Fix(Message):
    """The vehicle surfaced: a GPS fix x and the clock reading t (resynchronised or not)."""

    type: Literal["fix"] = "fix"
    t: Finite
    x: Vec2


class Rx(Message):
    """A radio frame from agent ``src`` reached this vehicle at local time ``t``."""

    type: Literal["rx"] = "rx"
    t: Finite
    src: AgentId
    data: Blob


class Timer(Message):
    """A timer the agent set (``SetTimer``) fired at local time ``t``."""

    type: Literal["timer"] = "timer"
    t: Finite
    tag: Annotated[str, Strict(), Field(max_length=32)]


class Shutdown(Message):
    """The run is over (or aborted); the agent should finish and exit."""

    type: Literal["shutdown"] = "shutdown"
    reason: Annotated[str, Strict(), Field(max_length=200)]


class Resync(Message):
    """This agent is (re-)admitted to a running mission: its vehicle is surfaced at ``x``.

    Sent by the world to an agent whose process came back after it was counted dead
    (it froze past its lease and resumed, or it was started again with ``--rejoin``):
    ``x`` is a GPS fix of where its vehicle is now (it finished the dive it was on, then
    drifted with the current, surfaced), ``t`` the clock reading, ``k`` the fleet's round
    now (the stops of the mission's schedule at or before the world's time). The agent
    takes stop ``k`` as its own and rejoins at the next waypoint it hears. A step that
    carries a Resync starts the agent's step sequence anew from its number.
    """

    type: Literal["resync"] = "resync"
    t: Finite
    x: Vec2
    k: Count


Event = Annotated[Union[Start, Fix, Rx, Timer, Shutdown, Resync], Field(discriminator="type")]


class Step(Message):
    """One batch of events for one agent; answered by exactly one :class:`Ack`."""

    step: Count
    agent: AgentId
    events: list[Event] = Field(min_length=1, max_length=10_000)


_EVENT_TYPES: frozenset[type] = frozenset()  # (filled in below Ack: every event model)
_ACTION_TYPES: frozenset[type] = frozenset()


def _trusted(cls: type, fields: dict, fields_set: set[str]) -> Message:
    """An instance of message ``cls`` with these field values, not validated again.

    ``fields`` holds every field, in the model's order, with the values validation
    would have left (the caller has checked them); the instance is the one validation
    gives (its field dict, set fields, no extra or private state).
    """
    m = object.__new__(cls)
    object.__setattr__(m, "__dict__", fields)
    object.__setattr__(m, "__pydantic_fields_set__", fields_set)
    object.__setattr__(m, "__pydantic_extra__", None)
    object.__setattr__(m, "__pydantic_private__", None)
    return m


def _count(v: object) -> bool:
    return type(v) is int and 0 <= v <= 2**53


def _agent_id(v: object) -> bool:
    return type(v) is int and 1 <= v <= 1_000_000


def step_of(*, step: int, agent: int, events: list) -> Step:
    """``Step(step=..., agent=..., events=...)`` for events the world built itself (models, already validated).

    Laid out as validation would without validating them again (a Step costs its
    events' instance checks). Anything that is not plainly valid goes through
    validation, which raises as it always has.
    """
    if _count(step) and _agent_id(agent) and 1 <= len(events) <= 10_000 and all(
        type(e) in _EVENT_TYPES for e in events
    ):
        return _trusted(Step, {"step": step, "agent": agent, "events": list(events)}, {"step", "agent", "events"})
    return Step(step=step, agent=agent, events=events)


# ---------------------------------------------------------------- agent -> world
class Tx(Message):
    """Transmit a radio frame now, to ``dst`` or (``None``) to everyone in range."""

    type: Literal["tx"] = "tx"
    dst: AgentId | None = None
    data: Blob


class Dive(Message):
    """Dive now with Cartesian velocity ``u`` until the local clock reads ``until``."""

    type: Literal["dive"] = "dive"
    u: Vec2
    until: Finite


class SetTimer(Message):
    """Wake me at local time ``at`` while I stay surfaced (cancelled by a dive).

    Timers due at the same instant fire in increasing ``patience``, each group once
    the radio traffic caused by the groups before it is quiet. Agents waiting for
    reports use it as depth-ordered time-outs (a deeper agent gives up first, so its
    frame still reaches a parent that is waiting), as in TAG's depth slots (Madden et
    al., OSDI 2002).
    """

    type: Literal["set_timer"] = "set_timer"
    at: Finite
    tag: Annotated[str, Strict(), Field(max_length=32)]
    patience: Annotated[int, Strict(), Field(ge=0, le=2**16)] = 0


class CancelTimer(Message):
    """Cancel every timer with this ``tag`` that I set before this action and that has not fired."""

    type: Literal["cancel_timer"] = "cancel_timer"
    tag: Annotated[str, Strict(), Field(max_length=32)]


class Listen(Message):
    """Which radio frames wake me from now on (the modem's receive filter).

    Frames of a kind I do not listen to, or reports from a source not in
    ``report_srcs``, are still received (the radio counts them delivered, and
    ``rx_filtered``) but dropped before they reach me, so they cost no step. An
    agent declares only what it would ignore anyway. Until its first ``Listen`` it
    hears everything from anyone; a field left None keeps its setting.

    ``gather`` asks the world to hand me, at each surfacing, my fix and the report
    frames of these agents (my report children) in one step: my inputs of that
    instant are held until a report frame from each of them has arrived, or until the
    instant's radio is quiet. Held inputs are delivered in the order they arrived, at
    the same virtual instant, so the agent sees the same events in the same order in
    fewer steps. An empty list turns gathering off.
    """

    type: Literal["listen"] = "listen"
    waypoints: Flag | None = None
    reports: Flag | None = None
    report_srcs: list[AgentId] | None = Field(default=None, max_length=1_000_000)
    gather: list[AgentId] | None = Field(default=None, max_length=1_000_000)


class StopRecord(Message):
    """What the agent knows of stop k: fix, waypoint aimed for, drift, the dive's control.

    ``drift`` is delta_k = x_k - W_k (eq. 2.25); ``u`` is the (possibly clipped)
    control of the dive that ended at this stop; ``u_requested`` the control law's
    value before clipping to u_max.
    """

    type: Literal["stop"] = "stop"
    k: Count
    t: Finite
    x: Vec2
    waypoint: Vec2 | None = None
    drift: Vec2 | None = None
    u: Vec2 | None = None
    u_requested: Vec2 | None = None
    clipped: Flag = False
    lost: Flag = False
    rejoined: Flag = False
    resync: Flag = False  # the stop the world resynchronised this agent at (after a restart)
    alone: Flag = False


class EstimateRecord(Message):
    """The disturbance estimate (eqs. 4.6, 4.7) held by the agent during stop k."""

    type: Literal["estimate"] = "estimate"
    k: Count
    n: Count
    mu: Vec2
    sigma: tuple[Vec2, Vec2]
    gamma: Finite | None = None
    replanned: Flag = False


class Lead(Message):
    """This agent's leadership changed at stop k: it took over (``leader`` is itself) or stepped down.

    ``leader`` is whom it follows from now on; ``reason`` says why (issue 12: the
    formation survives its leader). The world records it in ``leadership``.
    """

    type: Literal["lead"] = "lead"
    k: Count
    leader: AgentId
    reason: Annotated[str, Strict(), Field(max_length=200)]


class Finish(Message):
    """The agent has finished its mission with this status."""

    type: Literal["finish"] = "finish"
    status: Literal["arrived", "lost", "stopped"]


Action = Annotated[
    Union[Tx, Dive, SetTimer, CancelTimer, Listen, StopRecord, EstimateRecord, Lead, Finish], Field(discriminator="type")
]


class Ack(Message):
    """The agent's one answer to step ``step``: everything the events caused."""

    step: Count
    agent: AgentId
    actions: list[Action] = Field(default_factory=list, max_length=10_000)
    pid: Annotated[int, Strict(), Field(ge=0)] | None = None
    rejected: Count = 0
    #: the agent's protocol version (:data:`PROTOCOL_VERSION`). It must be present in the
    #: answer to step 0, where the world checks it (an ack built from these models always
    #: carries it: the default); afterwards it is not checked
    protocol: Count = Field(default=PROTOCOL_VERSION, description=(
        "the agent's protocol version: must be present in the answer to step 0 (the world refuses the agent "
        "otherwise, or if it differs from the world's); not checked afterwards"))


_EVENT_TYPES = frozenset((Start, Fix, Rx, Timer, Shutdown, Resync))
_ACTION_TYPES = frozenset((Tx, Dive, SetTimer, CancelTimer, Listen, StopRecord, EstimateRecord, Lead, Finish))
_ACK_SET = frozenset(("step", "agent", "actions", "pid", "rejected"))


def ack_of(*, step: int, agent: int, actions: list, pid: int | None, rejected: int) -> Ack:
    """``Ack(step=..., agent=..., actions=..., pid=..., rejected=...)`` for actions the agent built itself (models).

    Laid out as validation would (the protocol version its default) without validating
    the actions again. Anything that is not plainly valid goes through validation,
    which raises as it always has.
    """
    if _count(step) and _agent_id(agent) and len(actions) <= 10_000 and _count(rejected) and (
        pid is None or (type(pid) is int and pid >= 0)
    ) and all(type(a) in _ACTION_TYPES for a in actions):
        return _trusted(Ack, {"step": step, "agent": agent, "actions": list(actions), "pid": pid, "rejected": rejected,
                              "protocol": PROTOCOL_VERSION}, set(_ACK_SET))
    return Ack(step=step, agent=agent, actions=actions, pid=pid, rejected=rejected)


class Progress(Message):
    """World progress, published for the launcher's progress bar."""

    t: Finite
    t_end: Finite
    stops: Count
    live: Count
    done: Flag = False
    #: before the mission: ``live`` agents of ``agents`` are up so far (the readiness handshake)
    starting: Flag = False
    agents: Count = 0
    #: with ``done``: why the run was aborted (the record's ``aborted``), which the launcher says even when
    #: the record could not be written (a full disk, issue 24); None otherwise
    aborted: Annotated[str, Field(max_length=1000)] | None = None


# ---------------------------------------------------------------- radio frames
class WaypointFrame(Message):
    """Waypoint of round ``round``: where (``w``, the waypoint of agent ``basis``) and when.

    The receiver j computes its own waypoint as W^j = w + c_Lj - c_L,basis: with
    flooding basis is the leader (eq. 3.14), along a tree it is the parent (eq. 3.15).
    It also carries the leader's receipt for the reports of the last rounds
    (``acked``), so agents stop re-sending those (section 4.3's history, trimmed).

    With leadership succession on (scenario ``[leadership]``), it also carries the
    origin's disturbance estimate (``est_n`` reports, ``est_mu``, ``est_sigma``, eqs.
    4.6, 4.7), so a successor carries it on. They are None (and not encoded: the frame
    keeps its size) otherwise.
    """

    kind: Literal["waypoint"] = "waypoint"
    src: AgentId
    origin: AgentId
    basis: AgentId
    round: Annotated[int, Strict(), Field(ge=1, le=2**53)]
    w: Vec2
    arrival: Finite
    final: Flag = False
    # the leader's receipt for the reports it holds: acked[i] is a bitmap over the
    # fleet's sorted agent ids (bit n of byte n // 8, least significant first) for
    # round acked_to - len(acked) + 1 + i; nobody re-sends a report it acknowledges
    acked_to: Annotated[int, Strict(), Field(ge=0, le=2**53)] = 0
    acked: list[Blob] = Field(default_factory=list, max_length=64)
    est_n: Count | None = None
    est_mu: Vec2 | None = None
    est_sigma: tuple[Vec2, Vec2] | None = None


def _reports_in(value: object) -> Reports:
    """Packed rows from the wire (bytes), a Reports table, or ReportEntry models (in code)."""
    try:
        if isinstance(value, Reports):
            return value
        if isinstance(value, (bytes, bytearray, memoryview)):
            return Reports.from_bytes(bytes(value))
        if isinstance(value, (list, tuple)) and all(isinstance(e, ReportEntry) for e in value):
            return Reports.from_rows(value)
    except ReportsError as exc:
        raise ValueError(str(exc)) from None
    raise ValueError(f"reports are packed bytes, not {type(value).__name__}")


#: the rows of a report frame, packed (protocol.reports): validated and merged vectorised
PackedReports = Annotated[
    Reports,
    PlainValidator(_reports_in),
    PlainSerializer(lambda r: r.to_bytes(), return_type=bytes),
    WithJsonSchema({
        "type": "string", "format": "binary", "maxLength": 32 * MAX_ENTRIES,
        "description": "report rows packed 32 bytes each, little-endian: origin u32, round u32, "
                       "w_bar[0] f64, w_bar[1] f64, dt f64 (a multiple of 32 bytes; see report_entry)",
    }),
]


class ReportFrame(Message):
    """Disturbance reports travelling towards the leader (section 4.3).

    ``entries`` are the reports themselves, packed 32 bytes a row
    (:class:`protocol.reports.Reports`; iterating it yields :class:`ReportEntry`).
    Along a tree, a parent forwards its children's report frames unopened in
    ``carried`` (encoded ``ReportFrame`` bytes), so each report is decoded once, by
    the leader, however deep the tree. Flooded reports travel as ``entries``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, arbitrary_types_allowed=True)

    kind: Literal["report"] = "report"
    src: AgentId
    entries: PackedReports = Field(default_factory=Reports.empty)
    carried: list[Blob] = Field(default_factory=list, max_length=4096)

    @model_validator(mode="after")
    def _not_empty(self) -> "ReportFrame":
        if not len(self.entries) and not self.carried:
            raise ValueError("a report frame carries at least one entry or frame")
        return self


Frame = Annotated[Union[WaypointFrame, ReportFrame], Field(discriminator="kind")]
