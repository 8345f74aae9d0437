"""The Foxglove WebSocket protocol under its old name too: ``foxglove.websocket.v1`` clients of the SDK's server.

The Foxglove SDK's server (foxglove-sdk 0.30) negotiates the subprotocols
``foxglove.sdk.v1`` and ``foxglove.sdk.v1.1`` only, and answers a client that offers
neither with HTTP 400; the name is fixed in the SDK (its websocket handshake), with no
option to add another. ``foxglove.sdk.v1`` is the protocol that was called
``foxglove.websocket.v1`` (the ws-protocol specification), renamed: the same messages
and framing, channel schemas inline (v1.1 moved them to a table). Clients written
before the rename (Foxglove Studio and Lichtblick releases of that time,
@foxglove/ws-protocol's client, foxglove_bridge-era tools) offer only the old name.

:class:`Relay` is a TCP relay in front of the SDK's server that renames, and does
nothing else: in the opening handshake, a ``Sec-WebSocket-Protocol`` request header
that offers ``foxglove.websocket.v1`` and none of the SDK's names is sent on as
``foxglove.sdk.v1``, and the SDK's answer ``foxglove.sdk.v1`` is sent back as
``foxglove.websocket.v1``; every other byte, both ways, is copied as it is (the
WebSocket frames are the SDK's own). A client offering an SDK name is passed through
unchanged. See docs/foxglove.md.
"""

from __future__ import annotations

import asyncio
import logging
import re
import threading
from typing import Any

__all__ = ["LEGACY", "SDK_V1", "Relay"]

log = logging.getLogger("auvfleet.foxglove")

LEGACY = "foxglove.websocket.v1"
SDK_V1 = "foxglove.sdk.v1"
#: an opening handshake longer than this is refused (a browser's is under 2 KB)
HEAD_MAX = 16 * 1024
_PROTOCOL = re.compile(rb"^sec-websocket-protocol:[ \t]*(.*?)[ \t]*\r$", re.IGNORECASE | re.MULTILINE)


def rename_request(head: bytes) -> tuple[bytes, bool]:
    """The client's handshake as the SDK accepts it, and whether it was renamed (offers only the old name)."""
    offered = [p.strip() for m in _PROTOCOL.finditer(head) for p in m.group(1).decode("latin-1").split(",")]
    if LEGACY not in offered or any(p.startswith("foxglove.sdk.") for p in offered):
        return head, False
    return _PROTOCOL.sub(f"Sec-WebSocket-Protocol: {SDK_V1}\r".encode(), head), True


def rename_response(head: bytes) -> bytes:
    """The SDK's handshake answer with its subprotocol named as the client asked (``foxglove.websocket.v1``)."""
    return _PROTOCOL.sub(lambda m: f"Sec-WebSocket-Protocol: {LEGACY}\r".encode() if m.group(1) == SDK_V1.encode()
                         else m.group(0), head)


async def _head(reader: asyncio.StreamReader) -> bytes:
    try:
        return await reader.readuntil(b"\r\n\r\n")
    except asyncio.LimitOverrunError:
        raise ValueError(f"handshake longer than {HEAD_MAX} bytes") from None


async def _pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    try:
        while data := await reader.read(65536):
            writer.write(data)
            await writer.drain()
    except (ConnectionError, asyncio.CancelledError):
        pass
    finally:
        try:
            writer.close()
        except RuntimeError:  # (the loop is closing)
            pass


class Relay:
    """Serves ``host:port``, relaying each connection to the SDK's server at 127.0.0.1:``upstream`` (a thread's loop)."""

    def __init__(self, *, host: str, port: int, upstream: int) -> None:
        self.host, self.upstream = host, upstream
        self.port = port
        self.renamed = 0  # connections that asked for the old name
        self._loop = asyncio.new_event_loop()
        self._server: Any = None
        self._thread: threading.Thread | None = None

    def start(self) -> "Relay":
        """Bind (OSError if the port is taken) and serve in a daemon thread; ``port`` is then the bound one."""
        self._server = self._loop.run_until_complete(
            asyncio.start_server(self._client, self.host, self.port, limit=HEAD_MAX))
        self.port = self._server.sockets[0].getsockname()[1]
        def run() -> None:
            from .threads import os_name

            os_name("fox-relay")
            self._loop.run_forever()

        self._thread = threading.Thread(target=run, name="auvfleet-foxglove-relay", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        if self._thread is None:
            return

        async def close() -> None:
            self._server.close()
            for task in [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]:
                task.cancel()

        asyncio.run_coroutine_threadsafe(close(), self._loop).result(timeout=5)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=5)
        self._thread = None

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        up_writer = None
        try:
            head, renamed = rename_request(await _head(reader))
            up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.upstream, limit=HEAD_MAX)
            up_writer.write(head)
            await up_writer.drain()
            answer = await _head(up_reader)
            if renamed:
                self.renamed += 1
                answer = rename_response(answer)
            writer.write(answer)
            await writer.drain()
            await asyncio.gather(_pipe(reader, up_writer), _pipe(up_reader, writer))
        except (ValueError, ConnectionError, asyncio.IncompleteReadError) as exc:
            log.info("foxglove relay: a connection ended in its handshake: %s", exc)
        finally:
            for w in (writer, up_writer):
                if w is not None:
                    try:
                        w.close()
                    except RuntimeError:
                        pass
