"""The cheaper paths of the hot loop give the very same bytes and numbers as the plain ones.

Each fast path (the codec's field-dict layout, the relay's per-geometry reach, ...) is
checked against the plain computation it replaces, on the known-good table, on random
inputs and on every message of whole missions: not one byte or bit may differ.
"""

from __future__ import annotations

from typing import Any

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from auvfleet.engine import run_inproc
from auvfleet.protocol import codec
from auvfleet.protocol import messages as M
from auvfleet.protocol.codec import encode
from auvfleet.protocol.scenario import load_scenario
from tests.test_codec import GOOD, acks, frames, progresses, steps

PROPERTY = settings(max_examples=200, deadline=None, derandomize=True)


def plain_encode(message: BaseModel) -> bytes:
    """The codec's reference layout: model_dump, None left out of waypoint frames."""
    dumped = message.model_dump(mode="python", exclude_none=isinstance(message, M.WaypointFrame))
    return msgpack.packb(dumped, use_bin_type=True)


# ------------------------------------------------------------------ codec.encode
@pytest.mark.parametrize("message", [m for _, m in GOOD], ids=lambda m: type(m).__name__)
def test_encode_lays_out_the_known_good_table_as_model_dump_does(message: BaseModel) -> None:
    assert codec._plain(message) is not None  # the fast layout is the one used
    assert encode(message) == plain_encode(message)


def test_encode_of_a_copied_frame_is_model_dumps() -> None:
    wp = next(m for _, m in GOOD if isinstance(m, M.WaypointFrame) and m.est_n is not None)
    for update in ({"src": 9}, {"src": 9, "basis": 9, "w": (1.5, -2.25)}, {"est_n": None, "est_mu": None, "est_sigma": None}):
        copy = wp.model_copy(update=update)
        assert encode(copy) == plain_encode(copy)


@PROPERTY
@given(message=st.one_of(steps, acks, frames, progresses))
def test_encode_of_random_messages_is_model_dumps(message: BaseModel) -> None:
    assert encode(message) == plain_encode(message)


def test_encode_falls_back_for_a_message_not_whole() -> None:
    # a model with a field missing from its dict is not laid out by hand: model_dump decides
    fix = M.Fix(t=1.0, x=(2.0, 3.0))
    odd = M.Fix.model_construct(t=1.0)  # no x
    assert codec._plain(odd) is None
    step = M.Step(step=1, agent=1, events=[fix])
    assert codec._plain(M.Step.model_construct(step=1, agent=1, events=[odd])) is None
    assert codec._plain(M.Step.model_construct(step=1, agent=1, events=[{"type": "fix"}])) is None
    assert encode(step) == plain_encode(step)


@pytest.mark.parametrize("dissemination", ["broadcast", "tree-bfs"])
def test_every_message_of_a_mission_is_encoded_as_model_dump_does(
    monkeypatch: pytest.MonkeyPatch, dissemination: str
) -> None:
    seen: dict[type, int] = {}

    def checked(message: BaseModel) -> bytes:
        data = real(message)
        assert data == plain_encode(message), message
        seen[type(message)] = seen.get(type(message), 0) + 1
        return data

    real = codec.encode
    for module in ("auvfleet.protocol.codec", "auvfleet.agents.core", "auvfleet.agents.dissemination", "auvfleet.agents.leading",
                   "auvfleet.agents.report_relay", "auvfleet.agents.succession", "auvfleet.world.core"):
        monkeypatch.setattr(f"{module}.encode", checked)
    sc = load_scenario("examples/example3.toml")
    run_inproc(sc, seed=2, dissemination=dissemination, strategy="h2")
    assert {M.Step, M.Ack, M.WaypointFrame, M.ReportFrame} <= set(seen)


# ------------------------------------------------------------------ reports: few rows checked row by row
def _check_says(data: bytes) -> bool:
    import numpy as np

    from auvfleet.protocol.reports import ReportsError, _check

    try:
        _check(np.frombuffer(data, dtype="<u8").reshape(-1, 4))
    except ReportsError:
        return False
    return True


_row = st.tuples(
    st.sampled_from([0, 1, 2, 999_999, 1_000_000, 1_000_001, 2**32 - 1]) | st.integers(0, 2**32 - 1),
    st.sampled_from([0, 1, 2, 2**32 - 1]) | st.integers(0, 2**32 - 1),
    st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 5e-324, -1.0, 1.0]) | st.floats(allow_nan=True, allow_infinity=True),
)


