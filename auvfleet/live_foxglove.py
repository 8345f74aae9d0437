"""``auvfleet foxglove ENDPOINT`` (and ``auvfleet run --foxglove``): a running fleet, live in Foxglove.

A Foxglove WebSocket server (the Foxglove SDK's own server, subprotocols
``foxglove.sdk.v1`` and ``v1.1``, and the same protocol under its old name
``foxglove.websocket.v1`` through :class:`auvfleet.foxglove_compat.Relay`; 127.0.0.1
unless told otherwise) on the same channels, schemas and bytes as the
MCAP file (auvfleet/export.py :class:`~auvfleet.export.Messages`), fed from the world's
journal exactly as the browser viewer is (:func:`auvfleet.view.source.run_live`: the
fleet's view key, and the journal queryable for what came before or was dropped): the
world never waits for it, it only reads what the world puts anyway.

While the fleet runs, the server spends at most a share of one CPU
(:class:`auvfleet.cpu_budget.CpuBudget`, ``cpu_share``): a fleet at full speed it falls
behind and catches up with at the run's end; a paced one it follows as it goes (while the
journal needs less than that share).

A client that subscribes late is sent, on that channel, the last message of each kind
that still holds (the vehicle's pose, scene parts, fix; the header; the target), like a
latched topic: the 3D panel then shows the fleet as it is, not only what moves next.
"""

from __future__ import annotations

import logging
import queue
import signal
import threading
from typing import Any, Callable

from .cpu_budget import DEFAULT_SHARE, CpuBudget, Pace
from .export import Message, Messages
from .scene import FOXGLOVE_SCHEMAS
from .threads import os_name
from .view.source import JournalLines, parse_line

__all__ = ["DEFAULT_PORT", "Publisher", "serve_foxglove"]

log = logging.getLogger("auvfleet.foxglove")

#: the port Foxglove's app connects to by default (ws://localhost:8765)
DEFAULT_PORT = 8765

#: while held behind the fleet, the server looks again at least this often (its end entry may have come)
POLL_S = 0.05
#: with nothing to do, the server sleeps on the journal (woken by new lines or a subscription) and looks at its
#: stop event at least this often
IDLE_S = 0.25
#: messages the SDK's server keeps for each client before it drops the oldest (its default, 1024, is less than
#: example 3's 1,376: a burst of a full-speed run goes out faster than a client takes it, and a client of the
#: default queue got 1,249-1,322 of 1,380 in 3 runs of 40; tests/test_foxglove_backlog.py)
BACKLOG = 1 << 16
#: journal lines fed between two looks at the CPU budget (about half a millisecond of the server's work)
BUDGET_LINES = 16
#: the fleet counts as running while its journal has no end entry and grew this recently (s)
QUIET_S = 0.5


class Publisher:
    """Journal entries -> messages logged on the SDK's channels of ``context`` (one channel per topic)."""

    def __init__(self, context: Any, *, to_latlon: Any = None, start: int | None = None) -> None:
        self.context = context
        self.messages = Messages(to_latlon=to_latlon, start=start)
        self.channels: dict[str, Any] = {}
        self.latched: dict[str, dict[str, Any]] = {}  # topic -> latch -> its last message (a Message or a scene's Out)
        self.published = 0
        self._resend: queue.SimpleQueue[str] = queue.SimpleQueue()
        self.wake: Callable[[], None] = lambda: None  # (called on a subscription: the server's loop has work)

    def feed(self, entry: dict[str, Any], line: bytes | None = None) -> None:
        """Log every message of one journal entry (the header: every channel of the run advertised first).

        ``line``: the journal's line of it (:meth:`auvfleet.export.Messages.feed`)."""
        own, outs = self.messages.feed_parts(entry, line)
        if entry.get("kind") == "header":
            for topic, schema, schema_encoding, schema_data, encoding in self.messages.channels():
                self._channel(topic, schema, schema_encoding, schema_data, encoding)
        self._log(own)
        if own.latch is not None:
            self.latched.setdefault(own.topic, {})[own.latch] = own
        channels, latched = self.channels, self.latched
        for o in outs:  # (a scene's message: its channel advertised with the header's; :meth:`_log` inlined)
            ch = channels.get(o.topic)
            if ch is None:
                self._log(o)
            else:
                ch.log(o.data, log_time=o.log_time)
                self.published += 1
            if o.latch is not None:
                got = latched.get(o.topic)
                if got is None:
                    got = latched[o.topic] = {}
                got[o.latch] = o

    def subscribed(self, topic: str) -> None:
        """A client subscribed to ``topic`` (from the server's thread): its latched messages go again, soon."""
        self._resend.put(topic)
        self.wake()

    def resend(self) -> None:
        """Log again the latched messages of the topics subscribed since (in time order)."""
        while True:
            try:
                topic = self._resend.get_nowait()
            except queue.Empty:
                return
            for m in sorted(self.latched.get(topic, {}).values(), key=lambda m: m.log_time):
                self._log(m)

    def _channel(self, topic: str, schema: str, schema_encoding: str, schema_data: bytes, encoding: str) -> Any:
        ch = self.channels.get(topic)
        if ch is None:
            from foxglove import Channel, Schema

            ch = self.channels[topic] = Channel(topic, schema=Schema(name=schema, encoding=schema_encoding,
                                                                     data=schema_data),
                                                message_encoding=encoding, context=self.context)
        return ch

    def _log(self, m: Any) -> None:
        """Log one message (a :class:`~auvfleet.export.Message` or a scene's ``Out``) on its channel."""
        ch = self.channels.get(m.topic)
        if ch is None:
            if isinstance(m, Message):
                ch = self._channel(m.topic, m.schema, m.schema_encoding, m.schema_data, m.encoding)
            else:
                fs = FOXGLOVE_SCHEMAS[m.schema]
                ch = self._channel(m.topic, fs.name, fs.encoding, fs.data, fs.encoding)
        ch.log(m.data, log_time=m.log_time)
        self.published += 1


