"""The world core's timers within one instant: patience order and cancellation.

Drives :class:`world.core.WorldCore` directly with hand-written acks, so what the
world hands each agent is observed batch by batch.
"""

from __future__ import annotations

from pathlib import Path

from protocol.codec import decode_step, encode
from protocol.messages import Ack, CancelTimer, SetTimer, Tx
from protocol.scenario import load_scenario
from world.core import Outgoing, WorldCore

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def started() -> tuple[WorldCore, list[Outgoing], dict[int, float]]:
    w = WorldCore(load_scenario(EXAMPLES / "example3.toml"))
    out = w.start()
    return w, out, {i: decode_step(data).events[0].t for i, data in out}


def answer(w: WorldCore, out: list[Outgoing], actions: dict[int, list]) -> None:
    for i, data in out:
        w.on_ack(i, encode(Ack(step=decode_step(data).step, agent=i, actions=actions.get(i, []))))


def events(out: list[Outgoing]) -> dict[int, list[tuple[str, object]]]:
    """agent -> [(event type, timer tag or frame source)] of one batch."""
    return {
        i: [(e.type, getattr(e, "tag", getattr(e, "src", None))) for e in decode_step(data).events]
        for i, data in out
    }


def test_end_of_instant_timers_fire_in_patience_order_each_after_the_radio_before_it() -> None:
    w, out, t = started()
    answer(w, out, {
        2: [SetTimer(at=t[2], tag="slow", patience=2)],
        3: [SetTimer(at=t[3], tag="quick", patience=0)],
        4: [SetTimer(at=t[4], tag="middle", patience=1)],
    })
    out = w.advance()
    assert events(out) == {3: [("timer", "quick")]}
    answer(w, out, {3: [Tx(dst=None, data=b"hello")]})
    # agent 3's frame reaches everyone in range before the next timer group fires
    out = w.advance()
    heard = events(out)
    assert heard and all(evs == [("rx", 3)] for evs in heard.values())
    answer(w, out, {})
    out = w.advance()
    assert events(out) == {4: [("timer", "middle")]}
    answer(w, out, {})
    out = w.advance()
    assert events(out) == {2: [("timer", "slow")]}
    assert all(v.t_surfaced == w.t for v in w.vehicles.values())  # all at the one instant t0


def test_a_cancelled_timer_does_not_fire_and_one_set_after_the_cancel_does() -> None:
    w, out, t = started()
    answer(w, out, {2: [
        SetTimer(at=t[2] + 0.5, tag="tick"), SetTimer(at=t[2] + 1.0, tag="flush"), SetTimer(at=t[2] + 1.0, tag="window"),
    ]})
    out = w.advance()
    assert events(out) == {2: [("timer", "tick")]}
    answer(w, out, {2: [CancelTimer(tag="flush"), SetTimer(at=t[2] + 1.0, tag="flush")]})
    out = w.advance()
    assert events(out) == {2: [("timer", "window"), ("timer", "flush")]}


def test_without_the_cancel_both_timers_fire() -> None:
    w, out, t = started()
    answer(w, out, {2: [SetTimer(at=t[2] + 1.0, tag="flush"), SetTimer(at=t[2] + 1.0, tag="flush")]})
    out = w.advance()
    assert events(out) == {2: [("timer", "flush"), ("timer", "flush")]}
