"""The world's view feed (world/view_feed.py): payloads cut at line ends, answered off Zenoh's worker."""

from __future__ import annotations

import json
import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auvfleet.world.view_feed import PIECE_BYTES, ViewFeed, parse_chunk, pieces


def _lines(n: int, width: int = 100) -> list[str]:
    return [json.dumps({"kind": "stop", "i": i, "pad": "x" * (width + i % 37)}) for i in range(n)]


def _rejoin(payloads: list[bytes]) -> tuple[int, list[str]]:
    first, lines = None, []
    for p in payloads:
        seq, got = parse_chunk(p)
        first = seq if first is None else first
        assert seq == first + len(lines), "a piece's index is the index of its first line"
        lines += got
    return first, lines


@pytest.mark.parametrize("n, width", [(1, 10), (3, 100), (2000, 100), (40, 5000)])
def test_pieces_hold_every_line_once_in_order_each_within_the_limit(n, width):
    lines = _lines(n, width)
    data = "".join(x + "\n" for x in lines).encode()
    got = list(pieces(17, data, max_bytes=4096))
    assert _rejoin(got) == (17, lines)
    for p in got:
        assert len(p) <= 4096 or p.count(b"\n") == 2, "over the limit only for one line alone"
    assert (len(got) == 1) == (len(data) + 8 <= 4096)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(min_value=1, max_value=300), max_size=60), st.integers(min_value=0, max_value=10**6),
       st.integers(min_value=20, max_value=600))
def test_pieces_property(widths, first, limit):
    lines = ["y" * w for w in widths]
    data = "".join(x + "\n" for x in lines).encode()
    got = list(pieces(first, data, max_bytes=limit))
    if not lines:
        assert got == []
        return
    seq, back = _rejoin(got)
    assert seq == first and back == lines
    for p in got:
        assert len(p) <= limit or p.count(b"\n") == 2


def _feed_world(tmp_path, n_lines: int):
    from auvfleet.protocol.transport import Bus
    from auvfleet.protocol.zenoh_config import free_loopback_port, loopback_endpoint, make_config

    endpoint = loopback_endpoint(free_loopback_port())
    path = tmp_path / "events.jsonl"
    lines = _lines(n_lines, 300)
    path.write_text("".join(x + "\n" for x in lines))
    return endpoint, path, lines, Bus(make_config(mode="router", listen=[endpoint]))


def test_the_journal_is_answered_in_pieces_from_any_index(tmp_path):
    import zenoh

    from auvfleet.protocol.zenoh_config import make_config

    endpoint, path, lines, world = _feed_world(tmp_path, 3000)  # ~1.1 MB
    with world as bus:
        feed = ViewFeed(bus, view_key="auv/t/world/view", journal_key="auv/t/world/journal", events_path=path)
        try:
            with zenoh.open(make_config(mode="client", connect=[endpoint])) as viewer:
                for start in (0, 1234, 2999, 3000, 5000):
                    replies = [r.ok.payload.to_bytes() for r in viewer.get(
                        f"auv/t/world/journal?from={start}", timeout=10, consolidation=zenoh.ConsolidationMode.NONE)
                               if r.ok is not None]
                    assert all(len(p) <= PIECE_BYTES for p in replies)
                    seq, got = _rejoin(replies)
                    assert seq == start and got == lines[start:], start
                    assert (len(replies) > 1) == (start < 2500)
        finally:
            feed.close()
        assert feed.answered == 5


def test_a_querier_that_does_not_read_never_freezes_the_router(tmp_path):
    """A viewer stuck in its reply callback while asking for 4 MB: the world's router still forwards to others.

    A guard of what world/view_feed.py is for (Zenoh's worker never waits on a viewer). The freeze
    seen in bench_view before it (4.5 s in a view put, the agents' leases expired) did not show with
    these processes alone, with the old answer on the worker either: this test does not reproduce it.
    """
    import zenoh

    from auvfleet.protocol.zenoh_config import make_config

    endpoint, path, lines, world = _feed_world(tmp_path, 12_000)  # ~4.4 MB: more than the socket buffers hold
    release = threading.Event()
    with world as bus:
        feed = ViewFeed(bus, view_key="auv/t/world/view", journal_key="auv/t/world/journal", events_path=path)
        stuck = zenoh.open(make_config(mode="client", connect=[endpoint]))
        other = zenoh.open(make_config(mode="client", connect=[endpoint]))
        pinger = zenoh.open(make_config(mode="client", connect=[endpoint]))
        try:
            heard: list[float] = []
            sub = other.declare_subscriber("auv/t/ping", lambda s: heard.append(time.monotonic()))
            pub = pinger.declare_publisher("auv/t/ping")
            time.sleep(0.3)
            stuck.get("auv/t/world/journal?from=0", lambda reply: release.wait(20), timeout=20)
            t0 = time.monotonic()
            while time.monotonic() - t0 < 3.0:
                pub.put(b"p")
                time.sleep(0.02)
            gaps = [b - a for a, b in zip([t0, *heard], heard)]
            assert len(heard) > 50, len(heard)
            assert max(gaps) < 1.0, f"the router forwarded nothing for {max(gaps):.1f} s"
            sub.undeclare()
            pub.undeclare()
        finally:
            release.set()
            feed.close()
            for s in (stuck, other, pinger):
                s.close()


