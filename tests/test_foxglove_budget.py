"""The live Foxglove server's CPU budget, as a client sees it (auvfleet/live_foxglove.py, auvfleet/cpu_budget.py).

A live journal fed by the test as a running fleet's would be (example 3's lines, a
chunk every 0.1 s, the end entry last), served by ``serve_foxglove`` to a WebSocket
client subscribed to every channel. With a budget the client is behind while lines keep
coming and gets every message once the end entry is in, and the server says how long it
held back; without one it keeps level with the lines as they come.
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


def _messages_of(lines: list[str]) -> int:
    """What the server logs for ``lines`` (the header's own advertising aside): its Publisher, in process."""
    import foxglove

    from auvfleet.live_foxglove import Publisher
    from auvfleet.view.source import parse_line

    pub = Publisher(foxglove.Context())
    for line in lines:
        pub.feed(parse_line(line), line.encode())
    return pub.published


@pytest.mark.parametrize("share", [0.001, 0.0])
def test_a_budgeted_server_falls_behind_a_running_fleet_and_catches_up_at_its_end(share: float) -> None:
    from auvfleet.live_foxglove import serve_foxglove

    lines = _lines()
    assert '"kind":"end"' in lines[-1].replace(" ", "")
    total = _messages_of(lines)
    journal = JournalLines(mode="live")
    said: list[str] = []
    stop = threading.Event()
    server = threading.Thread(target=lambda: serve_foxglove(journal, port=0, say=said.append, stop=stop,
                                                            cpu_share=share), daemon=True)
    got: list = []
    channels: dict = {}
    done = threading.Event()
    client = None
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
        seen = -1
        while seen != len(got):  # (the header's latched messages, sent again on each subscription)
            seen = len(got)
            time.sleep(0.3)
        total += seen - _messages_of(lines[:1])
        # the fleet runs: the rest but its end, a chunk every 0.1 s (lines keep coming: it counts as running)
        fed = 1
        body = lines[1:-1]
        chunks = [body[i:i + 30] for i in range(0, len(body), 30)]
        for chunk in chunks:
            journal.merge(fed, chunk)
            fed += len(chunk)
            time.sleep(0.1)
        before_end, level = len(got), _messages_of(lines[:fed]) + seen - _messages_of(lines[:1])
        journal.merge(fed, lines[-1:])  # the end entry
        while len(got) < total and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(got) == total, (len(got), total)
        if share:
            assert before_end < 0.8 * level, (before_end, level)  # held back while the lines came
            deadline = time.monotonic() + 10
            while not any("caught up" in s for s in said) and time.monotonic() < deadline:
                time.sleep(0.05)
            caught = [s for s in said if "caught up" in s]
            assert len(caught) == 1 and f"caught up ({len(lines):,} lines) after holding" in caught[0], said
            assert float(caught[0].split("after holding ")[1].split(" s")[0]) > 0.5
        else:
            assert before_end >= level - 60, (before_end, level)  # level with the lines, but the last chunk's
            assert not any("caught up" in s for s in said), said
    finally:
        done.set()
        if client is not None:
            client.join(timeout=10)
        stop.set()
        server.join(timeout=10)
    assert not server.is_alive()
