"""auvfleet.protocol.codec: a table of known-good messages checked both ways, a table of known-bad
inputs refused with DecodeError, and hypothesis properties (h11's tables).
"""

from __future__ import annotations

import math
from typing import Any, Callable

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from auvfleet.protocol import messages as M
from auvfleet.protocol.codec import (
    DecodeError, _peek_unpacked, decode_ack, decode_frame, decode_progress, decode_step, encode, peek_frame_kind,
)
from auvfleet.protocol.reports import ENTRY_DTYPE, Reports


def raw_rows(*rows: tuple) -> bytes:
    """Packed report rows, unchecked (origin, round, (wx, wy), dt): what a faulty sender could put on the air."""
    return np.array(list(rows), dtype=ENTRY_DTYPE).tobytes()

PROPERTY = settings(max_examples=150, deadline=None, derandomize=True)

WP = M.WaypointFrame(src=2, origin=1, basis=2, round=3, w=(12.5, -3.0), arrival=24.0, final=False)
REPORT = M.ReportFrame(
    src=4, entries=[M.ReportEntry(origin=4, round=2, w_bar=(-1.0, 1.0), dt=8.0),
                    M.ReportEntry(origin=5, round=2, w_bar=(-0.5, 0.25), dt=7.5)],
)
STOP = M.StopRecord(k=3, t=24.0, x=(1.0, 2.0), waypoint=(1.5, 2.5), drift=(-0.5, -0.5), u=(3.0, 4.0),
                    u_requested=(6.0, 8.0), clipped=True, lost=False, rejoined=True, alone=False)

#: (decoder, message): every message type in protocol.messages, each wrapped as it travels
GOOD: list[tuple[Callable[[bytes], Any], BaseModel]] = [
    (decode_step, M.Step(step=0, agent=1, events=[M.Start(t=0.0, x=(0.0, 0.0))])),
    (decode_step, M.Step(step=7, agent=3, events=[M.Fix(t=8.25, x=(-50.0, 50.0))])),
    (decode_step, M.Step(step=8, agent=3, events=[M.Rx(t=8.25, src=1, data=encode(WP)), M.Rx(t=8.25, src=2, data=b"")])),
    (decode_step, M.Step(step=9, agent=3, events=[M.Timer(t=10.25, tag="window")])),
    (decode_step, M.Step(step=10, agent=1_000_000, events=[M.Shutdown(reason="mission complete")])),
    (decode_step, M.Step(step=41, agent=3, events=[M.Resync(t=44.0, x=(73.9, -16.1), k=11)])),
    (decode_step, M.Step(step=11, agent=2, events=[M.Fix(t=1.0, x=(1.0, 1.0)), M.Rx(t=1.0, src=1, data=b"\x00\xff"),
                                                   M.Timer(t=1.0, tag="hold")])),
    (decode_ack, M.Ack(step=0, agent=1, actions=[])),
    (decode_ack, M.Ack(step=1, agent=1, actions=[M.Tx(dst=None, data=encode(WP)), M.Tx(dst=5, data=encode(REPORT))])),
    (decode_ack, M.Ack(step=2, agent=2, actions=[STOP, M.Dive(u=(3.0, 4.0), until=32.0)], pid=4242, rejected=3)),
    (decode_ack, M.Ack(step=3, agent=2, actions=[M.SetTimer(at=10.5, tag="resend")])),
    (decode_ack, M.Ack(step=3, agent=2, actions=[M.SetTimer(at=10.5, tag="flush", patience=7), M.CancelTimer(tag="flush")])),
    (decode_ack, M.Ack(step=4, agent=2, actions=[M.Listen(waypoints=False, reports=True, report_srcs=[3, 4]), M.Listen()])),
    (decode_ack, M.Ack(step=4, agent=1, actions=[
        M.EstimateRecord(k=4, n=20, mu=(-1.0, 1.0), sigma=((0.25, 0.0), (0.0, 0.25)), gamma=2.5, replanned=True),
        M.EstimateRecord(k=5, n=0, mu=(0.0, 0.0), sigma=((0.0, 0.0), (0.0, 0.0))),
    ])),
    (decode_ack, M.Ack(step=5, agent=1, actions=[M.StopRecord(k=0, t=0.0, x=(0.0, 0.0)), M.Finish(status="arrived")])),
    (decode_ack, M.Ack(step=6, agent=4, actions=[M.Finish(status="lost")])),
    (decode_ack, M.Ack(step=6, agent=4, actions=[M.Finish(status="stopped")])),
    (decode_ack, M.Ack(step=7, agent=2, actions=[M.Lead(k=8, leader=2, reason="takeover: no waypoint from a1 for 1 rounds"),
                                                 M.Lead(k=10, leader=1, reason="step down: a1 ranks higher")])),
    (decode_frame, WP),
    (decode_frame, M.WaypointFrame(src=1, origin=1, basis=1, round=18, w=(500.0, 500.0), arrival=140.0, final=True)),
    (decode_frame, REPORT),
    (decode_frame, M.WaypointFrame(src=1, origin=1, basis=1, round=5, w=(1.0, 2.0), arrival=40.0,
                                   acked_to=4, acked=[b"\x1f", b"\x00", b"\x17"])),
    (decode_frame, M.WaypointFrame(src=3, origin=2, basis=3, round=9, w=(1.0, 2.0), arrival=36.0, acked_to=8,
                                   acked=[b"\x1f"], est_n=36, est_mu=(-1.0, 1.0), est_sigma=((0.25, 0.0), (0.0, 0.25)))),
    (decode_progress, M.Progress(t=12.0, t_end=140.0, stops=30, live=5)),
    (decode_progress, M.Progress(t=140.0, t_end=140.0, stops=90, live=4, done=True)),
]