def test_offered_lines_are_put_coalesced_at_most_every_tenth_of_a_second_in_order(tmp_path):
    """What the feed promises a subscriber, and no more (world/view_feed.py, auvfleet/view/source.py).

    The view is put with congestion control DROP (the world never waits for a watcher), so
    a piece may be lost on the way: under CPU load 2 of 24 pieces were, measured (the link's
    data queue holds two 64 KB batches, one 48 KB piece each, and a put waits at most 1 ms).
    What is promised: every piece that arrives is whole lines, the offered ones at the index
    it names, in order, at most every tenth of a second (coalesced); what is missing is
    answered by the journal queryable, so the viewer's catch-up ends with every line.
    """
    import zenoh

    from auvfleet.protocol.zenoh_config import make_config
    from auvfleet.view.source import JournalLines, _catch_up
    from auvfleet.world.view_feed import VIEW_EVERY_S

    endpoint, path, _, world = _feed_world(tmp_path, 1)
    lines = _lines(4000, 200)  # ~1 MB, offered a few lines at a time as the mission loop does
    got: list[bytes] = []
    with world as bus:
        feed = ViewFeed(bus, view_key="auv/t/world/view", journal_key="auv/t/world/journal", events_path=path)
        try:
            feed.offer(0, lines[0] + "\n")  # nobody watches: nothing is put
            time.sleep(0.3)
            assert feed.published == 0
            with zenoh.open(make_config(mode="client", connect=[endpoint])) as viewer:
                sub = viewer.declare_subscriber("auv/t/world/view", lambda s: got.append(s.payload.to_bytes()))
                deadline = time.monotonic() + 5
                while not feed.wanted and time.monotonic() < deadline:
                    time.sleep(0.01)
                path.write_text("")  # the journal as the world writes it: each line written, then offered
                t0 = time.monotonic()
                with path.open("a") as journal_file:
                    for i in range(0, len(lines), 5):
                        text = "".join(x + "\n" for x in lines[i:i + 5])
                        journal_file.write(text)
                        journal_file.flush()
                        feed.offer(i, text)
                        time.sleep(0.0005)
                offered_s = time.monotonic() - t0
                deadline = time.monotonic() + 5  # the last round put (or dropped), the feed still answering
                while feed.published_lines < len(lines) and time.monotonic() < deadline:
                    time.sleep(0.05)
                time.sleep(0.3)  # what was put has arrived (a piece still on the way is fetched again: harmless)
                arrived = list(got)
                journal = JournalLines(mode="live")
                for p in arrived:
                    journal.merge(*parse_chunk(p))
                caught_up = not _catch_up(type("B", (), {"session": viewer})(), "t", journal, parse_chunk)
                sub.undeclare()
        finally:
            feed.close()
    assert feed.published_lines == len(lines), "every line offered was put (none dropped before the put)"
    assert arrived, "nothing of the view arrived"
    ends = 0
    for p in arrived:  # in order, whole lines, each the offered line at the index the piece names
        assert len(p) <= PIECE_BYTES
        seq, part = parse_chunk(p)
        assert seq >= ends, f"piece at {seq} after lines up to {ends}: out of order or repeated"
        assert part == lines[seq:seq + len(part)], f"the piece at {seq} is not the offered lines {seq}..."
        ends = seq + len(part)
    # 800 offers made at most offered_s / 0.1 + 2 rounds of puts (each round: what was held, in pieces)
    rounds = offered_s / VIEW_EVERY_S + 2
    assert len(arrived) <= rounds + len(b"".join(arrived)) / (PIECE_BYTES - 200), (len(arrived), rounds)
    assert len(arrived) < 800 / 4
    # what the DROP lost on the way, the journal answers: the viewer ends with every line, in order
    assert caught_up, "the viewer's catch-up from the journal left a gap"
    assert journal.since(0, len(lines) + 1) == lines
