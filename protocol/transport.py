"""The thin Zenoh transport layer shared by the process shells.

Every AUV runs as its own process, a Zenoh *client*; the world simulator is
another client; one *router* joins them, all on loopback for local runs. This
module is the only one besides the shells that imports zenoh. It offers:

- :func:`make_config`: a session configuration with multicast and gossip
  scouting off, explicit ``tcp/HOST:PORT`` (or ``tls/HOST:PORT``) endpoints, a
  short link lease, for clients a connect timeout that waits for a router that is
  still starting, and optionally a security profile
  (:class:`protocol.security.Security`: mutual TLS or user/password, and a
  router's access-control list).
- :func:`exposure_warning`: what to tell a user who listens beyond loopback
  without a security profile.
- :class:`Inbox`: one FIFO that several zenoh callbacks push into, so that a
  shell's main loop waits on all of its subscriptions with one ``get``.
- :class:`Bus`: one session as a context manager that always undeclares and
  closes (a session left open at exit hangs the interpreter).
- :func:`run_router` / :func:`open_router`: a router inside a Python process
  (the pip package ships no ``zenohd``).

Nothing here is thesis mathematics; it is plumbing for the message exchange
that the thesis's AUVs perform while surfaced.
"""

from __future__ import annotations

import ipaddress
import json
import os
import queue
import re
import signal
import socket
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from types import FrameType, TracebackType
from typing import Any, Literal

# Zenoh's Rust runtimes, read once at its first session: every runtime (rx, tx, accept,
# net) handed over to one application worker thread. With 100 agent processes on 2 cores
# the default (a pool of threads per runtime) only adds thread switches: measured, the
# round trip floor falls from about 229 to 183-204 us and a fleet step costs 4-6 % less
# (bench/README.md). A ZENOH_RUNTIME already set by the user is kept.
ZENOH_RUNTIME = "(rx: (handover: app), acc: (handover: app), tx: (handover: app), net: (handover: app), app: (worker_threads: 1))"
# (one set by a parent auvfleet process is this one, inherited: not the user's)
_RUNTIME_GIVEN = os.environ.get("ZENOH_RUNTIME", ZENOH_RUNTIME) != ZENOH_RUNTIME
os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)

#: zenoh's own runtimes (pools of threads), for a router process (:func:`use_router_runtime`).
#: Measured in network namespaces (tests/netns.py, three host routers linked to a
#: shore router, example 3): with :data:`ZENOH_RUNTIME` in the routers, cutting one
#: host's link made the shore router drop its links to the other hosts as well (every
#: agent lost the world's token and the mission ended); with this, only the cut
#: host's agents were lost and the rest arrived.
ROUTER_RUNTIME = "()"

import zenoh  # noqa: E402  (after ZENOH_RUNTIME)

from .limits import INBOX_MAX_ITEMS, TRANSPORT_MAX_MESSAGE  # noqa: E402
from .security import Security, link_protocol  # noqa: E402

__all__ = [
    "Bus",
    "BusClosed",
    "BusOpenError",
    "Feed",
    "Inbox",
    "InboxItem",
    "InvalidEndpoint",
    "InvalidKeyExpr",
    "SampleKindName",
    "free_loopback_port",
    "exposure_warning",
    "loopback_endpoint",
    "make_config",
    "open_client",
    "open_router",
    "run_router",
    "use_router_runtime",
    "validate_endpoint",
]

Mode = Literal["client", "router", "peer"]
SampleKindName = Literal["put", "delete"]

#: How long a client keeps retrying its connect endpoints at open before
#: failing; long enough for a router that is still importing and starting.
DEFAULT_CONNECT_TIMEOUT_MS = 10_000

# Retry quickly at first so that a client started with (or just before) its router, such
# as an agent of a world that is its fleet's router, is up within about 50-250 ms of it.
_CONNECT_RETRY = {"period_init_ms": 50, "period_max_ms": 250, "period_increase_factor": 1.5}