def test_good_table_covers_every_message_type() -> None:
    seen: set[type] = set()

    def walk(m: Any) -> None:
        if isinstance(m, BaseModel):
            seen.add(type(m))
            for name in type(m).model_fields:
                walk(getattr(m, name))
        elif isinstance(m, (list, tuple, Reports)):
            for x in m:
                walk(x)

    for _, msg in GOOD:
        walk(msg)
    declared = {getattr(M, n) for n in M.__all__ if isinstance(getattr(M, n), type) and issubclass(getattr(M, n), BaseModel)}
    assert declared - seen == set()


@pytest.mark.parametrize(("decoder", "message"), GOOD, ids=lambda x: getattr(x, "__name__", type(x).__name__))
def test_known_good_round_trips(decoder: Callable[[bytes], Any], message: BaseModel) -> None:
    data = encode(message)
    assert isinstance(data, bytes)
    back = decoder(data)
    assert back == message
    assert type(back) is type(message)
    assert encode(back) == data  # and it is stable
    assert decoder(bytearray(data)) == message  # any bytes-like


def test_frames_inside_steps_decode_too() -> None:
    step = decode_step(encode(GOOD[2][1]))
    assert decode_frame(step.events[0].data) == WP


# --- known bad ----------------------------------------------------------------------------