def _ends(last: list[str]) -> bool:
    """Whether ``last`` (the journal's last line, or nothing) is the run's end entry."""
    try:
        return bool(last) and parse_line(last[0]).get("kind") == "end"
    except (ValueError, AttributeError):
        return False


def _listener(publisher: Publisher) -> Any:
    """The SDK's server listener: a subscription asks for the channel's latched messages.

    A subclass of the SDK's ``ServerListener``, whose other methods do nothing: the SDK
    calls each of them (an unsubscription, a client's leaving), and says "Callback failed"
    for one a listener lacks.
    """
    from foxglove.websocket import ServerListener

    class Listener(ServerListener):
        def on_subscribe(self, client: Any, channel: Any) -> None:  # noqa: ARG002 - the SDK's protocol
            publisher.subscribed(channel.topic)

    return Listener()


def serve_foxglove(
    journal: JournalLines, *, host: str = "127.0.0.1", port: int = DEFAULT_PORT, say: Callable[[str], None] = print,
    live: dict[str, Any] | None = None, stop: threading.Event | None = None, to_latlon: Any = None,
    cpu_share: float = DEFAULT_SHARE,
) -> Publisher:
    """Serve ``journal`` to Foxglove until ``stop`` or SIGINT/SIGTERM; says the server's address.

    ``live``: :func:`auvfleet.view.source.run_live`'s arguments (a running fleet); None:
    ``journal`` as it is (a run already read, or lines the caller adds). ``cpu_share``: of
    one CPU, the most this process spends on average while the fleet of a live ``journal``
    runs (0: no limit). OSError if the port cannot be bound.
    """
    if not 0.0 <= cpu_share <= 1.0:
        raise ValueError(f"cpu_share is a share of one CPU, in [0, 1], not {cpu_share}")
    import foxglove

    stop = stop or threading.Event()
    context = foxglove.Context()
    publisher = Publisher(context, to_latlon=to_latlon)
    publisher.wake = journal.poke
    from .foxglove_compat import Relay

    try:  # (the SDK's server on loopback; clients reach it through the relay, which also takes the old name)
        server = foxglove.start_server(name="auvfleet", host="127.0.0.1", port=0, context=context,
                                       server_listener=_listener(publisher), message_backlog_size=BACKLOG)
    except RuntimeError as exc:  # (the SDK says a bind failure so)
        raise OSError(str(exc)) from None
    try:
        relay = Relay(host=host, port=port, upstream=server.port).start()
    except OSError:
        server.stop()
        raise
    shown = f"[{host}]" if ":" in host else host
    say(f"foxglove: ws://{shown}:{relay.port}")
    follower = None
    if live is not None:
        from .view.source import run_live

        def follow() -> None:
            os_name("fox-follow")
            try:
                run_live(journal, stop=stop, **live)
            except Exception as exc:  # noqa: BLE001 - said: the server still serves what it has
                journal.status = f"live source stopped: {exc}"
                log.error("live source stopped: %s", exc)

        follower = threading.Thread(target=follow, name="auvfleet-foxglove-live", daemon=True)
        follower.start()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    pace = Pace(CpuBudget(cpu_share) if journal.mode == "live" and cpu_share > 0.0 else None, batch=BUDGET_LINES,
                quiet_s=QUIET_S)
    cursor = 0  # (this thread, the process's main one in `auvfleet foxglove`, keeps its name: ps shows it)
    try:
        while True:
            n = len(journal)
            take, wait = pace.next(n, cursor, lambda: _ends(journal.since(n - 1, 1)))
            if wait > 0.0:  # (over its share while the fleet runs: behind it, for now)
                publisher.resend()  # (a client subscribing meanwhile has the latched state it is at)
                if stop.wait(min(wait, POLL_S)):
                    break
                continue
            lines = journal.since(cursor, take) if take else []
            for line in lines:
                raw = line.encode("utf-8")
                publisher.feed(parse_line(raw), raw)
            if lines and not cursor:  # (the header: every channel made and advertised, once)
                pace.forgive()
            cursor += len(lines)
            publisher.resend()
            if cursor < len(journal):
                if stop.is_set():
                    break
                continue
            held = pace.caught_up()
            if held:
                say(f"foxglove: caught up ({cursor:,} lines) after holding {held:.2f} s while the fleet ran, "
                    f"to spend at most {cpu_share * 100:g} % of a CPU (--cpu-share)")
            if stop.is_set():
                break
            journal.wait_beyond(cursor, IDLE_S)
            if stop.is_set():
                break
    finally:
        stop.set()
        if follower is not None:
            follower.join(timeout=5)
        relay.stop()
        server.stop()
    return publisher