# Every put or delete a session receives from a link is forwarded with congestion
# control DROP, whatever its sender asked. A sender's BLOCK is otherwise honoured by the
# router that forwards it: measured on example 3, one outside client putting 20,000
# 1 KB messages with BLOCK on agent/2/step (faster than agent 2 reads them) blocked the
# world's router in that forwarding for 5 s (wait_before_close); the agents' 1 s leases
# expired and all five exited. With this overwrite the same flood is dropped at agent
# 2's queue and the mission completes (tests/test_hostile_input.py). Nothing of
# auvfleet's needs BLOCK to cross a router: every step is re-sent until acknowledged.
_INGRESS_DROP = [{"messages": ["put", "delete"], "flows": ["ingress"], "overwrite": {"congestion_control": "drop"}}]

_HOSTNAME = re.compile(
    r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?(?:\.[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*"
)
_ENDPOINT = re.compile(r"(?P<proto>tcp|tls)/(?P<host>\[[^\]]*\]|[^:/\[\]]+):(?P<port>[0-9]{1,5})")


class InvalidEndpoint(ValueError):
    """An endpoint string is not of the form ``tcp/HOST:PORT`` or ``tls/HOST:PORT``."""


class InvalidKeyExpr(ValueError):
    """A key expression was refused by zenoh (empty chunk, bad wildcard, ...)."""


class BusOpenError(ConnectionError):
    """A session could not be opened, typically because no router answered."""


class BusClosed(RuntimeError):
    """A :class:`Bus` was used before ``__enter__`` or after ``__exit__``."""


# --------------------------------------------------------------------------- #
# Endpoints and configuration
# --------------------------------------------------------------------------- #


def validate_endpoint(endpoint: str, *, role: Literal["connect", "listen"]) -> str:
    """Check that `endpoint` is ``tcp/HOST:PORT`` or ``tls/HOST:PORT`` and return it unchanged.

    Parameters
    ----------
    endpoint : str
        For example ``"tcp/127.0.0.1:7447"``, ``"tcp/localhost:7447"``,
        ``"tcp/[::1]:7447"`` or ``"tls/router:7447"``.
    role : {"connect", "listen"}
        Port 0 (an ephemeral port chosen by the OS) is allowed only to listen.

    Returns
    -------
    str
        `endpoint`, unchanged.

    Raises
    ------
    InvalidEndpoint
        If the protocol is not ``tcp`` or ``tls``, the host is not a hostname, IPv4 or
        bracketed IPv6 address, or the port is missing or out of range.
    """
    if not isinstance(endpoint, str):
        raise InvalidEndpoint(f"{role} endpoint {endpoint!r} is a {type(endpoint).__name__}, not a str")
    match = _ENDPOINT.fullmatch(endpoint)
    if match is None:
        raise InvalidEndpoint(
            f"{role} endpoint {endpoint!r} is not of the form tcp/HOST:PORT or tls/HOST:PORT (e.g. tcp/127.0.0.1:7447)"
        )
    host, port = match["host"], int(match["port"])
    if host.startswith("["):
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            raise InvalidEndpoint(f"{role} endpoint {endpoint!r}: {host} is not an IPv6 address") from None
    elif re.fullmatch(r"[0-9.]+", host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise InvalidEndpoint(f"{role} endpoint {endpoint!r}: {host} is not an IPv4 address") from None
    elif _HOSTNAME.fullmatch(host) is None:
        raise InvalidEndpoint(f"{role} endpoint {endpoint!r}: {host!r} is not a hostname or IPv4 address")
    lowest = 0 if role == "listen" else 1
    if not lowest <= port <= 65535:
        raise InvalidEndpoint(f"{role} endpoint {endpoint!r}: port {port} is not in [{lowest}, 65535]")
    return endpoint


def make_config(
    *,
    mode: Mode,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    lease_ms: int | None = 1000,
    connect_timeout_ms: int = DEFAULT_CONNECT_TIMEOUT_MS,
    security: Security | None = None,
) -> zenoh.Config:
    """Build a session configuration for local, explicit-endpoint operation.

    Multicast and gossip scouting are always off: a session links only to the
    endpoints it is given, so concurrent test runs and fleets on one machine
    cannot find each other. ``listen/endpoints`` is always set (possibly to
    ``[]``) so that zenoh's default of listening on all interfaces never applies.

    Parameters
    ----------
    mode : {"client", "router", "peer"}
        Agents and the world are clients; they talk only through a router.
    connect : sequence of str
        ``tcp/HOST:PORT`` endpoints to connect to; a client needs at least one.
    listen : sequence of str
        ``tcp/HOST:PORT`` endpoints to listen on; a client may not listen.
    lease_ms : int or None
        Link lease announced to the other side, in ms: a frozen process is
        declared gone (its liveliness tokens deleted) after about this long.
        None keeps zenoh's default (10 s). Every session should set it.
    connect_timeout_ms : int
        Client only: how long ``open`` keeps retrying the connect endpoints
        before failing (zenoh's client default is to fail at once).
    security : Security or None
        None: plain ``tcp/`` links, no authentication. A profile: its entries
        (:meth:`Security.config_entries`); every endpoint must then use its
        protocol (``tls/`` for tls, ``tcp/`` for usrpwd), and a router enforces
        its access-control list on every client.

    Returns
    -------
    zenoh.Config

    Raises
    ------
    ValueError
        On an unknown mode, a client without connect endpoints or with listen
        endpoints, a session with no endpoint at all, or a non-positive time.
    InvalidEndpoint
        If an endpoint is not ``tcp/HOST:PORT`` or ``tls/HOST:PORT``, or not of
        the security profile's protocol (a ValueError).
    """
    if mode not in ("client", "router", "peer"):
        raise ValueError(f"mode {mode!r} is not one of 'client', 'router', 'peer'")
    if isinstance(connect, str) or isinstance(listen, str):
        raise ValueError("connect and listen are sequences of endpoints, not a single str")
    connect_list = [validate_endpoint(e, role="connect") for e in connect]
    listen_list = [validate_endpoint(e, role="listen") for e in listen]
    protocol = link_protocol(security)
    for endpoint in (*connect_list, *listen_list):
        if not endpoint.startswith(protocol + "/"):
            raise InvalidEndpoint(
                f"endpoint {endpoint!r}: a session "
                + (f"with security {security.scheme!r}" if security is not None else "without security")
                + f" uses {protocol}/HOST:PORT endpoints"
            )
    if mode == "client":
        if not connect_list:
            raise ValueError("a client needs at least one connect endpoint (its router)")
        if listen_list:
            raise ValueError(f"a client does not listen, but listen={listen_list!r} was given")
    elif not connect_list and not listen_list:
        raise ValueError(f"a {mode} needs at least one listen or connect endpoint")
    if lease_ms is not None and (isinstance(lease_ms, bool) or not isinstance(lease_ms, int) or lease_ms <= 0):
        raise ValueError(f"lease_ms must be a positive int or None, got {lease_ms!r}")
    if isinstance(connect_timeout_ms, bool) or not isinstance(connect_timeout_ms, int) or connect_timeout_ms < 0:
        raise ValueError(f"connect_timeout_ms must be a non-negative int, got {connect_timeout_ms!r}")

    config = zenoh.Config()
    entries: dict[str, Any] = {
        "mode": mode,
        "connect/endpoints": connect_list,
        "listen/endpoints": listen_list,
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "transport/link/rx/max_message_size": TRANSPORT_MAX_MESSAGE,
        "qos/network": _INGRESS_DROP,
        # zenoh 1.x copies every put above 3 KB to a local peer into a 16 MiB shared-memory
        # pool: measured, the first such put (a view chunk: world/observe.py) cost the world
        # 8-9 ms of CPU on a thread of its own and each one after it 0.7-2 ms, against
        # 0.3 ms a 30 KB put over the socket (docs/performance.md). Nothing here needs it.
        "transport/shared_memory/enabled": False,
    }
    if mode == "client":
        entries["connect/timeout_ms"] = connect_timeout_ms
        entries["connect/exit_on_failure"] = True  # fail at open, loudly, if no router came up
        entries["connect/retry"] = _CONNECT_RETRY
    elif mode == "router":
        # A router waits scouting/delay (500 ms) at open for scouted peers; with
        # scouting off there are none, so open at once.
        entries["scouting/delay"] = 0
    if lease_ms is not None:
        entries["transport/link/tx/lease"] = lease_ms
    if security is not None:
        entries.update(security.config_entries(mode=mode))
    for key, value in entries.items():
        config.insert_json5(key, json.dumps(value))
    return config


def exposure_warning(listen: Sequence[str], security: Security | None) -> str | None:
    """A warning for a session that listens beyond loopback without a security profile, else None.

    Anyone who reaches such an endpoint can read every fix, waypoint and dive in
    clear text and steer the fleet: put a forged step to an agent or a forged ack
    to the world (README "Security").
    """
    if security is not None:
        return None
    exposed = []
    for endpoint in listen:
        match = _ENDPOINT.fullmatch(endpoint)
        host = match["host"].strip("[]") if match else endpoint
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = host == "localhost"
        if not loopback:
            exposed.append(endpoint)
    if not exposed:
        return None
    return (f"warning: listening on {', '.join(exposed)} without --secure: anyone who can reach it can read "
            f"every fix, waypoint and dive in clear text and steer the fleet (forged steps to agents, "
            f"forged acks to the world); use --secure (README \"Security\")")


def free_loopback_port() -> int:
    """Return a TCP port on 127.0.0.1 that was free a moment ago.

    The OS picks it (bind to port 0); another process may take it before it
    is used, which is acceptable for tests and local launches.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def loopback_endpoint(port: int, host: str = "127.0.0.1", *, protocol: str = "tcp") -> str:
    """Return the endpoint ``PROTOCOL/HOST:PORT`` (tcp or tls), validated (IPv6 hosts get brackets)."""
    if ":" in host and not host.startswith("["):
        host = f"[{host}]"
    return validate_endpoint(f"{protocol}/{host}:{port}", role="listen")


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
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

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
        Usually from :func:`make_config`.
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
        publisher.put(bytes(payload))

    def declare_feed(self, key: str) -> "Feed":
        """A publisher on `key` for observers: it knows whether anyone subscribes, and never waits.

        Congestion control DROP (at most 1 ms, then dropped) and a matching listener
        that keeps :attr:`Feed.wanted` current, so a process with no observer pays one
        attribute read per put it would make (``if feed.wanted: feed.put(...)``).
        """
        publisher = self.session.declare_publisher(
            _key_expr(key, what="feed"), congestion_control=zenoh.CongestionControl.DROP,
            reliability=zenoh.Reliability.RELIABLE,
            allowed_destination=zenoh.Locality.REMOTE,  # (the process's own wildcard subscriber is not a watcher)
        )
        feed = Feed(publisher)
        self._declared.append(publisher)
        self._declared.append(publisher.declare_matching_listener(feed._on_matching))  # (undeclared first)
        return feed

    def declare_queryable(self, key: str, answer: Callable[[str], bytes | None]) -> None:
        """Answer ``get`` on `key` with ``answer(parameters)`` (None: no reply), from zenoh's thread."""

        def on_query(query: zenoh.Query) -> None:
            payload = answer(str(query.parameters))
            if payload is not None:
                query.reply(query.key_expr, payload)

        self._declared.append(self.session.declare_queryable(_key_expr(key, what="queryable"), on_query))

    def close(self) -> None:
        """Undeclare everything, then close the session. Idempotent.

        Samples already queued for a callback may still reach the inbox
        afterwards; they are harmless.
        """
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


# --------------------------------------------------------------------------- #
# Router
# --------------------------------------------------------------------------- #


@contextmanager
def open_router(listen: Sequence[str], *, lease_ms: int | None = 1000,
                security: Security | None = None, connect: Sequence[str] = ()) -> Iterator[zenoh.Session]:
    """Open a router-mode session listening on `listen`, closed on exit.

    For hosting the router inside another process (the launcher, a test).

    Parameters
    ----------
    listen : sequence of str
        ``tcp/HOST:PORT`` endpoints, at least one.
    lease_ms : int or None
        Link lease, see :func:`make_config`.
    security : Security or None
        A router's profile (loaded with ``hub=True``), see :func:`make_config`.
    connect : sequence of str
        Other routers to link to (see :func:`run_router`).

    Yields
    ------
    zenoh.Session
    """
    if not listen:
        raise ValueError("a router needs at least one listen endpoint")
    with _session(make_config(mode="router", listen=listen, connect=connect, lease_ms=lease_ms, security=security),
                  f"could not open a router listening on {list(listen)}") as session:
        yield session


@contextmanager
def open_client(connect: Sequence[str], *, lease_ms: int | None = 1000,
                connect_timeout_ms: int = DEFAULT_CONNECT_TIMEOUT_MS,
                security: Security | None = None) -> Iterator[zenoh.Session]:
    """Open a client session to the router at ``connect``, closed on exit.

    ``open`` keeps retrying for ``connect_timeout_ms`` (a router that is still
    starting, such as a world process that is its fleet's router).

    Raises
    ------
    BusOpenError
        If no router answered in time.
    """
    with _session(make_config(mode="client", connect=connect, lease_ms=lease_ms, connect_timeout_ms=connect_timeout_ms,
                              security=security),
                  f"could not connect to a router at {list(connect)}") as session:
        yield session


@contextmanager
def _session(config: zenoh.Config, failed: str) -> Iterator[zenoh.Session]:
    """A session opened from config and always closed; BusOpenError(failed: why) if it cannot open."""
    try:
        session = zenoh.open(config)
    except zenoh.ZError as err:
        raise BusOpenError(f"{failed}: {err}") from err
    try:
        yield session
    finally:
        session.close()


def use_router_runtime() -> bool:
    """Give this process zenoh's own runtimes (:data:`ROUTER_RUNTIME`); call it before its first session.

    Unless the user set ``ZENOH_RUNTIME``. Returns whether it did. Zenoh reads the
    variable at its first session, so this has no effect in a process that has
    already opened one.
    """
    if _RUNTIME_GIVEN:
        return False
    os.environ["ZENOH_RUNTIME"] = ROUTER_RUNTIME
    return True


def run_router(
    *,
    listen: Sequence[str],
    stop: threading.Event | None = None,
    lease_ms: int | None = 1000,
    poll_s: float = 0.1,
    security: Security | None = None,
    connect: Sequence[str] = (),
) -> None:
    """Run a router listening on `listen` until `stop` is set or SIGINT/SIGTERM.

    With `connect` it also links to other routers (one per host, meshed: Zenoh's own
    router-to-router routing carries data and liveliness tokens between their clients;
    a lost link is retried for as long as the router runs). A router process should
    call :func:`use_router_runtime` first, as ``auvfleet router`` does.

    Signal handlers are installed only when called from the main thread, and
    the previous handlers are restored on return. From another thread, pass
    `stop`.

    Parameters
    ----------
    listen : sequence of str
        ``tcp/HOST:PORT`` endpoints, at least one.
    stop : threading.Event, optional
        Set it to make the router close and return.
    lease_ms : int or None
        Link lease, see :func:`make_config`.
    poll_s : float
        How often `stop` is checked, in seconds.
    security : Security or None
        The router's profile (its access-control list), see :func:`open_router`.
    connect : sequence of str
        ``tcp/HOST:PORT`` endpoints of other routers to link to.
    """
    signalled = threading.Event()
    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():

        def on_signal(signum: int, frame: FrameType | None) -> None:
            signalled.set()

        for signum in (signal.SIGINT, signal.SIGTERM):
            previous[signum] = signal.signal(signum, on_signal)
    try:
        with open_router(listen, lease_ms=lease_ms, security=security, connect=connect):
            while not signalled.wait(poll_s):
                if stop is not None and stop.is_set():
                    break
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
