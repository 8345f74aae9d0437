"""Zenoh session configurations, and the endpoints they use.

- :func:`make_config`: a session configuration with multicast and gossip
  scouting off, explicit ``tcp/HOST:PORT`` (or ``tls/HOST:PORT``) endpoints, a
  short link lease, for clients a connect timeout that waits for a router that is
  still starting, and optionally a security profile
  (:class:`protocol.security.Security`: mutual TLS or user/password, and a
  router's access-control list).
- :func:`validate_endpoint`: an endpoint a user gave, checked before any session.
- :func:`exposure_warning`: what to tell a user who listens beyond loopback
  without a security profile.
- :func:`free_loopback_port`, :func:`loopback_endpoint`: endpoints for local runs and tests.
"""

from __future__ import annotations

import ipaddress
import json
import re
import socket
from collections.abc import Sequence
from typing import Any, Literal

from .limits import TRANSPORT_MAX_MESSAGE
from .security import Security, link_protocol
from .transport import zenoh  # (zenoh is imported by protocol.transport alone)

__all__ = [
    "DEFAULT_CONNECT_TIMEOUT_MS", "InvalidEndpoint", "exposure_warning", "free_loopback_port", "loopback_endpoint",
    "make_config", "validate_endpoint",
]


Mode = Literal["client", "router", "peer"]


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


#: batches of 64 KB a link may queue at priority DATA_LOW, the observers' feed alone
#: (Bus.declare_feed). Zenoh's default is 2, and a view piece (48 KB, world/view_feed.py)
#: fills a batch: the third piece of a round waited its 1 ms and was dropped whenever the
#: link's transmit thread did not run in that time. Measured on 2 cores loaded with 4 busy
#: loops (load 3.8-5): pieces lost in 6 of 24 runs of 1 MB offered in 0.5 s (as
#: tests/test_view_feed.py does), 0 of 24 with 16 batches (allocated only as used). The
#: steps and acks (priority DATA) keep Zenoh's 2.
VIEW_QUEUE_BATCHES = 16


_HOSTNAME = re.compile(
    r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?(?:\.[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*"
)


_ENDPOINT = re.compile(r"(?P<proto>tcp|tls)/(?P<host>\[[^\]]*\]|[^:/\[\]]+):(?P<port>[0-9]{1,5})")


class InvalidEndpoint(ValueError):
    """An endpoint string is not of the form ``tcp/HOST:PORT`` or ``tls/HOST:PORT``."""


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
        # pool: measured, the first such put (a view chunk: world/view_feed.py) cost the world
        # 8-9 ms of CPU on a thread of its own and each one after it 0.7-2 ms, against
        # 0.3 ms a 30 KB put over the socket (docs/performance.md). Nothing here needs it.
        "transport/shared_memory/enabled": False,
        "transport/link/tx/queue/size/data_low": VIEW_QUEUE_BATCHES,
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