@PROPERTY
@given(rows=st.lists(_row, max_size=20))
def test_rows_checked_one_by_one_agree_with_the_array_check(rows: list[tuple]) -> None:
    import struct

    from auvfleet.protocol.reports import Reports, ReportsError, _rows_valid

    data = b"".join(struct.pack("<IIddd", *r) for r in rows)
    assert _rows_valid(data) == _check_says(data)
    try:
        table = Reports.from_bytes(data)
    except ReportsError:
        assert not _check_says(data)
    else:
        assert _check_says(data) and table.to_bytes() == data


# ------------------------------------------------------------------ estimation: eqs. 4.6, 4.7 in floats
_w = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e150, max_value=1e150) | st.sampled_from(
    [0.0, -0.0, 5e-324, 1e-300, 0.1, -1.0, 1.0 / 3.0])


@PROPERTY
@given(first=st.lists(st.tuples(_w, _w), max_size=6), rows=st.lists(st.tuples(_w, _w), max_size=30))
def test_folding_rows_in_floats_gives_the_bits_of_the_array_form(first: list, rows: list) -> None:
    import numpy as np

    from auvfleet.mission.estimation import RecursiveEstimate

    fast, slow = RecursiveEstimate(), RecursiveEstimate()
    for est in (fast, slow):  # from a state reached the old way, so mu and sigma are arbitrary arrays
        for w in first:
            est._fold(np.asarray(w, dtype=float))
    fast.fold_valid([list(r) for r in rows])
    for w in rows:
        slow._fold(np.asarray(w, dtype=float))
    assert fast.n == slow.n
    assert fast.mu.tobytes() == slow.mu.tobytes() and fast.mu.shape == (2,) and fast.mu.dtype == np.float64
    assert fast.sigma.tobytes() == slow.sigma.tobytes() and fast.sigma.shape == (2, 2)


# ------------------------------------------------------------------ relay: reach worked out once per geometry
def reference_transmit(relay: Any, *, t: float, src: int, dst: int | None, data: bytes, geometry: Any) -> list:
    """Relay.transmit as it was, every frame's reach worked out anew with arrays (the reference)."""
    import numpy as np

    from auvfleet.world.rng import keyed_rng

    c, g, n = relay.counters, geometry, len(data)
    c.frames_tx += 1
    c.bytes_tx += n
    idx = relay._tx_index.get(src, 0)
    relay._tx_index[src] = idx + 1
    s = g.index[src]
    if dst is None:
        cand = np.ones(len(g.ids), dtype=bool)
        cand[s] = False
    else:
        cand = np.zeros(len(g.ids), dtype=bool)
        cand[g.index[dst]] = True
    c.attempts += int(cand.sum())
    last = relay._last_tx.get(src)
    too_soon = relay.radio.min_interval > 0 and last is not None and t - last < relay.radio.min_interval
    if not too_soon:
        relay._last_tx[src] = t
    dead = cand & ~g.live
    c.dropped_dead += int(dead.sum())
    rest = cand & g.live
    if relay.radio.max_frame_bytes and n > relay.radio.max_frame_bytes:
        c.dropped_length += int(rest.sum())
        return []
    if too_soon:
        c.dropped_rate += int(rest.sum())
        return []
    if not g.surfaced[s]:
        c.dropped_submerged += int(rest.sum())
        return []
    submerged = rest & ~g.surfaced
    c.dropped_submerged += int(submerged.sum())
    rest &= g.surfaced
    if relay.radio.outages:
        out_now = relay._out(t, g)
        cut = rest & out_now if not out_now[s] else rest
        c.dropped_outage += int(cut.sum())
        rest &= ~cut
    d = g.positions - g.positions[s]
    near = np.hypot(d[:, 0], d[:, 1]) <= relay.radio.range
    c.dropped_range += int((rest & ~near).sum())
    rest &= near
    latency = relay.radio.latency + (8.0 * n / relay.radio.bitrate if relay.radio.bitrate > 0 else 0.0)
    out = []
    for j in g.ids[rest].tolist():
        if relay.radio.loss > 0 and keyed_rng(relay.seed, "loss", src, idx, j).random() < relay.radio.loss:
            c.dropped_loss += 1
            continue
        c.in_flight += 1
        out.append((j, t + latency))
    return out


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    m=st.integers(1, 9), seed=st.integers(0, 5), data=st.data(),
    radio=st.fixed_dictionaries({
        "range": st.sampled_from([5.0, 10.0, 1e9]), "loss": st.sampled_from([0.0, 0.3]),
        "latency": st.sampled_from([0.0, 0.01]), "bitrate": st.sampled_from([0.0, 9600.0]),
        "max_frame_bytes": st.sampled_from([0, 20]), "min_interval": st.sampled_from([0.0, 0.5]),
    }),
)
def test_relay_reach_per_geometry_agrees_with_the_array_reference(m: int, seed: int, data: Any, radio: dict) -> None:
    from auvfleet.protocol.scenario import Outage, Radio
    from auvfleet.world.relay import Geometry, Relay

    ids = list(range(1, m + 1))
    outage = st.tuples(st.sampled_from(ids), st.sampled_from([0.0, 1.0]), st.sampled_from([1.0, 3.0])).map(
        lambda o: Outage.model_validate({"agent": o[0], "from": o[1], "to": o[2]}))
    outages = data.draw(st.lists(outage, max_size=2))
    spec = Radio(**radio, outages=outages)
    fast, slow = Relay(spec, seed=seed), Relay(spec, seed=seed)
    coord = st.floats(-12.0, 12.0, allow_nan=False) | st.sampled_from([0.0, 6.0, 8.0, 10.0])
    t = 0.0
    for _ in range(data.draw(st.integers(1, 4))):  # a few geometries, several frames each
        positions = {i: data.draw(st.tuples(coord, coord)) for i in ids}
        surfaced = set(data.draw(st.lists(st.sampled_from(ids), max_size=m)))
        live = set(data.draw(st.lists(st.sampled_from(ids), max_size=m)))
        import numpy as np

        g = Geometry.build(ids, {i: np.asarray(p) for i, p in positions.items()}, surfaced, live)
        for _ in range(data.draw(st.integers(1, 6))):
            t += data.draw(st.sampled_from([0.0, 0.25, 1.0]))
            src = data.draw(st.sampled_from(ids))
            dst = data.draw(st.none() | st.sampled_from(ids))
            payload = b"x" * data.draw(st.sampled_from([1, 30]))
            got = fast.transmit(t=t, src=src, dst=dst, data=payload, geometry=g)
            assert got == reference_transmit(slow, t=t, src=src, dst=dst, data=payload, geometry=g)
            assert vars(fast.counters) == vars(slow.counters)


