"""The relay in front of the Foxglove SDK's server (auvfleet/foxglove_compat.py): a client offering only
``foxglove.websocket.v1`` is served the SDK's protocol under that name; SDK names pass through unchanged."""

from __future__ import annotations

import asyncio
import json
import struct

import pytest
import websockets

from auvfleet.foxglove_compat import Relay, rename_request, rename_response


@pytest.fixture
def sdk_server():
    import foxglove

    ctx = foxglove.Context()
    server = foxglove.start_server(name="t", host="127.0.0.1", port=0, context=ctx)
    channel = foxglove.Channel("/t", schema=foxglove.Schema(name="s", encoding="jsonschema", data=b"{}"),
                               message_encoding="json", context=ctx)
    try:
        yield server, channel
    finally:
        server.stop()


async def _session(url: str, offer: list[str], channel) -> tuple[str | None, list[str], bytes]:
    """Connect, subscribe to the channel advertised, get one message logged on it: (subprotocol, ops, payload)."""
    async with websockets.connect(url, subprotocols=offer, open_timeout=5) as ws:
        ops = []
        while True:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
            ops.append(msg["op"])
            if msg["op"] == "advertise":
                ch = msg["channels"][0]
                assert ch["topic"] == "/t"  # (v1 and the old name: its schema inline; v1.1: by a table's id)
                assert ch.get("schemaName") == "s" or ws.subprotocol == "foxglove.sdk.v1.1", ch
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": ch["id"]}]}))
                break
        for _ in range(100):  # (until the SDK has the subscription: then a message logged reaches us)
            channel.log(b'{"a": 1}', log_time=123)
            try:
                raw = await asyncio.wait_for(ws.recv(), 0.1)
            except asyncio.TimeoutError:
                continue
            if isinstance(raw, bytes) and raw[0] == 0x01:
                sub, log_time = struct.unpack_from("<IQ", raw, 1)
                assert (sub, log_time) == (7, 123)
                return ws.subprotocol, ops, raw[13:]
        raise AssertionError("no message")


def test_the_old_name_is_served_through_the_relay_and_refused_without_it(sdk_server):
    server, channel = sdk_server
    direct = f"ws://127.0.0.1:{server.port}"
    with pytest.raises(websockets.InvalidStatus, match="400"):  # (the SDK alone: why the relay is there)
        asyncio.run(_session(direct, ["foxglove.websocket.v1"], channel))
    relay = Relay(host="127.0.0.1", port=0, upstream=server.port).start()
    try:
        url = f"ws://127.0.0.1:{relay.port}"
        assert asyncio.run(_session(url, ["foxglove.websocket.v1"], channel)) == \
            ("foxglove.websocket.v1", ["serverInfo", "advertise"], b'{"a": 1}')
        assert relay.renamed == 1
        for offer, chosen in ((["foxglove.sdk.v1"], "foxglove.sdk.v1"), (["foxglove.sdk.v1.1"], "foxglove.sdk.v1.1"),
                              (["foxglove.websocket.v1", "foxglove.sdk.v1"], "foxglove.sdk.v1")):
            got = asyncio.run(_session(url, offer, channel))
            assert got[0] == chosen and got[2] == b'{"a": 1}', offer
        assert relay.renamed == 1  # (an SDK name passes unchanged)
        with pytest.raises(websockets.InvalidStatus, match="400"):  # (any other name: the SDK's own refusal)
            asyncio.run(_session(url, ["something.else"], channel))
    finally:
        relay.stop()


def test_the_handshake_is_renamed_and_nothing_else():
    head = (b"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nsec-websocket-protocol:  foxglove.websocket.v1 \r\n"
            b"Sec-WebSocket-Key: k\r\n\r\n")
    out, renamed = rename_request(head)
    assert renamed and out == head.replace(b"sec-websocket-protocol:  foxglove.websocket.v1 ",
                                           b"Sec-WebSocket-Protocol: foxglove.sdk.v1")
    both = head.replace(b"foxglove.websocket.v1", b"foxglove.websocket.v1, foxglove.sdk.v1.1")
    assert rename_request(both) == (both, False)
    answer = b"HTTP/1.1 101 Switching Protocols\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\nSec-WebSocket-Accept: a\r\n\r\n"
    assert rename_response(answer) == answer.replace(b"foxglove.sdk.v1", b"foxglove.websocket.v1")
    v11 = answer.replace(b"foxglove.sdk.v1", b"foxglove.sdk.v1.1")
    assert rename_response(v11) == v11
