"""The live Foxglove server's CPU budget, as a client sees it (auvfleet/live_foxglove.py, auvfleet/cpu_budget.py).

A live journal fed by the test as a running fleet's would be (example 3's lines, a
chunk every 0.1 s, the end entry last), served by ``serve_foxglove`` to a WebSocket
client subscribed to every channel. With a budget the client is behind while lines keep
coming and gets every message once the end entry is in, and the server says how long it
held back; a client that comes meanwhile gets the latched state the server is at; without
a budget the server keeps level with the lines as they come.
"""

from __future__ import annotations

import asyncio
import threading
import time

import pytest

from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import load_scenario
from auvfleet.view.source import JournalLines
from auvfleet.world.events import encode_lines

from .conftest import EXAMPLES
from .test_foxglove_live import _client


def _lines() -> list[str]:
    journal: list = []
    run_inproc(load_scenario(EXAMPLES / "example3.toml"), journal=journal)
    return encode_lines(journal).decode().splitlines()


def _messages_of(lines: list[str]) -> list[set]:
    """What the server logs for each line, as made by its :class:`~auvfleet.export.Messages`: (topic, log time, bytes)."""
    from auvfleet.export import Messages
    from auvfleet.view.source import parse_line

    messages, out = Messages(), []
    for line in lines:
        own, outs = messages.feed_parts(parse_line(line), line.encode())
        out.append({(m.topic, m.log_time, m.data) for m in [own, *outs]})
    return out


def _union(sets: list[set]) -> set:
    return set().union(*sets)


@pytest.mark.parametrize("share", [0.001, 0.0])
def test_a_budgeted_server_falls_behind_a_running_fleet_and_catches_up_at_its_end(share: float) -> None:
    from auvfleet.live_foxglove import serve_foxglove

    lines = _lines()
    assert '"kind":"end"' in lines[-1].replace(" ", "")
    per_line = _messages_of(lines)
    journal = JournalLines(mode="live")
    said: list[str] = []
    stop = threading.Event()
    server = threading.Thread(target=lambda: serve_foxglove(journal, port=0, say=said.append, stop=stop,
                                                            cpu_share=share), daemon=True)
    got: list = []
    channels: dict = {}
    done = threading.Event()
    client = late = None
    late_got: list = []
    late_channels: dict = {}
    try:
        journal.merge(0, lines[:1])  # the header: every channel advertised
        server.start()
        deadline = time.monotonic() + 30
        while not said and time.monotonic() < deadline:
            time.sleep(0.02)
        url = said[0].removeprefix("foxglove: ")
        client = threading.Thread(target=lambda: asyncio.run(_client(url, got, channels, done, time.monotonic() + 60)))
        client.start()
        while not got and time.monotonic() < deadline:  # subscribed: the header came
            time.sleep(0.02)
        assert got, "the client never got the header"

        def received(of: list) -> set:  # (a latched message may come again, on another client's subscription)
            return {(channels_of[id(of)][cid]["topic"], lt, data) for cid, lt, data in of} - _union(per_line[:1])

        channels_of = {id(got): channels, id(late_got): late_channels}
        # the fleet runs: the rest but its end, a chunk every 0.1 s (lines keep coming: it counts as running)
        fed = 1
        body = lines[1:-1]
        chunks = [body[i:i + 30] for i in range(0, len(body), 30)]
        behind = []  # after each chunk and 0.1 s: messages of the lines so far not yet at the client
        for i, chunk in enumerate(chunks):
            journal.merge(fed, chunk)
            fed += len(chunk)
            time.sleep(0.1)
            behind.append(len(_union(per_line[1:fed]) - _union(per_line[:1]) - received(got)))
            if i == 3:  # a client that comes while the fleet runs (and the server, with a budget, is behind it)
                late = threading.Thread(target=lambda: asyncio.run(
                    _client(url, late_got, late_channels, done, time.monotonic() + 60, offer="foxglove.sdk.v1")))
                late.start()
        before_end, level = received(got), _union(per_line[1:fed]) - _union(per_line[:1])
        # it has the state the server is at (the latched header) before the fleet's end
        assert any(late_channels[c]["topic"] == "/world/header" for c, _, _ in late_got), len(late_got)
        journal.merge(fed, lines[-1:])  # the end entry
        want = _union(per_line[1:]) - _union(per_line[:1])
        while received(got) != want and time.monotonic() < deadline:
            time.sleep(0.05)
        assert received(got) == want, (len(received(got)), len(want))  # every message, once the end is in
        assert before_end <= level
        if share:
            assert len(before_end) < 0.8 * len(level), (len(before_end), len(level))  # held back while lines came
            assert min(behind[4:]) > 0, behind  # (and never level with them)
            deadline = time.monotonic() + 10
            while not any("caught up" in s for s in said) and time.monotonic() < deadline:
                time.sleep(0.05)
            caught = [s for s in said if "caught up" in s]
            assert len(caught) == 1 and f"caught up ({len(lines):,} lines) after holding" in caught[0], said
            assert float(caught[0].split("after holding ")[1].split(" s")[0]) > 0.5
        else:
            assert min(behind) == 0, behind  # level with the lines as they came (at least once: a loaded host)
            assert sorted(behind)[len(behind) // 2] < 70, behind  # (and mostly within a chunk of them)
            assert not any("caught up" in s for s in said), said
    finally:
        done.set()
        for c in (client, late):
            if c is not None:
                c.join(timeout=10)
        stop.set()
        server.join(timeout=10)
    assert not server.is_alive()