# ------------------------------------------------------------------ currents: omega = mean + L z per dive
@settings(max_examples=80, deadline=None, derandomize=True)
@given(
    mean=st.tuples(st.floats(-5, 5), st.floats(-5, 5)), a=st.floats(0, 4), d=st.floats(0, 4), rho=st.floats(-1, 1),
    seed=st.integers(0, 3), agent=st.integers(1, 4), dive=st.integers(1, 70),
)
def test_current_velocity_is_the_array_form_and_the_batch_engines(
    mean: tuple, a: float, d: float, rho: float, seed: int, agent: int, dive: int
) -> None:
    import numpy as np

    from auvfleet.protocol.scenario import Current
    from auvfleet.world.currents import _z, cholesky_2x2, current_velocity, velocities

    b = rho * (a * d) ** 0.5
    model = Current(model="normal-per-dive", mean=mean, cov=((a, b), (b, d)))
    z = _z(seed, agent, dive)
    l11, l21, l22 = cholesky_2x2(model.cov)
    array_form = np.asarray(model.mean, dtype=float) + np.array([l11 * z[0], l21 * z[0] + l22 * z[1]])
    got = current_velocity(model, seed=seed, agent_id=agent, dive=dive)
    assert got.tobytes() == array_form.tobytes() and got.dtype == np.float64
    assert got.tobytes() == velocities(model, z.reshape(1, 2))[0].tobytes()


# ------------------------------------------------------------------ control: a float 2-vector taken as it is
@pytest.mark.parametrize("bad", [(float("nan"), 0.0), [0.0, float("inf")], "array-inf", "array-nan"])
def test_control_laws_still_refuse_a_non_finite_vector(bad: Any) -> None:
    import numpy as np

    from auvfleet.agents.control import ControlError, saturate, velocity_to

    if bad == "array-inf":
        bad = np.array([1.0, -np.inf])
    elif bad == "array-nan":
        bad = np.array([np.nan, 1.0])
    with pytest.raises(ControlError, match="must be finite"):
        velocity_to(waypoint=bad, x=(0.0, 0.0), t_now=0.0, t_arrival=1.0)
    with pytest.raises(ControlError, match="must be finite"):
        saturate(bad, u_max=1.0)


