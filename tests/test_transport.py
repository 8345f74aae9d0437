"""Tests of auvfleet.protocol.transport over real Zenoh, on loopback only.

A router is hosted in the test process (``open_router``); clients run as
subprocesses started by ``subprocess.Popen`` (fork+exec, so no Python runs in
a forked copy of a process that loaded zenoh). Every subprocess is killed at
teardown; every wait is bounded.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import pytest
import zenoh

from auvfleet.protocol.router import open_router, run_router
from auvfleet.protocol.transport import Bus, BusClosed, BusOpenError, Inbox, InboxItem, InvalidKeyExpr
from auvfleet.protocol.zenoh_config import InvalidEndpoint, free_loopback_port, loopback_endpoint, make_config, validate_endpoint

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- #
# Fixtures and helpers
# --------------------------------------------------------------------------- #


class Spawner:
    """Starts ``python -c CODE ARGS...`` subprocesses and kills leftovers."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen[str]] = []

    def __call__(self, code: str, *args: str) -> subprocess.Popen[str]:
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        proc = subprocess.Popen(
            [sys.executable, "-c", textwrap.dedent(code), *args],
            cwd=ROOT,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.procs.append(proc)
        return proc

    def cleanup(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
            proc.communicate(timeout=5)


@pytest.fixture
def spawn() -> Iterator[Spawner]:
    spawner = Spawner()
    try:
        yield spawner
    finally:
        spawner.cleanup()


@pytest.fixture
def router_endpoint() -> Iterator[str]:
    endpoint = loopback_endpoint(free_loopback_port())
    with open_router([endpoint]):
        yield endpoint


def read_line(proc: subprocess.Popen[str], *, timeout: float) -> str:
    """Read one stdout line from `proc`, failing after `timeout` seconds."""
    assert proc.stdout is not None
    result: list[str] = []
    reader = threading.Thread(target=lambda: result.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout)
    if not result:
        raise AssertionError(f"no line from subprocess within {timeout} s")
    return result[0].strip()


def wait_for(inbox: Inbox, *, kind: str, key: str, timeout: float) -> InboxItem | None:
    """Return the first item of `kind` on `key` within `timeout` s, else None."""
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        item = inbox.get(timeout=left)
        if item is not None and item.kind == kind and item.key == key:
            return item
    return None


def fake_sample(key: str, payload: bytes, kind: zenoh.SampleKind = zenoh.SampleKind.PUT) -> SimpleNamespace:
    """Stand-in for zenoh.Sample with the three attributes the callbacks read (the payload a real ZBytes)."""
    return SimpleNamespace(key_expr=key, payload=zenoh.ZBytes(payload), kind=kind)


# --------------------------------------------------------------------------- #
# Endpoints and configuration
# --------------------------------------------------------------------------- #

BAD_ENDPOINTS = [
    "",
    "127.0.0.1:7447",  # no protocol
    "udp/127.0.0.1:7447",  # not tcp
    "tcp/127.0.0.1",  # no port
    "tcp/127.0.0.1:",  # empty port
    "tcp/:7447",  # no host
    "tcp/127.0.0.1:99999",  # port out of range
    "tcp/127.0.0.1:-1",
    "tcp/127.0.0.1:abc",
    "tcp/300.0.0.1:7447",  # not an IPv4 address
    "tcp/[::g]:7447",  # not an IPv6 address
    "tcp/::1:7447",  # IPv6 without brackets
    "tcp/bad_host:7447",
    "tcp/-host:7447",
    " tcp/127.0.0.1:7447",
    "tcp/127.0.0.1:7447 ",
    "tcp/127.0.0.1:7447/x",
    "tcp/127.0.0.1:7447#iface=lo",  # zenoh metadata is not accepted here
]


@pytest.mark.parametrize("endpoint", BAD_ENDPOINTS)
def test_bad_endpoint_raises_value_error(endpoint: str) -> None:
    with pytest.raises(ValueError, match="endpoint"):
        make_config(mode="client", connect=[endpoint])
    with pytest.raises(InvalidEndpoint):
        make_config(mode="router", listen=[endpoint])


@pytest.mark.parametrize(
    "endpoint", ["tcp/127.0.0.1:7447", "tcp/localhost:1", "tcp/[::1]:65535", "tcp/auv-3.fleet.local:7447"]
)
def test_good_endpoint_accepted(endpoint: str) -> None:
    assert validate_endpoint(endpoint, role="connect") == endpoint
    conf = make_config(mode="client", connect=[endpoint])
    assert json.loads(conf.get_json("connect/endpoints")) == [endpoint]


def test_port_zero_only_for_listen() -> None:
    assert validate_endpoint("tcp/127.0.0.1:0", role="listen") == "tcp/127.0.0.1:0"
    with pytest.raises(InvalidEndpoint, match="port 0"):
        validate_endpoint("tcp/127.0.0.1:0", role="connect")


def test_loopback_endpoint() -> None:
    assert loopback_endpoint(7447) == "tcp/127.0.0.1:7447"
    assert loopback_endpoint(7447, host="::1") == "tcp/[::1]:7447"
    with pytest.raises(InvalidEndpoint):
        loopback_endpoint(70000)


def test_free_loopback_port_is_bindable() -> None:
    import socket

    port = free_loopback_port()
    assert 1 <= port <= 65535
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", port))  # raises if it were taken


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(mode="client"), "connect endpoint"),
        (dict(mode="client", connect=["tcp/127.0.0.1:1"], listen=["tcp/127.0.0.1:0"]), "does not listen"),
        (dict(mode="router"), "at least one"),
        (dict(mode="bridge", listen=["tcp/127.0.0.1:0"]), "mode"),
        (dict(mode="router", listen="tcp/127.0.0.1:0"), "not a single str"),
        (dict(mode="router", listen=["tcp/127.0.0.1:0"], lease_ms=0), "lease_ms"),
        (dict(mode="router", listen=["tcp/127.0.0.1:0"], lease_ms=1.5), "lease_ms"),
        (dict(mode="client", connect=["tcp/127.0.0.1:1"], connect_timeout_ms=-1), "connect_timeout_ms"),
    ],
)
def test_make_config_rejects(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make_config(**kwargs)


def test_make_config_contents() -> None:
    client = make_config(mode="client", connect=["tcp/127.0.0.1:7447"], lease_ms=1000)
    got = {k: json.loads(client.get_json(k)) for k in (
        "mode", "listen/endpoints", "scouting/multicast/enabled", "scouting/gossip/enabled",
        "transport/link/tx/lease", "connect/timeout_ms", "connect/exit_on_failure",
    )}
    assert got == {
        "mode": "client",
        "listen/endpoints": [],
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "transport/link/tx/lease": 1000,
        "connect/timeout_ms": 10_000,
        "connect/exit_on_failure": True,
    }
    router = make_config(mode="router", listen=["tcp/127.0.0.1:0"], lease_ms=None)
    assert json.loads(router.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(router.get_json("scouting/multicast/enabled")) is False
    assert json.loads(router.get_json("transport/link/tx/lease")) == 10_000  # zenoh's default kept
    assert json.loads(router.get_json("connect/timeout_ms")) is None  # client-only setting


# --------------------------------------------------------------------------- #
# Inbox and Bus without a network
# --------------------------------------------------------------------------- #


def test_inbox_callbacks_and_order() -> None:
    inbox = Inbox()
    data, live = inbox.data_callback("d"), inbox.liveliness_callback("l")
    data(fake_sample("a/1", b"x"))
    live(fake_sample("tok/1", b"", zenoh.SampleKind.PUT))
    data(fake_sample("a/1", b"", zenoh.SampleKind.DELETE))
    live(fake_sample("tok/1", b"", zenoh.SampleKind.DELETE))
    inbox.put_nowait(InboxItem("signal", "SIGTERM", b""))
    assert inbox.drain() == [
        InboxItem("d", "a/1", b"x", "put"),
        InboxItem("l", "tok/1", b"", "put"),
        InboxItem("d", "a/1", b"", "delete"),
        InboxItem("l", "tok/1", b"", "delete"),
        InboxItem("signal", "SIGTERM", b"", "put"),
    ]
    assert inbox.drain() == []


def test_inbox_get_times_out() -> None:
    inbox = Inbox()
    start = time.monotonic()
    assert inbox.get(timeout=0.05) is None
    assert time.monotonic() - start >= 0.05


def test_inbox_many_threads_keep_per_thread_order() -> None:
    inbox = Inbox()
    n_threads, n_items = 4, 2000

    def push(t: int) -> None:
        callback = inbox.data_callback(f"t{t}")
        for i in range(n_items):
            callback(fake_sample("k", i.to_bytes(2, "big")))

    threads = [threading.Thread(target=push, args=(t,)) for t in range(n_threads)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    items = inbox.drain()
    assert len(items) == n_threads * n_items
    for t in range(n_threads):
        seq = [int.from_bytes(it.payload, "big") for it in items if it.tag == f"t{t}"]
        assert seq == list(range(n_items))


def test_bus_misuse_raises() -> None:
    bus = Bus(make_config(mode="client", connect=["tcp/127.0.0.1:1"]))
    with pytest.raises(BusClosed):
        bus.publish("a/b", b"x")
    with pytest.raises(BusClosed):
        bus.subscribe("a/**", "a")
    with pytest.raises(InvalidKeyExpr, match="a//b"):
        bus.subscribe("a//b", "a")
    with pytest.raises(TypeError, match="bytes"):
        bus.publish("a/b", "text")  # type: ignore[arg-type]
    bus.close()  # closing a Bus never opened is a no-op


def test_bus_open_without_router_raises_connection_error() -> None:
    port = free_loopback_port()  # nothing listens there
    conf = make_config(mode="client", connect=[loopback_endpoint(port)], connect_timeout_ms=200)
    start = time.monotonic()
    with pytest.raises(BusOpenError, match=str(port)), Bus(conf):
        pass
    assert time.monotonic() - start < 3.0


# --------------------------------------------------------------------------- #
# Over a real router
# --------------------------------------------------------------------------- #

SINK = """
    import json, sys, time
    from auvfleet.protocol.transport import Bus
    from auvfleet.protocol.zenoh_config import make_config
    endpoint, n = sys.argv[1], int(sys.argv[2])
    got = []
    with Bus(make_config(mode="client", connect=[endpoint])) as bus:
        bus.subscribe("test/xfer/data", "data")
        bus.declare_token("test/xfer/ready/sink")  # after the subscription: a handshake
        deadline = time.monotonic() + 8.0
        while len(got) < n and time.monotonic() < deadline:
            item = bus.inbox.get(timeout=0.5)
            if item is not None:
                got.append(int(item.payload))
    print(json.dumps(got), flush=True)
"""

SOURCE = """
    import sys, time
    from auvfleet.protocol.transport import Bus
    from auvfleet.protocol.zenoh_config import make_config
    endpoint, n = sys.argv[1], int(sys.argv[2])

    def wait(bus, kind):
        deadline = time.monotonic() + 8.0
        while time.monotonic() < deadline:
            item = bus.inbox.get(timeout=0.5)
            if item is not None and item.kind == kind and item.key == "test/xfer/ready/sink":
                return True
        return False

    with Bus(make_config(mode="client", connect=[endpoint])) as bus:
        bus.watch_liveliness("test/xfer/ready/**", "ready")
        if not wait(bus, "put"):
            sys.exit("sink never became ready")
        for i in range(n):
            bus.publish("test/xfer/data", str(i).encode())
        if not wait(bus, "delete"):  # stay connected until the sink has everything
            sys.exit("sink never finished")
"""


def test_hundred_messages_through_router_in_order(router_endpoint: str, spawn: Spawner) -> None:
    n = 100
    sink = spawn(SINK, router_endpoint, str(n))
    source = spawn(SOURCE, router_endpoint, str(n))
    sink_out, sink_err = sink.communicate(timeout=12)
    source_out, source_err = source.communicate(timeout=5)
    assert sink.returncode == 0, sink_err
    assert source.returncode == 0, source_err
    assert json.loads(sink_out) == list(range(n))


TOKEN_HOLDER = """
    import sys, time
    from auvfleet.protocol.transport import Bus
    from auvfleet.protocol.zenoh_config import make_config
    with Bus(make_config(mode="client", connect=[sys.argv[1]])) as bus:
        bus.declare_token("test/agent/7")
        print("token", flush=True)
        time.sleep(30)
"""


def test_liveliness_put_then_delete_on_sigkill(router_endpoint: str, spawn: Spawner) -> None:
    with Bus(make_config(mode="client", connect=[router_endpoint])) as bus:
        bus.watch_liveliness("test/agent/**", "agents")
        holder = spawn(TOKEN_HOLDER, router_endpoint)
        assert wait_for(bus.inbox, kind="put", key="test/agent/7", timeout=10.0) is not None
        assert bus.inbox.drain() == []  # nothing else, in particular no delete yet
        holder.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        assert wait_for(bus.inbox, kind="delete", key="test/agent/7", timeout=3.0) is not None
        assert time.monotonic() - killed < 3.0
        holder.wait(timeout=5)
        assert holder.returncode == -signal.SIGKILL


def test_frozen_process_is_dropped_at_the_lease(router_endpoint: str, spawn: Spawner) -> None:
    """SIGSTOP keeps the socket open, so only the 1 s lease (zenoh default 10 s) notices."""
    with Bus(make_config(mode="client", connect=[router_endpoint])) as bus:
        bus.watch_liveliness("test/agent/**", "agents")
        holder = spawn(TOKEN_HOLDER, router_endpoint)
        assert wait_for(bus.inbox, kind="put", key="test/agent/7", timeout=10.0) is not None
        holder.send_signal(signal.SIGSTOP)
        frozen = time.monotonic()
        assert wait_for(bus.inbox, kind="delete", key="test/agent/7", timeout=3.0) is not None
        assert 0.5 < time.monotonic() - frozen < 3.0  # the lease, not a closed socket


def test_liveliness_history_reports_existing_token(router_endpoint: str, spawn: Spawner) -> None:
    holder = spawn(TOKEN_HOLDER, router_endpoint)
    assert read_line(holder, timeout=10.0) == "token"
    with Bus(make_config(mode="client", connect=[router_endpoint])) as bus:
        bus.watch_liveliness("test/agent/*", "agents", history=True)
        assert wait_for(bus.inbox, kind="put", key="test/agent/7", timeout=3.0) is not None


EXITER = """
    import sys
    from auvfleet.protocol.transport import Bus
    from auvfleet.protocol.zenoh_config import make_config
    with Bus(make_config(mode="client", connect=[sys.argv[1]])) as bus:
        bus.subscribe("test/exit/**", "data")
        bus.watch_liveliness("test/exit/**", "live")
        bus.declare_token("test/exit/me")
        bus.publish("test/exit/data", b"bye")
        if sys.argv[2] == "raise":
            raise SystemExit(3)
"""

EXITER_WITHOUT_CLOSE = """
    import sys, zenoh
    from auvfleet.protocol.zenoh_config import make_config
    session = zenoh.open(make_config(mode="client", connect=[sys.argv[1]]))
    session.declare_subscriber("test/exit/**", lambda sample: None)
"""


@pytest.mark.parametrize(("how", "code"), [("normal", 0), ("raise", 3)])
def test_process_with_bus_exits_promptly(router_endpoint: str, spawn: Spawner, how: str, code: int) -> None:
    start = time.monotonic()
    proc = spawn(EXITER, router_endpoint, how)
    _, err = proc.communicate(timeout=5)  # TimeoutExpired here is the exit hang
    assert proc.returncode == code, err
    assert time.monotonic() - start < 5.0


def test_control_process_without_close_hangs(router_endpoint: str, spawn: Spawner) -> None:
    """The trap the Bus exists for; if zenoh fixes it, the test above proves less."""
    proc = spawn(EXITER_WITHOUT_CLOSE, router_endpoint)
    try:
        proc.wait(timeout=2.0)
    except subprocess.TimeoutExpired:
        return  # hung at interpreter shutdown, as expected; the fixture kills it
    pytest.skip(f"zenoh {zenoh.__version__ if hasattr(zenoh, '__version__') else ''} no longer hangs at exit")


LATE_CLIENT = """
    import sys
    from auvfleet.protocol.transport import Bus
    from auvfleet.protocol.zenoh_config import make_config
    conf = make_config(mode="client", connect=[sys.argv[1]])
    print("trying", flush=True)
    with Bus(conf) as bus:
        print("open", flush=True)
"""


def test_client_waits_for_a_router_that_starts_late(spawn: Spawner) -> None:
    endpoint = loopback_endpoint(free_loopback_port())
    client = spawn(LATE_CLIENT, endpoint)
    assert read_line(client, timeout=10.0) == "trying"
    time.sleep(0.5)  # the client is retrying against a closed port
    with open_router([endpoint]):
        out, err = client.communicate(timeout=8)
    assert client.returncode == 0, err
    assert out.split() == ["open"]


def test_run_router_stops_on_event() -> None:
    endpoint = loopback_endpoint(free_loopback_port())
    stop = threading.Event()
    thread = threading.Thread(target=run_router, kwargs=dict(listen=[endpoint], stop=stop))
    thread.start()
    try:
        with Bus(make_config(mode="client", connect=[endpoint])) as bus:
            assert len(bus.session.info.routers_zid()) == 1
    finally:
        stop.set()
        thread.join(timeout=3.0)
    assert not thread.is_alive()


ROUTER_PROCESS = """
    import sys
    from auvfleet.protocol.router import run_router
    run_router(listen=[sys.argv[1]])
    print("stopped", flush=True)
"""


def test_run_router_stops_on_sigterm(spawn: Spawner) -> None:
    endpoint = loopback_endpoint(free_loopback_port())
    proc = spawn(ROUTER_PROCESS, endpoint)
    with Bus(make_config(mode="client", connect=[endpoint])) as bus:  # waits until it listens
        assert len(bus.session.info.routers_zid()) == 1
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=3)
    assert proc.returncode == 0, err
    assert out.split() == ["stopped"]


# (a thread takes its name once it first runs: under load a worker can still be unnamed right
# after the open, so the names are read until those the test waits for (WAIT_FOR) show or 5 s pass)
_THREADS = textwrap.dedent("""
    import glob, json, os, sys, time
    from auvfleet.protocol.transport import Bus
    from auvfleet.protocol.zenoh_config import free_loopback_port, loopback_endpoint, make_config
    with Bus(make_config(mode="router", listen=[loopback_endpoint(free_loopback_port())])) as bus:
        bus.subscribe("t/x", "x")
        deadline = time.monotonic() + 5
        while True:
            names = sorted(open(t + "/comm").read().strip() for t in glob.glob(f"/proc/{os.getpid()}/task/*"))
            if set(os.environ.get("WAIT_FOR", "").split()) <= set(names) or time.monotonic() > deadline:
                break
            time.sleep(0.05)
    print(json.dumps({"env": os.environ.get("ZENOH_RUNTIME"), "threads": names}))
""")


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs /proc thread names")
@pytest.mark.parametrize("user_setting", [None, "single", "(app: (worker_threads: 2))"])
def test_zenoh_runs_on_its_own_runtimes_unless_the_user_says_otherwise(user_setting):
    """No ZENOH_RUNTIME of auvfleet's (one cut link stalls a single worker: tests/test_cut_link.py)."""
    from auvfleet.protocol.transport import SINGLE_WORKER_RUNTIME

    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    setting = SINGLE_WORKER_RUNTIME if user_setting == "single" else user_setting
    env["WAIT_FOR"] = "app-0 acc-0 net-0" if setting is None else "app-1" if "worker_threads: 2" in setting else ""
    if setting is not None:
        env["ZENOH_RUNTIME"] = setting
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[1])
    out = subprocess.run([sys.executable, "-c", _THREADS], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["env"] == setting  # auvfleet set nothing, and kept the user's
    zenoh_threads = [n for n in got["threads"] if n.split("-")[0] in ("app", "rx", "tx", "net", "acc")]
    if setting is None:
        assert {"app-0", "acc-0", "net-0"} <= set(zenoh_threads)  # zenoh's own: a pool per runtime
    elif user_setting == "single":
        assert zenoh_threads == ["app-0"]  # rx, tx, accept and net handed over to it
    else:
        assert {"app-0", "app-1"} <= set(zenoh_threads)  # the user's runtime
