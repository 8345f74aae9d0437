"""The Foxglove server's queue for each client holds a full-speed run's burst (auvfleet/live_foxglove.py BACKLOG).

The SDK's server keeps 1024 messages a client by default and drops the oldest beyond that;
a full-speed run of example 3 makes 1,376 in about 0.2 s, faster than a client reads them.
"""

from __future__ import annotations

import json

import pytest

from auvfleet import live_foxglove


@pytest.mark.parametrize("backlog", [None, live_foxglove.BACKLOG])
def test_the_sdks_queue_for_a_client_holds_a_burst_only_with_the_servers_backlog(backlog):
    """Why the server sets ``message_backlog_size``: 7,000 messages of 2 KB logged at once, the client reading
    nothing meanwhile (more than the sockets buffer), reach it whole with :data:`BACKLOG`; with the SDK's default
    (1024) the oldest are dropped."""
    import asyncio

    import foxglove
    import websockets

    from auvfleet.foxglove_compat import Relay

    ctx = foxglove.Context()
    server = foxglove.start_server(name="t", host="127.0.0.1", port=0, context=ctx, message_backlog_size=backlog)
    relay = Relay(host="127.0.0.1", port=0, upstream=server.port).start()
    channel = foxglove.Channel("/t", schema=foxglove.Schema(name="s", encoding="jsonschema", data=b"{}"),
                               message_encoding="json", context=ctx)
    n = 7000

    async def client() -> int:
        async with websockets.connect(f"ws://127.0.0.1:{relay.port}", subprotocols=["foxglove.sdk.v1"],
                                      max_size=None, open_timeout=10) as ws:
            while True:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
                if msg["op"] == "advertise":
                    break
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": msg["channels"][0]["id"]}]}))
            for _ in range(300):  # a probe until one arrives: the subscription is taken
                channel.log(b"probe")
                try:
                    if isinstance(await asyncio.wait_for(ws.recv(), 0.1), bytes):
                        break
                except asyncio.TimeoutError:
                    pass
            while True:  # (the other probes on their way)
                try:
                    await asyncio.wait_for(ws.recv(), 0.5)
                except asyncio.TimeoutError:
                    break
            for i in range(n):  # (on this loop: the client reads nothing meanwhile)
                channel.log(b"x" * 2048)
            got = 0
            while got < n:
                try:
                    raw = await asyncio.wait_for(ws.recv(), 5)
                except asyncio.TimeoutError:
                    break
                got += isinstance(raw, bytes)
            return got

    try:
        got = asyncio.run(client())
    finally:
        relay.stop()
        server.stop()
    if backlog is None:
        assert got < n
    else:
        assert got == n