def test_control_laws_take_any_2_vector_alike() -> None:
    import numpy as np

    from auvfleet.agents.control import velocity_to

    want = np.array([1.5, -2.0])
    for x in ((3.0, -4.0), [3, -4], np.array([[3.0, -4.0]]), np.array([3, -4]), np.array([3.0, -4.0])):
        got = velocity_to(waypoint=x, x=np.zeros(2), t_now=0.0, t_arrival=2.0)
        assert got.tobytes() == want.tobytes() and got.shape == (2,)


# ------------------------------------------------------------------ reports: the leader's receipt bitmaps
@PROPERTY
@given(ids=st.lists(st.integers(1, 1_000_000), unique=True, max_size=40).map(sorted),
       rounds=st.tuples(st.integers(1, 50), st.integers(0, 6)), data=st.data())
def test_receipt_bits_are_the_packed_bitmaps(ids: list[int], rounds: tuple[int, int], data: Any) -> None:
    import numpy as np

    from auvfleet.protocol.reports import receipt_bits, report_key

    span = range(rounds[0], rounds[0] + rounds[1])
    pairs = [(i, r) for i in ids for r in range(rounds[0] - 1, span.stop + 1)]
    have = {report_key(i, r) for i, r in data.draw(st.lists(st.sampled_from(pairs), max_size=60))} if pairs else set()
    want = [np.packbits(np.fromiter((report_key(i, r) in have for i in ids), dtype=bool, count=len(ids)),
                        bitorder="little").tobytes() for r in span]
    assert receipt_bits(tuple(ids), have, span) == want


# ------------------------------------------------------------------ messages built from models: not validated again
def _same_instance(a: BaseModel, b: BaseModel) -> None:
    assert type(a) is type(b) and a == b
    assert list(a.__dict__) == list(b.__dict__)  # the field order (what encode lays out)
    assert a.model_fields_set == b.model_fields_set
    assert (a.__pydantic_extra__, a.__pydantic_private__) == (b.__pydantic_extra__, b.__pydantic_private__)
    assert encode(a) == encode(b) == plain_encode(b)


@PROPERTY
@given(step=steps, ack=acks)
def test_step_of_and_ack_of_give_the_validated_instance(step: M.Step, ack: M.Ack) -> None:
    _same_instance(M.step_of(step=step.step, agent=step.agent, events=list(step.events)), step)
    built = M.ack_of(step=ack.step, agent=ack.agent, actions=list(ack.actions), pid=ack.pid, rejected=ack.rejected)
    _same_instance(built, ack)


@pytest.mark.parametrize("over", [{"events": []}, {"agent": 0}, {"step": -1}, {"step": 2**53 + 1}, {"agent": True},
                                  {"events": [M.Dive(u=(0.0, 0.0), until=1.0)]}])
def test_step_of_validates_what_is_not_plainly_valid(over: dict) -> None:
    from pydantic import ValidationError

    args = {"step": 1, "agent": 1, "events": [M.Fix(t=0.0, x=(0.0, 0.0))], **over}
    with pytest.raises(ValidationError):
        M.Step(**args)
    with pytest.raises(ValidationError):
        M.step_of(**args)


@pytest.mark.parametrize("over", [{"pid": -1}, {"rejected": -1}, {"agent": 1_000_001}, {"step": 1.0},
                                  {"actions": [M.Fix(t=0.0, x=(0.0, 0.0))]}, {"actions": [M.Finish(status="lost")] * 10_001}])
def test_ack_of_validates_what_is_not_plainly_valid(over: dict) -> None:
    from pydantic import ValidationError

    args = {"step": 1, "agent": 1, "actions": [], "pid": None, "rejected": 0, **over}
    with pytest.raises(ValidationError):
        M.Ack(**args)
    with pytest.raises(ValidationError):
        M.ack_of(**args)


def test_ack_of_takes_action_dicts_through_validation() -> None:
    ack = M.ack_of(step=1, agent=2, actions=[{"type": "finish", "status": "arrived"}], pid=7, rejected=0)
    assert ack.actions == [M.Finish(status="arrived")]


def test_tables_built_from_tables_stay_read_only() -> None:
    import numpy as np

    from auvfleet.protocol.reports import Reports

    a = Reports.one(origin=1, round=1, w_bar=np.array([0.5, -0.5]), dt=2.0)
    b = Reports.one(origin=2, round=1, w_bar=np.array([1.5, 0.0]), dt=2.0)
    for table in (a, a + b, (a + b + a).not_in(set()), (a + b).tail(1), (a + b).not_in({a.key_list()[0]})):
        assert table.words.dtype == np.uint64 and table.words.shape[1] == 4
        with pytest.raises(ValueError):
            table.words[0, 0] = 0
    assert (a + b).tail(1) == b and (a + b + a).not_in(set()) == a + b