def packed(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


START = {"type": "start", "t": 0.0, "x": [0.0, 0.0]}


def step_with(**over: Any) -> bytes:
    obj = {"step": 0, "agent": 1, "events": [START]}
    obj.update(over)
    return packed(obj)


def event(**over: Any) -> bytes:
    ev = dict(START)
    ev.update(over)
    return packed({"step": 0, "agent": 1, "events": [ev]})


GOOD_STEP = encode(GOOD[0][1])
GOOD_WP = encode(WP)


BAD: list[Any] = [
    # not msgpack / not bytes
    pytest.param(decode_step, b"\xc1", id="garbage-never-used-byte"),
    pytest.param(decode_step, b"\xff\xfe\xfd\x00garbage", id="garbage"),
    pytest.param(decode_step, b"", id="empty"),
    pytest.param(decode_step, GOOD_STEP[:-1], id="truncated-by-one"),
    pytest.param(decode_step, GOOD_STEP[: len(GOOD_STEP) // 2], id="truncated-half"),
    pytest.param(decode_step, GOOD_STEP + b"\x00", id="trailing-bytes"),
    pytest.param(decode_frame, GOOD_WP[:-3], id="frame-truncated"),
    pytest.param(decode_step, "not bytes", id="str-not-bytes"),
    pytest.param(decode_step, None, id="none-not-bytes"),
    pytest.param(decode_step, b"\x91" * 5000 + b"\xc0", id="deeply-nested"),
    pytest.param(decode_step, packed({1: 2}), id="int-map-key"),
    # wrong shapes and types
    pytest.param(decode_step, packed([0, 1, [START]]), id="array-not-map"),
    pytest.param(decode_step, packed(5), id="int-not-map"),
    pytest.param(decode_step, step_with(events=[]), id="no-events"),
    pytest.param(decode_step, step_with(events=START), id="events-not-list"),
    pytest.param(decode_step, step_with(agent=[1]), id="agent-list"),
    pytest.param(decode_step, step_with(step=None), id="step-none"),
    pytest.param(decode_step, event(x=[0.0]), id="vec-too-short"),
    pytest.param(decode_step, event(x=[0.0, 0.0, 0.0]), id="vec-too-long"),
    pytest.param(decode_step, event(x={"a": 1}), id="vec-map"),
    pytest.param(decode_step, event(t=b"\x00"), id="t-bytes"),
    pytest.param(decode_step, packed({"step": 0, "agent": 1, "events": [{"type": "timer", "t": 0.0, "tag": 5}]}), id="tag-int"),
    pytest.param(decode_step, packed({"step": 0, "agent": 1, "events": [{"type": "timer", "t": 0.0, "tag": "x" * 33}]}), id="tag-too-long"),
    pytest.param(decode_step, step_with(step="5"), id="step-str"),
    pytest.param(decode_step, step_with(step=True), id="step-bool"),
    pytest.param(decode_step, step_with(agent="1"), id="agent-str"),
    pytest.param(decode_step, event(t="1.5"), id="t-str"),
    pytest.param(decode_step, event(x=["1", "2"]), id="vec-of-str"),
    pytest.param(decode_step, packed({"step": 0, "agent": 1, "events": [{"type": "rx", "t": 0.0, "src": 2, "data": "abc"}]}),
                 id="rx-data-str"),
    pytest.param(decode_frame, packed({**WP.model_dump(), "final": "yes"}), id="final-str"),
    # NaN / inf anywhere a float is
    pytest.param(decode_step, event(t=math.nan), id="t-nan"),
    pytest.param(decode_step, event(t=math.inf), id="t-inf"),
    pytest.param(decode_step, event(x=[0.0, -math.inf]), id="x-inf"),
    pytest.param(decode_frame, packed({**WP.model_dump(), "w": [math.nan, 0.0]}), id="frame-w-nan"),
    pytest.param(decode_frame, packed({**WP.model_dump(), "arrival": math.inf}), id="frame-arrival-inf"),
    pytest.param(decode_ack, packed({"step": 0, "agent": 1, "actions": [{"type": "dive", "u": [math.nan, 0.0], "until": 1.0}]}), id="dive-nan"),
    pytest.param(decode_progress, packed({"t": math.nan, "t_end": 1.0, "stops": 0, "live": 1}), id="progress-nan"),
    pytest.param(decode_frame, packed({"kind": "report", "src": 1, "entries": raw_rows((1, 1, (0.0, 0.0), math.inf))}), id="report-dt-inf"),
    pytest.param(decode_frame, packed({"kind": "report", "src": 1, "entries": raw_rows((1, 1, (0.0, 0.0), 1.0), (2, 1, (math.nan, 0.0), 1.0))}), id="report-w-nan"),
    # unknown fields and tags
    pytest.param(decode_step, step_with(extra=1), id="unknown-field"),
    pytest.param(decode_step, event(colour="red"), id="unknown-event-field"),
    pytest.param(decode_frame, packed({**WP.model_dump(), "hops": 2}), id="unknown-frame-field"),
    pytest.param(decode_step, event(type="teleport"), id="unknown-event-type"),
    pytest.param(decode_step, packed({"step": 0, "agent": 1, "events": [{"t": 0.0, "x": [0.0, 0.0]}]}), id="missing-type-tag"),
    pytest.param(decode_ack, packed({"step": 0, "agent": 1, "actions": [{"type": "explode"}]}), id="unknown-action-type"),
    pytest.param(decode_frame, packed({**WP.model_dump(), "kind": "gossip"}), id="unknown-frame-kind"),
    pytest.param(decode_frame, packed({**WP.model_dump(exclude={"kind"})}), id="frame-without-kind"),
    pytest.param(decode_ack, packed({"step": 0, "agent": 1, "actions": [{"type": "finish", "status": "exploded"}]}), id="unknown-status"),
    # out of range numbers
    pytest.param(decode_step, step_with(step=-1), id="negative-step"),
    pytest.param(decode_ack, packed({"step": -3, "agent": 1, "actions": []}), id="ack-negative-step"),
    pytest.param(decode_step, step_with(agent=0), id="agent-id-0"),
    pytest.param(decode_step, step_with(agent=-2), id="agent-id-negative"),
    pytest.param(decode_step, step_with(agent=1_000_001), id="agent-id-too-big"),
    pytest.param(decode_ack, packed({"step": 0, "agent": 0, "actions": []}), id="ack-agent-0"),
    pytest.param(decode_ack, packed({"step": 0, "agent": 1, "actions": [{"type": "tx", "dst": 0, "data": b""}]}), id="tx-dst-0"),
    pytest.param(decode_frame, packed({**WP.model_dump(), "src": 0}), id="frame-src-0"),
    pytest.param(decode_frame, packed({**WP.model_dump(), "round": 0}), id="frame-round-0"),
    pytest.param(decode_frame, packed({**WP.model_dump(), "acked": [b"\x01"] * 65}), id="receipt-too-long"),
    pytest.param(decode_frame, packed({**WP.model_dump(), "acked": ["ff"]}), id="receipt-not-bytes"),
    pytest.param(decode_frame, packed({**WP.model_dump(), "acked_to": -1}), id="receipt-negative-round"),
    pytest.param(decode_frame, packed({**WP.model_dump(), "est_n": -1}), id="carried-estimate-negative-n"),
    pytest.param(decode_frame, packed({**WP.model_dump(), "est_mu": [math.nan, 0.0]}), id="carried-estimate-nan"),
    pytest.param(decode_ack, packed({"step": 0, "agent": 1, "actions": [{"type": "lead", "k": 1, "leader": 0, "reason": ""}]}), id="lead-leader-0"),
    pytest.param(decode_frame, packed({"kind": "report", "src": 1, "entries": b""}), id="report-no-entries"),
    pytest.param(decode_frame, packed({"kind": "report", "src": 1, "entries": raw_rows((1, 1, (0.0, 0.0), 0.0))}), id="report-dt-0"),
    pytest.param(decode_frame, packed({"kind": "report", "src": 1, "entries": raw_rows((0, 1, (0.0, 0.0), 1.0))}), id="report-origin-0"),
    pytest.param(decode_frame, packed({"kind": "report", "src": 1, "entries": raw_rows((1_000_001, 1, (0.0, 0.0), 1.0))}), id="report-origin-too-big"),
    pytest.param(decode_frame, packed({"kind": "report", "src": 1, "entries": raw_rows((1, 0, (0.0, 0.0), 1.0))}), id="report-round-0"),
    pytest.param(decode_frame, packed({"kind": "report", "src": 1, "entries": raw_rows((1, 1, (0.0, 0.0), 1.0))[:-1]}), id="report-torn-row"),
    pytest.param(decode_frame, packed({"kind": "report", "src": 1, "entries": [{"origin": 1, "round": 1, "w_bar": [0.0, 0.0], "dt": 1.0}]}), id="report-rows-not-packed"),
    pytest.param(decode_ack, packed({"step": 0, "agent": 1, "actions": [{"type": "stop", "k": -1, "t": 0.0, "x": [0.0, 0.0]}]}), id="stop-negative-k"),
    pytest.param(decode_ack, packed({"step": 0, "agent": 1, "actions": [], "rejected": -1}), id="negative-rejected"),
    pytest.param(decode_step, packed({"step": 0, "agent": 1, "events": [{"type": "rx", "t": 0.0, "src": 2, "data": b"x" * (1_048_576 + 1)}]}), id="rx-data-too-long"),
    # the wrong decoder for the message
    pytest.param(decode_frame, GOOD_STEP, id="step-as-frame"),
    pytest.param(decode_step, GOOD_WP, id="frame-as-step"),
    pytest.param(decode_ack, GOOD_STEP, id="step-as-ack"),
    pytest.param(decode_progress, GOOD_STEP, id="step-as-progress"),
]


@pytest.mark.parametrize(("decoder", "data"), BAD)
def test_known_bad_is_refused(decoder: Callable[[Any], Any], data: Any) -> None:
    with pytest.raises(DecodeError) as info:
        decoder(data)
    assert str(info.value)  # says why
    assert isinstance(info.value, ValueError)


def test_decode_error_names_the_field() -> None:
    with pytest.raises(DecodeError, match=r"agent"):
        decode_step(step_with(agent=0))
    with pytest.raises(DecodeError, match=r"events\.0.*t"):
        decode_step(event(t=math.nan))
    with pytest.raises(DecodeError, match="not msgpack"):
        decode_step(b"\xc1")


def test_oversized_message_is_refused_before_parsing() -> None:
    with pytest.raises(DecodeError, match="exceeds"):
        decode_step(b"\x00" * (4 * 1024 * 1024 + 1))


# --- properties ------------------------------------------------------------------------------

DECODERS = [decode_step, decode_ack, decode_frame, decode_progress]


@PROPERTY
@given(data=st.binary(max_size=256), which=st.sampled_from(DECODERS))
def test_random_bytes_raise_only_decode_error(data: bytes, which: Callable[[bytes], Any]) -> None:
    try:
        which(data)
    except DecodeError:
        pass


msgpack_values = st.recursive(
    st.none() | st.booleans() | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=12) | st.binary(max_size=12)
    | st.sampled_from(["start", "fix", "rx", "timer", "shutdown", "tx", "dive", "stop", "waypoint", "report"]),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(
        st.sampled_from(["step", "agent", "events", "actions", "type", "kind", "t", "x", "src", "data", "w",
                         "entries", "round", "origin", "basis", "arrival", "tag", "u", "until", "k", "zzz"]),
        kids, max_size=6),
    max_leaves=20,
)


@PROPERTY
@given(obj=msgpack_values, which=st.sampled_from(DECODERS))
def test_random_msgpack_structures_raise_only_decode_error(obj: Any, which: Callable[[bytes], Any]) -> None:
    data = msgpack.packb(obj, use_bin_type=True)
    try:
        out = which(data)
    except DecodeError:
        return
    assert isinstance(out, BaseModel)  # anything accepted is a validated model


finite = st.floats(allow_nan=False, allow_infinity=False)
vec2 = st.tuples(finite, finite)
agent_id = st.integers(min_value=1, max_value=1_000_000)
count = st.integers(min_value=0, max_value=2**53)  # counters are bounded to 2**53 (exact in a float)
tag = st.text(st.characters(blacklist_categories=("Cs",)), max_size=32)
blob = st.binary(max_size=64)

events = st.one_of(
    st.builds(M.Start, t=finite, x=vec2),
    st.builds(M.Fix, t=finite, x=vec2),
    st.builds(M.Rx, t=finite, src=agent_id, data=blob),
    st.builds(M.Timer, t=finite, tag=tag),
    st.builds(M.Shutdown, reason=st.text(st.characters(blacklist_categories=("Cs",)), max_size=40)),
)
steps = st.builds(M.Step, step=count, agent=agent_id, events=st.lists(events, min_size=1, max_size=5))
opt_vec = st.none() | vec2
actions = st.one_of(
    st.builds(M.Tx, dst=st.none() | agent_id, data=blob),
    st.builds(M.Dive, u=vec2, until=finite),
    st.builds(M.SetTimer, at=finite, tag=tag, patience=st.integers(0, 2**16)),
    st.builds(M.CancelTimer, tag=tag),
    st.builds(M.Listen, waypoints=st.none() | st.booleans(), reports=st.none() | st.booleans(),
              report_srcs=st.none() | st.lists(agent_id, max_size=5)),
    st.builds(M.StopRecord, k=count, t=finite, x=vec2, waypoint=opt_vec, drift=opt_vec, u=opt_vec,
              u_requested=opt_vec, clipped=st.booleans(), lost=st.booleans(), rejoined=st.booleans(), alone=st.booleans()),
    st.builds(M.EstimateRecord, k=count, n=count, mu=vec2, sigma=st.tuples(vec2, vec2), gamma=st.none() | finite,
              replanned=st.booleans()),
    st.builds(M.Finish, status=st.sampled_from(["arrived", "lost", "stopped"])),
)
acks = st.builds(M.Ack, step=count, agent=agent_id, actions=st.lists(actions, max_size=5),
                 pid=st.none() | st.integers(min_value=0, max_value=2**31), rejected=st.integers(0, 10**6))
positive = st.floats(min_value=1e-9, max_value=1e9)
entries = st.builds(M.ReportEntry, origin=agent_id, round=st.integers(1, 10**6), w_bar=vec2, dt=positive)
frames = st.one_of(
    st.builds(M.WaypointFrame, src=agent_id, origin=agent_id, basis=agent_id, round=st.integers(1, 10**6),
              w=vec2, arrival=finite, final=st.booleans()),
    st.builds(M.ReportFrame, src=agent_id, entries=st.lists(entries, min_size=1, max_size=4)),
)
progresses = st.builds(M.Progress, t=finite, t_end=finite, stops=count, live=count, done=st.booleans(),
                       starting=st.booleans(), agents=count)


@PROPERTY
@given(pair=st.one_of(
    steps.map(lambda m: (decode_step, m)),
    acks.map(lambda m: (decode_ack, m)),
    frames.map(lambda m: (decode_frame, m)),
    progresses.map(lambda m: (decode_progress, m)),
))
def test_random_valid_messages_round_trip(pair: tuple[Callable[[bytes], Any], BaseModel]) -> None:
    decoder, message = pair
    data = encode(message)
    assert decoder(data) == message
    # a flipped or dropped last byte is either refused or still a valid model, never a crash
    for mutated in (data[:-1], data[:-1] + bytes([data[-1] ^ 0xFF])):
        try:
            assert isinstance(decoder(mutated), BaseModel)
        except DecodeError:
            pass


@given(frame=frames)
def test_peek_reads_the_kind_of_every_encoded_frame(frame: BaseModel) -> None:
    assert peek_frame_kind(encode(frame)) == frame.kind


@given(obj=st.dictionaries(st.sampled_from(["kind", "src", "x", "k"]) | st.text(max_size=6),
                           msgpack_values, max_size=10) | msgpack_values)
def test_peek_agrees_with_a_full_read_on_any_msgpack(obj: Any) -> None:
    data = msgpack.packb(obj, use_bin_type=True)
    assert peek_frame_kind(data) == _peek_unpacked(data)


@given(data=st.binary(max_size=64), head=st.sampled_from([b"", b"\x84\xa4kind", b"\x81\xa4kind\xa3"]))
def test_peek_agrees_with_a_full_read_on_random_bytes(data: bytes, head: bytes) -> None:
    """Never raises, and the fast path (a map starting with "kind") reads what the Unpacker reads."""
    assert peek_frame_kind(head + data) == _peek_unpacked(head + data)
