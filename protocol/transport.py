"""The thin Zenoh transport layer shared by the process shells.

Every AUV runs as its own process, a Zenoh *client*; the world simulator is
another client; one *router* joins them, all on loopback for local runs. This
module (with :mod:`protocol.zenoh_config` and :mod:`protocol.router`, which import
zenoh from it) is the only one besides the shells that imports zenoh. It offers:

- why every process keeps Zenoh's own runtimes (the note at :data:`SINGLE_WORKER_RUNTIME`);
- :class:`Inbox`: one FIFO that several zenoh callbacks push into, so that a
  shell's main loop waits on all of its subscriptions with one ``get``.
- :class:`Bus`: one session as a context manager that always undeclares and
  closes (a session left open at exit hangs the interpreter).

Beside it, :mod:`auvfleet.protocol.zenoh_config` makes a session's configuration
(:func:`~protocol.zenoh_config.make_config`: scouting off, explicit endpoints, leases,
a security profile) and validates endpoints, and :mod:`protocol.router` opens a router
inside a Python process (the pip package ships no ``zenohd``) or a client session.

Nothing here is thesis mathematics; it is plumbing for the message exchange
that the thesis's AUVs perform while surfaced.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Literal

import zenoh

from . import trace
from .limits import INBOX_MAX_ITEMS

#: Zenoh's Rust runtimes are read from ``ZENOH_RUNTIME`` at a process's first session; auvfleet
#: no longer sets it, so every process runs on Zenoh's own thread pools unless the user says
#: otherwise. This setting, every runtime handed over to one application worker thread, was
#: the default until 2026-12-15: it took the round-trip floor from about 229 to 183-204 us
#: and a 100-agent fleet's step 4-6 % lower (bench/README.md), but one half-dead link (a
#: cut that sends no reset: a partition, a NAT or firewall dropping a connection) stalls
#: that one thread. Measured on example 3 (a `DROP` rule on agent 2's connection for 8 s):
#: the world, the fleet's router, stopped serving every other link too, their 1 s leases
#: expired and all five agents were lost; and an agent on it could not reconnect until the
#: stale socket gave up (its 10 s grace ran out first). On Zenoh's own runtimes the other
#: four flew on untouched and agent 2 reconnected at once and rejoined
#: (tests/test_cut_link.py). It costs about a fifth of the transport's floor, and example 3's
#: mission within its noise (docs/performance.md). A user who wants the lower latency on a
#: network that cannot break can still set it.
SINGLE_WORKER_RUNTIME = "(rx: (handover: app), acc: (handover: app), tx: (handover: app), net: (handover: app), app: (worker_threads: 1))"

__all__ = [
    "Bus",
    "BusClosed",
    "BusOpenError",
    "Feed",
    "Query",
    "QueryGone",
    "Queryable",
    "Inbox",
    "InboxItem",
    "InvalidKeyExpr",
    "SampleKindName",
    "SINGLE_WORKER_RUNTIME",
]

SampleKindName = Literal["put", "delete"]


class InvalidKeyExpr(ValueError):
    """A key expression was refused by zenoh (empty chunk, bad wildcard, ...)."""


class BusOpenError(ConnectionError):
    """A session could not be opened, typically because no router answered."""


class BusClosed(RuntimeError):
    """A :class:`Bus` was used before ``__enter__`` or after ``__exit__``."""


# --------------------------------------------------------------------------- #
# Inbox
# --------------------------------------------------------------------------- #


@dataclass(frozen=True, slots=True)
class InboxItem:
    """One event for a shell's main loop.

    Attributes
    ----------
    tag : str
        Which subscription (or the shell itself) produced the item.
    key : str
        The sample's key, e.g. ``fleet/agent/3/report`` or a liveliness token.
    payload : bytes
        The sample's payload (empty for liveliness and deletes, and when refused).
    kind : {"put", "delete"}
        For liveliness, "put" is a token appearing and "delete" one vanishing.
    refused : str or None
        Why the input was refused before it was even copied (e.g. larger than its
        subscription's limit); its payload is then empty. The shell counts it.
    size : int
        The payload's length in bytes as it arrived (also when refused).
    """

    tag: str
    key: str
    payload: bytes
    kind: SampleKindName = "put"
    refused: str | None = None
    size: int = field(default=0, compare=False)


def _kind_name(kind: zenoh.SampleKind) -> SampleKindName:
    return "delete" if kind == zenoh.SampleKind.DELETE else "put"


class Inbox:
    """A bounded, thread-safe FIFO that zenoh callbacks and the shell push into.

    Callbacks run on zenoh's Python threads; they only convert the sample and
    append it here (no zenoh calls, no blocking). The shell's main thread
    waits on everything at once with :meth:`get`. The queue is a
    :class:`queue.SimpleQueue`, whose ``put`` is reentrant, so
    :meth:`put_nowait` is safe inside a signal handler too (a
    :class:`queue.Queue` could deadlock there).

    A callback's input is dropped, and counted in :attr:`overflow` by key, when
    ``max_items`` inputs are already waiting: a flood cannot grow the process's
    memory without bound. What the shell itself puts (signals) is never dropped.
    """

    def __init__(self, *, max_items: int = INBOX_MAX_ITEMS) -> None:
        self._queue: queue.SimpleQueue[InboxItem] = queue.SimpleQueue()
        self.max_items = max_items
        #: key -> inputs dropped because the inbox was full (read by the shell)
        self.overflow: dict[str, int] = {}
        self._overflow_lock = threading.Lock()

    def put_nowait(self, item: InboxItem) -> None:
        """Append `item`; never blocks. Safe from callbacks and signal handlers."""
        self._queue.put_nowait(item)

    def _offer(self, item: InboxItem) -> None:
        """Append a callback's input unless the inbox is full (then count it dropped)."""
        if self._queue.qsize() >= self.max_items:
            with self._overflow_lock:
                self.overflow[item.key] = self.overflow.get(item.key, 0) + 1
            return
        self._queue.put_nowait(item)

    def take_overflow(self) -> dict[str, int]:
        """The inputs dropped since the last call, by key (and reset the count)."""
        if not self.overflow:
            return {}
        with self._overflow_lock:
            taken, self.overflow = self.overflow, {}
        return taken

    def get(self, timeout: float | None) -> InboxItem | None:
        """Return the oldest item, waiting up to `timeout` seconds (None: forever).

        Returns None if nothing arrived in time.
        """
        if trace.TRACE is not None:
            return self._traced_get(timeout)
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def _traced_get(self, timeout: float | None) -> InboxItem | None:
        t0 = trace.now()
        try:
            item: InboxItem | None = self._queue.get(timeout=timeout)
        except queue.Empty:
            item = None
        trace.note("get", "" if item is None else item.key, t0, trace.now())
        return item

    def drain(self) -> list[InboxItem]:
        """Return every item already queued, oldest first, without waiting."""
        items: list[InboxItem] = []
        while True:
            try:
                items.append(self._queue.get_nowait())
            except queue.Empty:
                return items

    def data_callback(self, tag: str, *, max_bytes: int | None = None) -> Callable[[zenoh.Sample], None]:
        """Return a callback for ``session.declare_subscriber(key, callback)``.

        With ``max_bytes``, a payload longer than that is not copied: the item says
        ``refused`` (with its size) and has an empty payload.
        """

        def on_sample(sample: zenoh.Sample) -> None:
            if trace.TRACE is not None:
                trace.note("cb", str(sample.key_expr), trace.now())
            payload = sample.payload
            size = len(payload)
            if max_bytes is not None and size > max_bytes:
                self._offer(InboxItem(tag, str(sample.key_expr), b"", _kind_name(sample.kind),
                                      refused=f"too large ({size} bytes > {max_bytes})", size=size))
                return
            self._offer(InboxItem(tag, str(sample.key_expr), payload.to_bytes(), _kind_name(sample.kind), size=size))

        return on_sample

    def liveliness_callback(self, tag: str) -> Callable[[zenoh.Sample], None]:
        """Return a callback for ``session.liveliness().declare_subscriber(key, callback)``.

        Each token appearing gives kind "put", each vanishing gives "delete",
        with the token's key; the payload is empty.
        """

        def on_token(sample: zenoh.Sample) -> None:
            self._offer(InboxItem(tag, str(sample.key_expr), b"", _kind_name(sample.kind)))

        return on_token


# --------------------------------------------------------------------------- #
# Bus
# --------------------------------------------------------------------------- #


def _key_expr(key: str, *, what: str) -> zenoh.KeyExpr:
    try:
        return zenoh.KeyExpr(key)
    except zenoh.ZError as err:
        raise InvalidKeyExpr(f"{what} key expression {key!r} is invalid: {err}") from None


class Bus:
    """One zenoh session, its declarations and its :class:`Inbox`.

    ``__enter__`` opens the session; ``__exit__`` always undeclares every
    subscriber, token and publisher and closes the session, also when the
    body raised (a process exiting with a callback subscriber still declared
    hangs at interpreter shutdown). Use it from one thread, the shell's.

    Parameters
    ----------
    config : zenoh.Config
        Usually from :func:`protocol.zenoh_config.make_config`.
    inbox : Inbox, optional
        Where subscriptions deliver; a new one by default.

    Examples
    --------
    >>> conf = make_config(mode="client", connect=["tcp/127.0.0.1:7447"])  # doctest: +SKIP
    >>> with Bus(conf) as bus:  # doctest: +SKIP
    ...     bus.subscribe("fleet/agent/*/report", "reports")
    ...     bus.publish("fleet/agent/1/report", b"...")
    ...     item = bus.inbox.get(timeout=1.0)
    """

    def __init__(self, config: zenoh.Config, *, inbox: Inbox | None = None) -> None:
        self._config = config
        self.inbox: Inbox = inbox if inbox is not None else Inbox()
        self._session: zenoh.Session | None = None
        self._declared: list[Any] = []  # subscribers, tokens, feeds, queryables: undeclared in reverse
        self._publishers: dict[str, zenoh.Publisher] = {}

    def __enter__(self) -> Bus:
        if self._session is not None:
            raise BusClosed("this Bus is already open; close it before entering it again")
        try:
            self._session = zenoh.open(self._config)
        except zenoh.ZError as err:
            endpoints = self._config.get_json("connect/endpoints")
            raise BusOpenError(f"could not open a zenoh session (connect endpoints {endpoints}): {err}") from err
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def session(self) -> zenoh.Session:
        """The open session, for what the Bus does not wrap (e.g. liveliness get)."""
        if self._session is None or self._session.is_closed():
            raise BusClosed("the Bus is not open: use it inside `with Bus(config) as bus:`")
        return self._session

    def linked(self) -> bool:
        """Is this session connected to a router right now? (False once closed.)

        For a client: whether its link to its router holds. A router's own session lists
        only the other routers it is linked to.
        """
        try:
            return any(True for _ in self.session.info.routers_zid())
        except Exception:  # noqa: BLE001 - a closed session is not linked
            return False

    def subscribe(self, key_expr: str, tag: str, *, max_bytes: int | None = None, remote_only: bool = False) -> None:
        """Deliver every sample on `key_expr` to the inbox as ``InboxItem(tag, ...)``.

        ``max_bytes``: larger payloads arrive as refused items, never copied.
        ``remote_only``: this session's own publications are not delivered back to it.
        """
        key = _key_expr(key_expr, what="subscriber")
        origin = zenoh.Locality.REMOTE if remote_only else None
        self._declared.append(self.session.declare_subscriber(
            key, self.inbox.data_callback(tag, max_bytes=max_bytes), allowed_origin=origin
        ))

    def watch_liveliness(self, key_expr: str, tag: str, *, history: bool = True) -> None:
        """Deliver liveliness tokens on `key_expr` appearing ("put") and vanishing ("delete").

        With `history`, tokens already alive are reported as "put" at once.
        """
        key = _key_expr(key_expr, what="liveliness subscriber")
        subscriber = self.session.liveliness().declare_subscriber(
            key, self.inbox.liveliness_callback(tag), history=history
        )
        self._declared.append(subscriber)

    def declare_token(self, key: str) -> None:
        """Declare a liveliness token on `key`, alive until the Bus closes or the process dies."""
        token_key = _key_expr(key, what="liveliness token")
        self._declared.append(self.session.liveliness().declare_token(token_key))

    def publish(self, key: str, payload: bytes, *, block: bool = True) -> None:
        """Put `payload` on `key`, reliably; with congestion control BLOCK unless ``block=False``.

        BLOCK waits for room in the transmit queue instead of dropping (DROP
        lost 18-42 % of messages under load), for up to 5 s (Zenoh's
        ``wait_before_close``) when the receiver does not read, such as a frozen
        process: the mission loop publishes with ``block=False`` (wait at most
        1 ms, then drop), since every step is re-sent until acknowledged and a
        duplicate step is answered with the same ack. A put made before the
        receiver's subscription has propagated is lost; handshake first (e.g.
        liveliness). Publishers are declared once per key and mode, and cached.
        """
        if not isinstance(payload, (bytes, bytearray, memoryview)):
            raise TypeError(f"payload for {key!r} must be bytes, got {type(payload).__name__}")
        session = self.session  # raises BusClosed when not open
        publisher = self._publishers.get(key if block else "\0" + key)
        if publisher is None:
            publisher = session.declare_publisher(
                _key_expr(key, what="publisher"),
                congestion_control=zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP,
                reliability=zenoh.Reliability.RELIABLE,
            )
            self._publishers[key if block else "\0" + key] = publisher
        if trace.TRACE is not None:
            t0 = trace.now()
            publisher.put(bytes(payload))
            trace.note("put", key, t0, trace.now())
            return
        publisher.put(bytes(payload))

    def declare_feed(self, key: str) -> "Feed":
        """A publisher on `key` for observers: it knows whether anyone subscribes, and never waits.

        Priority DATA_LOW (behind the steps and acks on a shared link, in a queue of its own:
        protocol/zenoh_config.py VIEW_QUEUE_BATCHES), congestion control DROP (at most 1 ms,
        then dropped) and a matching listener that keeps :attr:`Feed.wanted` current, so a
        process with no observer pays one attribute read per put it would make
        (``if feed.wanted: feed.put(...)``).
        """
        publisher = self.session.declare_publisher(
            _key_expr(key, what="feed"), congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.DATA_LOW, reliability=zenoh.Reliability.RELIABLE,
            allowed_destination=zenoh.Locality.REMOTE,  # (the process's own wildcard subscriber is not a watcher)
        )
        feed = Feed(publisher)
        self._declared.append(publisher)
        self._declared.append(publisher.declare_matching_listener(feed._on_matching))  # (undeclared first)
        return feed

    def declare_queryable(self, key: str, on_query: Callable[["Query"], None]) -> "Queryable":
        """Hand every ``get`` on `key` to ``on_query`` as a :class:`Query`, on zenoh's thread.

        ``on_query`` must not block (it runs on a worker of zenoh's): it queues the query for a
        thread of the caller's, which replies and then finishes it (``with query:``).
        """
        queryable = self.session.declare_queryable(_key_expr(key, what="queryable"),
                                                   lambda q: on_query(Query(q)))
        self._declared.append(queryable)
        return Queryable(queryable)

    def close(self) -> None:
        """Undeclare everything, then close the session. Idempotent.

        Samples already queued for a callback may still reach the inbox
        afterwards; they are harmless.
        """
        trace.dump()
        session, self._session = self._session, None
        declared = [*self._publishers.values(), *reversed(self._declared)]
        self._publishers.clear()
        self._declared.clear()
        if session is None:
            return
        try:
            if not session.is_closed():
                for entity in declared:
                    try:
                        entity.undeclare()
                    except zenoh.ZError:
                        pass  # already undeclared; closing the session covers it anyway
        finally:
            session.close()


class QueryGone(ConnectionError):
    """A reply could not be sent: the querier (or this session) is gone."""


class Query:
    """One ``get`` to answer (:meth:`Bus.declare_queryable`): its parameters, replies, and its end.

    The querier's ``get`` ends when the query is finished: ``with query:`` around the replies.
    """

    __slots__ = ("_query",)

    def __init__(self, query: zenoh.Query) -> None:
        self._query = query

    @property
    def parameters(self) -> str:
        """The selector's parameters, e.g. ``from=120``."""
        return str(self._query.parameters)

    def reply(self, key: str, payload: bytes) -> None:
        """Send one reply on `key`; :class:`QueryGone` if it cannot leave."""
        try:
            self._query.reply(key, payload)
        except zenoh.ZError as exc:
            raise QueryGone(f"reply on {key}: {exc}") from None

    def __enter__(self) -> "Query":
        self._query.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self._query.__exit__(*exc)


class Queryable:
    """A declared queryable, to undeclare before its Bus closes (the Bus does it otherwise)."""

    __slots__ = ("_queryable",)

    def __init__(self, queryable: Any) -> None:
        self._queryable = queryable

    def undeclare(self) -> None:
        """Idempotent: one already undeclared (or its session closed) is left as it is."""
        try:
            self._queryable.undeclare()
        except zenoh.ZError:
            pass


class Feed:
    """A publisher for observers (:meth:`Bus.declare_feed`): ``wanted`` while a subscriber matches."""

    def __init__(self, publisher: zenoh.Publisher) -> None:
        self._publisher = publisher
        #: True while at least one subscriber matches the key (set from zenoh's thread)
        self.wanted = bool(publisher.matching_status.matching)

    def _on_matching(self, status: Any) -> None:
        self.wanted = bool(status.matching)

    def put(self, payload: bytes) -> None:
        """Put `payload` (dropped, never waited for, when the link is congested)."""
        self._publisher.put(payload)