# ------------------------------------------------------------------ the agent's 2-vectors in floats
@pytest.mark.parametrize(("scenario", "dissemination"), [("examples/example3.toml", "broadcast"),
                                                         ("examples/example4.toml", "tree-mst")])
def test_the_agents_fix_and_waypoint_arithmetic_is_the_array_forms(
    monkeypatch: pytest.MonkeyPatch, scenario: str, dissemination: str
) -> None:
    """Every fix's drift and report (eqs. 2.25, 4.3) and every follower's W^j (eqs. 3.14, 3.15), bit for bit."""
    import numpy as np

    from auvfleet.agents import core as agent_core
    from auvfleet.agents.modes import Mode

    on_fix, on_rx = agent_core.AgentCore._on_fix, agent_core.AgentCore._on_rx
    seen = {"fix": 0, "waypoint": 0}

    def checked_fix(self: Any, ev: Any) -> list:
        aimed, start, u, dt = self.aimed.copy(), self.dive_from.copy(), self.u_last.copy(), self.plan_arrival_dt
        out = on_fix(self, ev)
        x = np.asarray(ev.x, dtype=float)
        assert self.x.tobytes() == x.tobytes() and self.drift.tobytes() == (x - aimed).tobytes()
        w_bar = (x - (start + u * dt)) / dt
        assert self.my_reports.words[-1, 1:3].view(np.float64).tobytes() == w_bar.tobytes()
        seen["fix"] += 1
        return out

    def checked_rx(self: Any, ev: Any) -> list:
        listening = self.mode is Mode.LISTENING and not self.role.is_leader
        k = self.k
        out = on_rx(self, ev)
        if listening and self.k == k and self.plan is not None and self._last_waypoint is not None:
            frame = self._last_waypoint
            cfg = self.cfg
            want = np.asarray(frame.w) + np.asarray(cfg.offsets[cfg.agent_id]) - np.asarray(cfg.offsets[frame.basis])
            assert np.asarray(self.plan.waypoint).tobytes() == want.tobytes()
            seen["waypoint"] += 1
        return out

    for key, handler in list(agent_core.TRANSITIONS.items()):
        if handler is on_fix:
            monkeypatch.setitem(agent_core.TRANSITIONS, key, checked_fix)
        elif handler is on_rx:
            monkeypatch.setitem(agent_core.TRANSITIONS, key, checked_rx)
    base = load_scenario(scenario)
    # offsets off the binary grid (0.1, 1/3 of a metre), so that a change of rounding shows
    agents = [a.model_copy(update={"offset": (a.offset[0] + 0.1 * a.id, a.offset[1] - a.id / 3)})
              if a.offset is not None else a for a in base.agents]
    for scn in (base, base.model_copy(update={"agents": agents})):
        for seed in (1, 2):
            run_inproc(scn, seed=seed, dissemination=dissemination, strategy="h2")
    assert seen["fix"] > 50 and seen["waypoint"] > 20


def test_the_worlds_dive_end_is_the_array_form(monkeypatch: pytest.MonkeyPatch) -> None:
    """x1 = x + (u + w) duration (eq. 2.5) for every dive of missions with currents and clock lags, bit for bit."""
    import numpy as np

    from auvfleet.world import dives
    from auvfleet.world.clock import VehicleClock

    durations: list[float] = []
    real_duration, real_dive = VehicleClock.dive_duration, dives.Dives._dive
    checked = []

    def duration(self: Any, **kw: Any) -> float:
        durations.append(real_duration(self, **kw))
        return durations[-1]

    def dive(self: Any, v: Any, u: Any, until: float) -> None:
        durations.clear()
        before = v.dives
        real_dive(self, v, u, until)
        if v.dives > before:
            want_v = v.last_u_applied + v.last_w
            assert v.dive_v.tobytes() == want_v.tobytes()
            assert v.dive_x1.tobytes() == (v.dive_x0 + want_v * durations[-1]).tobytes()
            checked.append(v.id)

    monkeypatch.setattr(VehicleClock, "dive_duration", duration)
    monkeypatch.setattr(dives.Dives, "_dive", dive)
    base = load_scenario("examples/example3.toml")
    agents = [a.model_copy(update={"clock": a.clock.model_copy(update={"tau": 0.013 * a.id, "tau_std": 0.01})})
              for a in base.agents]
    run_inproc(base.model_copy(update={"agents": agents}), seed=3)
    assert len(checked) > 50
